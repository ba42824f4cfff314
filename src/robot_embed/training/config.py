"""The configuration of a run, saved as ``RUN/config.json`` and checked on resume."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from robot_embed.errors import InputError
from robot_embed.models.encoders import EncoderConfig
from robot_embed.models.message_passing import check_choice
from robot_embed.models.objectives import IK_LOSSES
from robot_embed.models.pretraining import TASKS

STAGES = ("pretrain", "train")
LOSS_WEIGHTS = ("paper", "initial")
LR_SCHEDULES = ("constant", "cosine")
RUN_FORMAT = 1


@dataclass(frozen=True)
class RunConfig:
    """One run: a pretraining of one encoder, or multi-task training of both.

    ``pretrain`` uses ``structure`` or ``pose`` (by the encoder's target) and ``task``;
    ``train`` uses both encoders, optionally initialised from pretraining runs.
    """

    stage: str
    data: str
    structure: EncoderConfig | None = None
    pose: EncoderConfig | None = None
    task: str = "ed"
    structure_encoder_run: str | None = None
    pose_encoder_run: str | None = None
    freeze_encoders: bool = False
    loss_weights: str = "paper"
    w_fk: float = 5.0
    w_ik: float = 0.5
    ik_loss: str = "angles"
    lr: float = 1e-4
    lr_schedule: str = "constant"
    batch_size: int = 4096
    epochs: int = 10
    steps: int | None = None
    seed: int = 0
    eval_samples: int = 20_000
    checkpoint_every: int = 500
    format: int = field(default=RUN_FORMAT)

    def __post_init__(self) -> None:
        check_choice("stage", self.stage, STAGES)
        check_choice("task", self.task, TASKS)
        check_choice("loss weights", self.loss_weights, LOSS_WEIGHTS)
        check_choice("--ik-loss", self.ik_loss, IK_LOSSES)
        check_choice("--lr-schedule", self.lr_schedule, LR_SCHEDULES)
        if self.stage == "pretrain" and (self.structure is None) == (self.pose is None):
            raise InputError("a pretraining run needs exactly one encoder")
        if self.stage == "train" and (self.structure is None or self.pose is None):
            raise InputError("a training run needs a structure and a pose encoder")
        if self.structure is not None and self.structure.target != "structure":
            raise InputError("the structure encoder must have target 'structure'")
        if self.pose is not None and self.pose.target == "structure":
            raise InputError("the pose encoder needs a pose target")
        if self.lr <= 0 or self.batch_size < 1 or self.epochs < 1:
            raise InputError("expected --lr > 0, --batch-size >= 1 and --epochs >= 1")
        if self.steps is not None and self.steps < 1:
            raise InputError(f"expected --steps >= 1 (got {self.steps})")
        if self.eval_samples < 1 or self.checkpoint_every < 1:
            raise InputError("expected --eval-samples >= 1 and --checkpoint-every >= 1")

    @property
    def encoder(self) -> EncoderConfig:
        """The pretrained encoder of a ``pretrain`` run."""
        encoder = self.structure or self.pose
        assert encoder is not None  # guaranteed by __post_init__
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


def read_run_config(run: str | Path) -> RunConfig:
    """The config of run directory ``run``, or a clear :class:`InputError`."""
    path = Path(run) / "config.json"
    if not path.is_file():
        raise InputError(
            f"{run} is not a robot-embed run (no config.json); "
            "make one with `robot-embed pretrain` or `robot-embed train`"
        )
    try:
        payload = json.loads(path.read_text())
        if payload.get("format") != RUN_FORMAT or "robot_embed_run" not in payload:
            raise KeyError("format")
        return RunConfig.from_json(payload)
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, AttributeError):
        raise InputError(f"{path} is not a run config this robot-embed can read") from None
