"""Runs: a pretraining of one encoder, or multi-task training of both (torch-free)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from robot_embed.config.models import EncoderConfig
from robot_embed.config.spec import (
    Spec,
    check_choice,
    spec_field,
    validate,
)
from robot_embed.errors import InputError

TASKS = ("ed", "fb")
STAGES = ("pretrain", "train")
IK_LOSSES = ("angles", "ee", "both")
LOSS_WEIGHTS = ("paper", "initial")
LR_SCHEDULES = ("constant", "cosine")
#: The run layout version this config writes (``config.json``'s ``format``).
RUN_FORMAT = 2


@dataclass(frozen=True)
class RunConfig:
    """One run: a pretraining of one encoder, or multi-task training of both.

    ``pretrain`` uses ``structure`` or ``pose`` (by the encoder's target) and ``task``;
    ``train`` uses both encoders, optionally initialised from pretraining runs.
    ``data_id`` is the sha256 of the dataset's manifest: a run knows its data.
    ``init_run`` starts every weight from a trained run of the same architecture (fine-
    tuning on a user's robot).
    """

    stage: str
    data: str
    structure: EncoderConfig | None = None
    pose: EncoderConfig | None = None
    task: str = spec_field(
        "ed", Spec("Encoder-decoder reconstruction, or fill-in-the-blank.", choices=TASKS)
    )
    structure_encoder_run: str | None = spec_field(
        None,
        Spec(
            "Start the structure encoder from this pretraining run (its architecture).",
            flag="--structure-encoder",
            path="any",
        ),
    )
    pose_encoder_run: str | None = spec_field(
        None,
        Spec(
            "Start the pose encoder (and, from ED, the pose decoder) from this run.",
            flag="--pose-encoder",
            path="any",
        ),
    )
    init_run: str | None = spec_field(
        None,
        Spec(
            "Fine-tune: start every weight (and take the architecture) from this trained run "
            "(`shipped`: the spatial run that ships in the package).",
            flag="--init",
            path="any",
        ),
    )
    freeze_encoders: bool = spec_field(False, Spec("Keep both encoders fixed."))
    loss_weights: str = spec_field(
        "paper",
        Spec("--w-fk/--w-ik as given, or 1 / each initial loss.", choices=LOSS_WEIGHTS),
    )
    w_fk: float = spec_field(5.0, Spec("Weight of the FK loss.", low=0))
    w_ik: float = spec_field(0.5, Spec("Weight of the IK loss.", low=0))
    ik_loss: str = spec_field(
        "angles",
        Spec("IK loss on the angles (paper), on the EE via FK, or both.", choices=IK_LOSSES),
    )
    ik_hypotheses: int = spec_field(
        1,
        Spec(
            "IK answers per target: 1 is the paper's one-shot decoder; more trains a "
            "scored mixture with a winner-take-all loss (spatial tree models).",
            low=1,
            high=256,
        ),
    )
    lr: float = spec_field(
        1e-4, Spec("Adam learning rate (paper: 1e-4).", low=0, high=10, low_open=True)
    )
    lr_schedule: str = spec_field(
        "constant",
        Spec("Constant (the paper) or cosine decay to 0 over the run.", choices=LR_SCHEDULES),
    )
    batch_size: int = spec_field(
        4096, Spec("Samples per step (all ranks together under torchrun).", low=1, high=2**24)
    )
    epochs: int = spec_field(
        10, Spec("Passes over the training samples (unless --steps).", low=1, high=10**6)
    )
    steps: int | None = spec_field(
        None, Spec("Train for this many steps instead of --epochs.", low=1, high=10**9)
    )
    seed: int = spec_field(0, Spec("Seed of everything random.", low=0, high=2**31 - 1))
    eval_samples: int = spec_field(
        20_000, Spec("Test samples scored at the end of each epoch.", low=1)
    )
    checkpoint_every: int = spec_field(
        500, Spec("Steps between checkpoints (also at each epoch's end).", low=1)
    )
    max_end_effectors: int = spec_field(
        1, Spec("End-effector slots of the MLP baseline's spatial heads.", low=1, high=256)
    )
    fk_features: bool = spec_field(
        False,
        Spec(
            "The spatial tree model's FK head also reads each joint's own structure features, "
            "with a linear path from them to the joint's parameters (closed chains' preset; "
            "off: its encoder state alone).",
        ),
    )
    #: Closed chains (a dataset with loops sets it): a spatial tree model predicts the
    #: passive joints from the actuated ones, and its FK head composes them.
    passive_head: bool = False
    data_id: str | None = None
    format: int = field(default=RUN_FORMAT)

    def __post_init__(self) -> None:
        check_choice("stage", self.stage, STAGES)
        validate(self)
        if self.stage == "pretrain" and (self.structure is None) == (self.pose is None):
            raise InputError("a pretraining run needs exactly one encoder")
        if self.stage == "train" and (self.structure is None or self.pose is None):
            raise InputError("a training run needs a structure and a pose encoder")
        if self.structure is not None and self.structure.target != "structure":
            raise InputError("the structure encoder must have target 'structure'")
        if self.pose is not None and self.pose.target == "structure":
            raise InputError("the pose encoder needs a pose target")
        kinds = None if self.structure is None else (self.structure.features, self.structure.kind)
        if self.ik_hypotheses > 1 and kinds != ("spatial", "tree"):
            raise InputError(
                "--ik-hypotheses > 1 needs a spatial tree model (--features spatial --encoder "
                "tree); the paper's model and the MLP baseline answer IK in one shot"
            )
        if self.fk_features and kinds != ("spatial", "tree"):
            raise InputError(
                "--fk-features needs a spatial tree model (--features spatial --encoder tree); "
                "the paper's model and the MLP baseline have no per-joint FK head"
            )
        if self.stage == "train" and self.w_fk + self.w_ik == 0 and self.loss_weights == "paper":
            raise InputError("expected --w-fk or --w-ik > 0 (both are 0: nothing to learn)")

    @property
    def encoder(self) -> EncoderConfig:
        """The pretrained encoder of a ``pretrain`` run."""
        encoder = self.structure or self.pose
        if encoder is None:  # unreachable: __post_init__ requires one
            raise InputError("a pretraining run needs exactly one encoder")
        return encoder

    def to_json(self) -> dict:
        payload = asdict(self)
        payload["robot_embed_run"] = self.stage
        return payload

    @classmethod
    def from_json(cls, payload: dict) -> RunConfig:
        data = {f.name: payload[f.name] for f in fields(cls) if f.name in payload}
        for key in ("structure", "pose"):
            if data.get(key) is not None:
                data[key] = EncoderConfig(**data[key])
        return cls(**data)

    def settings(self) -> dict:
        """What must match to resume this run: everything but the dataset, whose identity
        (not its path: a dataset may move) is checked on its own, with a message of its own."""
        payload = self.to_json()
        payload.pop("data_id", None)
        payload.pop("data", None)
        return payload

    def with_data_id(self, data_id: str) -> RunConfig:
        return replace(self, data_id=data_id)
