"""Every component's configuration: defaults, choices and bounds in one torch-free place.

Each config is a frozen dataclass whose fields carry a :class:`Spec` (help text, bounds,
choices). ``__post_init__`` checks every field against its spec, so the Python API and
the CLI refuse the same values with the same message; the CLI builds its options from
these fields (LeRobot's way), so no default or list of choices is written twice.

Nothing here imports torch: ``robot-embed --help`` stays fast.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import PurePath
from typing import Any

from robot_embed.errors import InputError

# ---------------------------------------------------------------------- choice tuples
DIRECTIONS = ("down", "up")
AGGREGATIONS = ("sum", "mean", "max", "gru")
UPDATES = ("mlp", "gru")
SCHEDULES = ("down-up", "down")
ENCODERS = ("tree", "mlp")
READOUTS = ("root", "mean")
#: Node features of each target, in column order: the paper's (a structure as [link
#: length, is_EE], a pose as [sin q, cos q] or raw q) and the spatial ones (joint type,
#: axis, the fixed offset and its rotation in 6-D, scaled limits, EE flag; a pose as
#: [sin, cos] of a turn and the stroke of a slide, in metres).
FEATURES = {
    "structure": ("link_length", "is_end_effector"),
    "pose": ("sin_angle", "cos_angle"),
    "pose_raw": ("angle",),
    "structure_spatial": (
        *(f"type_{t}" for t in ("none", "revolute", "continuous", "prismatic")),
        "axis_x", "axis_y", "axis_z", "offset_x", "offset_y", "offset_z",
        *(f"rotation_{k}" for k in range(6)),
        "lower", "upper", "is_end_effector",
    ),
    "pose_spatial": ("sin_angle", "cos_angle", "stroke"),
}  # fmt: skip
TARGETS = ("structure", "pose", "pose_raw")
#: Feature sets: the paper's planar ones, or the spatial ones of any robot.
FEATURE_SETS = ("paper", "spatial")
#: The node features that a dataset of each layout trains: the paper's planar ones
#: predict the primary EE in the plane; spatial ones every EE's pose.
LAYOUT_FEATURES = {"planar": "paper", "spatial": "spatial"}
TASKS = ("ed", "fb")
STAGES = ("pretrain", "train")
IK_LOSSES = ("angles", "ee", "both")
#: Starts of the exact IK refinement: the model's answers, or random poses alone.
IK_INITS = ("model", "random")
LOSS_WEIGHTS = ("paper", "initial")
LR_SCHEDULES = ("constant", "cosine")
IK_BACKENDS = ("native", "pybullet")
#: Robot families of `generate`: the paper's planar reacher, spatial serial arms,
#: branching hands and legged bodies, ``spatial`` (all three of those together), and the
#: user's own URDF files.
FAMILIES = ("reacher", "arm", "hand", "legged", "spatial", "linkage", "urdf")
#: The closed-chain families of ``--family linkage`` (:mod:`robot_embed.robots.linkages`).
LINKAGES = ("four_bar", "five_bar", "delta", "stewart", "biped_leg", "parallel_gripper")
#: Poses by IK from targets spread over the workspace (the paper), or uniform in joint space.
POSE_SAMPLING = ("workspace", "joint")


def check_choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    """Refuse ``value`` unless it is one of ``choices``, naming them all."""
    if value not in choices:
        raise InputError(f"unknown {name} {value!r}; expected one of {', '.join(choices)}")


# ---------------------------------------------------------------------- field specs
@dataclass(frozen=True)
class Spec:
    """What a config field accepts, and how the CLI shows it.

    ``low``/``high`` bound numbers (``*_open``: strictly); tuples of numbers are checked
    element by element. ``parse`` turns a CLI string into the field's value.
    ``families`` restricts a data field to some robot families (``None`` on the others).
    A field without a default is a required option.
    """

    help: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    parse: Callable[[str], Any] | None = None
    families: tuple[str, ...] | None = None
    #: The CLI's view: the flag (default ``--field-name``), the placeholder in ``--help``,
    #: and, for a path, what it names (``file``, ``dir`` or ``any``).
    flag: str | None = None
    metavar: str | None = None
    path: str | None = None
    #: Other flags the option also answers to (an older name kept working).
    aliases: tuple[str, ...] = ()

    def bounds(self) -> str:
        if self.low is not None and self.high is not None:
            left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
            return f"in {left}{_num(self.low)}, {_num(self.high)}{right}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {_num(self.low)}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {_num(self.high)}"
        return "finite"

    def check(self, flag: str, value: object) -> None:
        if value is None or self.path is not None:
            return
        if self.choices is not None:
            check_choice(flag, value, self.choices)
            return
        if isinstance(value, bool) or not isinstance(value, int | float | tuple):
            return
        for item in value if isinstance(value, tuple) else (value,):
            if isinstance(item, str | PurePath):
                continue
            if (
                not isinstance(item, int | float)
                or not math.isfinite(item)
                or not self._inside(item)
            ):
                raise InputError(f"expected {flag} {self.bounds()} (got {value!r})")

    def _inside(self, value: float) -> bool:
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return not (
            self.high is not None and (value >= self.high if self.high_open else value > self.high)
        )


def _num(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(value)


#: The default of a field that must be given (a required option).
REQUIRED: Any = MISSING


def spec_field(default: Any, spec: Spec) -> Any:
    """A dataclass field with its :class:`Spec` (``REQUIRED``: no default)."""
    return field(default=default, metadata={"spec": spec})


def flag_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def validate(config: object) -> None:
    """Check every field of a config dataclass against its :class:`Spec`."""
    for f in fields(config):  # type: ignore[arg-type]
        spec = f.metadata.get("spec")
        if spec is not None:
            spec.check(spec.flag or flag_name(f.name), getattr(config, f.name))


def config_field(cls: type, name: str) -> Any:
    """The dataclass field ``name`` of config class ``cls`` (its type, default and spec)."""
    for f in fields(cls):
        if f.name == name:
            return f
    raise KeyError(name)


# ---------------------------------------------------------------------- CLI value parsers
def parse_linkages(text: str) -> tuple[str, ...]:
    """'four_bar,delta' → ('four_bar', 'delta'), each one of :data:`LINKAGES`."""
    names = tuple(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
    for name in names:
        check_choice("linkage", name, LINKAGES)
    if not names:
        raise InputError(f"expected linkages from {', '.join(LINKAGES)}")
    return names


def parse_int_set(text: str) -> tuple[int, ...]:
    """'2-4' → (2, 3, 4); '2,4' → (2, 4); '3' → (3,)."""
    try:
        if "-" in text.strip()[1:]:
            low, high = (int(v) for v in text.split("-", 1))
            values = tuple(range(low, high + 1))
        else:
            values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"expected a range like 2-4 or a list like 2,3,4 (got {text!r})") from None
    if not values:
        raise InputError(f"expected at least one value in {text!r} (is the range reversed?)")
    return values


def parse_range(text: str) -> tuple[float, float]:
    """'0.1:0.4' → (0.1, 0.4)."""
    try:
        low, high = (float(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"expected LOW:HIGH, like 0.1:0.4 (got {text!r})") from None
    return low, high


# ---------------------------------------------------------------------- presets
#: The pipelines of `reproduce`: the paper's planar experiments, or the spatial ones.
PIPELINES = ("paper", "spatial", "closed")
#: Points of a t-SNE map (`visualize tsne --points`, and every preset's but the ones that
#: say otherwise).
TSNE_POINTS = 2000


@dataclass(frozen=True)
class Preset:
    """Sizes and schedules of one scale of one pipeline (`reproduce --preset`; its sizes
    are `generate --preset`'s). Steps and batches are per run: the structure and pose
    pretraining and the multi-task training; a field of one pipeline alone is ignored by
    the other (the paper's runs keep the paper's encoder sizes)."""

    name: str
    pipeline: str
    robots_per_size: int
    poses_per_robot: int
    structure_steps: int
    structure_batch: int
    pose_steps: int
    pose_batch: int
    mtl_steps: int
    mtl_batch: int
    lr: float
    tsne_points: int = TSNE_POINTS
    # The paper's pipeline: robots of joint counts never trained on, a wider tree run, and
    # the poses its pose-embedding figures are drawn from.
    joints: tuple[int, ...] = (2, 3, 4)
    unseen_joints: tuple[int, ...] = (5, 6)
    unseen_robots: int = 0
    unseen_poses: int = 0
    large_steps: int = 0
    #: The wider tree run's encoders: overrides of :class:`EncoderConfig`'s fields by name.
    large_encoder: tuple[tuple[str, Any], ...] = (("hidden_dim", 64), ("embedding_dim", 16))
    probe_poses: int = 3000
    # The spatial pipeline: the real robots' poses, the encoders, the MLP baseline's
    # steps, fine-tuning on a real arm, the IK targets and hypotheses, and shipping.
    real_poses: int = 0
    #: The encoders of every spatial run: overrides of :class:`EncoderConfig`'s fields.
    encoder: tuple[tuple[str, Any], ...] = (
        ("hidden_dim", 32),
        ("embedding_dim", 16),
        ("rounds", 1),
    )
    baseline_steps: int = 0
    finetune_poses: tuple[int, ...] = ()
    finetune_steps: int = 0
    ik_targets: int = 0
    #: Targets per robot whose IK samples are scored.
    sample_targets: int = 64
    #: IK hypotheses of the tree run (the MLP baseline answers one).
    ik_hypotheses: int = 1
    ship: bool = False
    #: The closed-chain pipeline's families (:data:`LINKAGES`).
    linkages: tuple[str, ...] = LINKAGES

    def __post_init__(self) -> None:
        check_choice("pipeline", self.pipeline, PIPELINES)


def _spatial(name: str, pretrain_steps: int, batch: int, **sizes: Any) -> Preset:
    """A spatial preset: one batch size and one pretraining length for every run."""
    return Preset(
        name=name,
        pipeline="spatial",
        structure_steps=pretrain_steps,
        structure_batch=batch,
        pose_steps=pretrain_steps,
        pose_batch=batch,
        mtl_batch=batch,
        **sizes,
    )


PRESETS: dict[str, Preset] = {
    # A one-minute check that every stage runs (not a result).
    "toy": Preset(
        name="toy",
        pipeline="paper",
        robots_per_size=12,
        poses_per_robot=60,
        unseen_robots=4,
        unseen_poses=30,
        structure_steps=20,
        structure_batch=16,
        pose_steps=20,
        pose_batch=128,
        mtl_steps=30,
        mtl_batch=128,
        lr=1e-3,
        large_steps=20,
        tsne_points=300,
        probe_poses=200,
    ),
    # About 7 minutes on 2 cores; lr 1e-3 makes up for the few steps (the paper: 1e-4).
    "quick": Preset(
        name="quick",
        pipeline="paper",
        robots_per_size=200,
        poses_per_robot=500,
        unseen_robots=40,
        unseen_poses=250,
        structure_steps=300,
        structure_batch=64,
        pose_steps=400,
        pose_batch=1024,
        mtl_steps=2500,
        mtl_batch=1024,
        lr=1e-3,
        large_steps=4500,
    ),
    # The paper's scale (3 x 1000 robots x 10,000 poses), Adam at 1e-4, batch 4096; about
    # 4 epochs of multi-task training. 71.4 min end to end on 2 cores (see the README).
    "paper": Preset(
        name="paper",
        pipeline="paper",
        robots_per_size=1000,
        poses_per_robot=10_000,
        unseen_robots=200,
        unseen_poses=1000,
        structure_steps=4000,
        structure_batch=256,
        pose_steps=5000,
        pose_batch=4096,
        mtl_steps=20_000,
        mtl_batch=4096,
        lr=1e-4,
        large_steps=10_000,
        tsne_points=5000,
        probe_poses=10_000,
    ),
    # A two-minute check that every stage of the spatial pipeline runs (not a result).
    "spatial-toy": _spatial(
        "spatial-toy",
        pretrain_steps=10,
        batch=128,
        robots_per_size=4,
        poses_per_robot=40,
        real_poses=40,
        mtl_steps=30,
        baseline_steps=20,
        lr=1e-3,
        encoder=(("hidden_dim", 16), ("embedding_dim", 8), ("rounds", 1)),
        finetune_poses=(40, 160),
        finetune_steps=10,
        ik_targets=8,
        sample_targets=8,
        tsne_points=200,
        ik_hypotheses=4,
    ),
    # At most 30 min on 2 cores.
    "spatial": _spatial(
        "spatial",
        pretrain_steps=600,
        batch=512,
        robots_per_size=60,
        poses_per_robot=1000,
        real_poses=1000,
        mtl_steps=7000,
        baseline_steps=2500,
        lr=1e-3,
        finetune_poses=(1000, 10_000, 100_000),
        finetune_steps=600,
        ik_targets=256,
        ik_hypotheses=32,
    ),
}
# Closed chains (`reproduce_closed`): the graph, tree and MLP models on the same data.
PRESETS["closed-toy"] = replace(  # a one-minute check that every stage runs (not a result)
    PRESETS["spatial-toy"], name="closed-toy", pipeline="closed", robots_per_size=5, mtl_steps=30
)
PRESETS["closed"] = replace(  # about 35 min on 2 cores
    PRESETS["spatial"],
    name="closed",
    pipeline="closed",
    robots_per_size=40,
    poses_per_robot=400,
    mtl_steps=4000,
)
# The shipped run: the spatial preset with twice the robots and its tree model trained 6x
# longer (about 75 min in all on 2 cores).
PRESETS["spatial-long"] = replace(
    PRESETS["spatial"], name="spatial-long", robots_per_size=120, mtl_steps=42_000, ship=True
)


# ---------------------------------------------------------------------- data generation
DATA_SCHEMA_VERSION = 2
#: Family defaults of the fields that are ``None`` until resolved.
FAMILY_DEFAULTS: dict[str, dict[str, Any]] = {
    "reacher": {"joints": (2, 3, 4), "link_length": (0.1, 0.4), "joint_limit_deg": 170.0},
    "arm": {"joints": (3, 4, 5, 6, 7)},
    "hand": {"chains": (2, 3, 4)},
    "legged": {"chains": (2, 3, 4)},
    "spatial": {"joints": (3, 4, 5, 6, 7), "chains": (2, 3, 4)},
    "linkage": {"linkages": LINKAGES},
}
DEFAULT_POSES = {"reacher": "workspace"}  # the paper; the spatial families: "joint"


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that determines a dataset's bytes (``workers`` does not).

    Family-specific fields are ``None`` until resolved from :data:`FAMILY_DEFAULTS`;
    giving one to a family it does not apply to is an error.
    """

    family: str = spec_field("reacher", Spec("Robot family (--urdf sets urdf).", choices=FAMILIES))
    joints: tuple[int, ...] | None = spec_field(
        None,
        Spec(
            "Joint counts: a range (2-4) or a list (2,3,4) [default: reacher 2-4, arm 3-7].",
            low=1,
            high=64,
            parse=parse_int_set,
            families=("reacher", "arm", "spatial"),
        ),
    )
    chains: tuple[int, ...] | None = spec_field(
        None,
        Spec(
            "Chains (fingers, legs) per robot: a range or a list [default: 2-4].",
            low=1,
            high=8,
            parse=parse_int_set,
            families=("hand", "legged", "spatial"),
        ),
    )
    linkages: tuple[str, ...] | None = spec_field(
        None,
        Spec(
            "Closed-chain families of --family linkage, a list [default: all: "
            + ",".join(LINKAGES)
            + "].",
            parse=parse_linkages,
            families=("linkage",),
            metavar="NAMES",
        ),
    )
    robots_per_joint: int = spec_field(
        200,
        Spec(
            "Robots per joint count (per chain count for hand and legged, per linkage) "
            "[default: the --preset's].",
            low=1,
        ),
    )
    poses_per_robot: int = spec_field(
        500, Spec("Kept poses per robot [default: the --preset's].", low=1)
    )
    link_length: tuple[float, float] | None = spec_field(
        None,
        Spec(
            "Reacher link lengths are drawn from U(LOW, HIGH) metres [default: 0.1:0.4].",
            low=0,
            high=100,
            low_open=True,
            parse=parse_range,
            families=("reacher",),
        ),
    )
    joint_limit_deg: float | None = spec_field(
        None,
        Spec(
            "Reacher limit of every joint but the base (unlimited), +/- degrees [default: 170].",
            low=0,
            high=180,
            low_open=True,
            families=("reacher",),
            flag="--joint-limit",
        ),
    )
    poses: str | None = spec_field(
        None,
        Spec(
            "Poses by IK from targets spread over the workspace (the paper), or uniform in "
            "joint space (exact by construction) [default: reacher workspace, else joint].",
            choices=POSE_SAMPLING,
        ),
    )
    ik: str = spec_field(
        "native",
        Spec(
            "IK backend: batched Levenberg-Marquardt, or PyBullet as in the paper.",
            choices=IK_BACKENDS,
        ),
    )
    seed: int = spec_field(0, Spec("Seed of everything random.", low=0, high=2**31 - 1))
    test_fraction: float = spec_field(
        0.2,
        Spec(
            "Fraction of each robot's poses in the test split (the paper's 8:2).",
            low=0,
            high=1,
            high_open=True,
        ),
    )
    heldout_robot_fraction: float | None = spec_field(
        None,
        Spec(
            "Fraction of robots held out of training entirely (split_structure=test) "
            "[default: 0.1; 0 for --urdf, the user's robots are to train on].",
            low=0,
            high=1,
            high_open=True,
        ),
    )
    tolerance: float = spec_field(
        1e-6,
        Spec(
            "Keep a pose only if |FK(q) - target| is within this many metres.",
            low=0,
            high=0.01,
            low_open=True,
        ),
    )
    capsule_radius: float = spec_field(
        0.01,
        Spec(
            "Radius of the link capsules for the self-collision filter, metres (0: no filter).",
            low=0,
            high=1,
        ),
    )
    urdf: tuple[str, ...] = spec_field(
        (),
        Spec(
            "The user's own robots (URDF or MJCF files, repeatable; --urdf is the same); "
            "sets --family urdf.",
            flag="--robot",
            aliases=("--urdf",),
            metavar="FILE",
        ),
    )
    ee: tuple[str, ...] = spec_field(
        (),
        Spec(
            "End effectors of the --robot robots: links, MJCF bodies or sites [default: the "
            "leaf links].",
            metavar="LINK",
        ),
    )
    schema_version: int = field(default=DATA_SCHEMA_VERSION)

    def __post_init__(self) -> None:
        check_choice("--family", self.family, FAMILIES)
        if self.urdf and self.family != "urdf":
            object.__setattr__(self, "family", "urdf")
        if self.family == "urdf" and not self.urdf:
            raise InputError("--family urdf needs robots: pass --robot FILE (repeatable)")
        if self.ee and self.family != "urdf":
            raise InputError("--ee picks end effectors of --robot robots; pass --robot FILE")
        for f in fields(self):
            spec = f.metadata.get("spec")
            if spec is None or spec.families is None:
                continue
            value = getattr(self, f.name)
            if self.family not in spec.families:
                if value is not None:
                    flag = spec.flag or flag_name(f.name)
                    raise InputError(
                        f"{flag} applies to the {' and '.join(spec.families)} "
                        f"famil{'y' if len(spec.families) == 1 else 'ies'}, not to {self.family}"
                    )
            elif value is None:
                object.__setattr__(self, f.name, FAMILY_DEFAULTS[self.family][f.name])
        if self.poses is None:
            object.__setattr__(self, "poses", DEFAULT_POSES.get(self.family, "joint"))
        if self.heldout_robot_fraction is None:
            object.__setattr__(
                self, "heldout_robot_fraction", 0.0 if self.family == "urdf" else 0.1
            )
        for name in ("joints", "chains"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(sorted(set(value))))
        validate(self)
        if self.link_length is not None and self.link_length[0] > self.link_length[1]:
            raise InputError(
                f"expected --link-length LOW:HIGH with 0 < LOW <= HIGH (got {self.link_length})"
            )
        for name in self.linkages or ():
            check_choice("linkage", name, LINKAGES)
        if self.family == "linkage" and self.poses != "joint":
            raise InputError(
                "the linkage family draws its actuated joints uniformly (--poses joint) and "
                "assembles the rest"
            )
        if self.family == "reacher" and self.poses == "joint":
            raise InputError(
                "the reacher family samples poses by IK (--poses workspace), as the paper does"
            )

    @property
    def spatial(self) -> bool:
        """Stored in the spatial layout (everything but the paper's planar reacher)."""
        return self.family != "reacher"

    def groups(self) -> list[tuple[str, int, str]]:
        """(family, size, label) of each group of ``robots_per_joint`` robots, in order:
        joint counts of arms and reachers, chain counts of hands and legged bodies (the
        label counts them in the manifest; the spatial mix prefixes the family; none for
        robots read from URDF)."""
        joints, chains = self.joints or (), self.chains or ()
        if self.family == "spatial":
            parts = [("arm", n) for n in joints] + [
                (family, c) for family in ("hand", "legged") for c in chains
            ]
            return [(family, size, f"{family}{size}") for family, size in parts]
        if self.family == "linkage":
            return [(name, 1, name) for name in self.linkages or ()]
        sizes = joints if self.family in ("reacher", "arm") else chains
        return [(self.family, size, str(size)) for size in sizes]

    def to_json(self) -> dict:
        payload = asdict(self)
        for key, value in payload.items():
            if isinstance(value, tuple):
                payload[key] = list(value)
        return payload

    @classmethod
    def from_json(cls, payload: dict) -> GenerateConfig:
        known = {f.name for f in fields(cls)}
        data = {k: tuple(v) if isinstance(v, list) else v for k, v in payload.items() if k in known}
        return cls(**data)


def with_preset(config_fields: dict[str, Any], preset: str) -> dict[str, Any]:
    """Fill ``robots_per_joint`` and ``poses_per_robot`` left as ``None`` from a preset's
    sizes."""
    check_choice("--preset", preset, tuple(PRESETS))
    chosen = PRESETS[preset]
    out = dict(config_fields)
    sizes = {"robots_per_joint": chosen.robots_per_size, "poses_per_robot": chosen.poses_per_robot}
    for key, value in sizes.items():
        if out.get(key) is None:
            out[key] = value
    return out


# ---------------------------------------------------------------------- models
@dataclass(frozen=True)
class EncoderConfig:
    """One encoder (and its decoder): saved with the weights, validated on creation.

    ``max_nodes`` is the MLP baseline's input width (the largest robot it takes); tree
    models take any tree and ignore it.
    """

    kind: str = spec_field(
        "tree",
        Spec(
            "Tree message passing, or the paper's MLP baseline.", choices=ENCODERS, flag="--encoder"
        ),
    )
    target: str = spec_field("structure", Spec("Node features encoded.", choices=TARGETS))
    embedding_dim: int = spec_field(8, Spec("Size of the embeddings (paper: 8).", low=1, high=4096))
    hidden_dim: int = spec_field(
        8, Spec("Width of every hidden layer (paper: 8).", low=1, high=4096)
    )
    rounds: int = spec_field(
        2, Spec("Down-up round trips of message passing (paper: 2).", low=1, high=64)
    )
    schedule: str = spec_field(
        "down-up", Spec("down-up x rounds, or one downward pass only.", choices=SCHEDULES)
    )
    aggregation: str = spec_field(
        "mean", Spec("How a parent reduces its children.", choices=AGGREGATIONS)
    )
    update: str = spec_field(
        "mlp", Spec("Node update U: residual MLP or GRU cell.", choices=UPDATES)
    )
    readout: str = spec_field(
        "root", Spec("Embedding from the root state or the mean of nodes.", choices=READOUTS)
    )
    max_nodes: int = spec_field(5, Spec("The MLP baseline's largest robot, in nodes.", low=1))
    loop_edges: bool = spec_field(
        False,
        Spec(
            "Messages also along a closed chain's loops (both ways, after each round trip); "
            "off: the spanning tree alone (a tree is the same either way)."
        ),
    )
    features: str = spec_field(
        "paper",
        Spec(
            "Node features: the paper's planar ones, or spatial ones (joint type, axis, offset, "
            "rotation, limits) for any robot [default: the dataset's kind].",
            choices=FEATURE_SETS,
        ),
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.features == "spatial" and self.target == "pose_raw":
            raise InputError(
                "--raw-angles is the paper's planar pose feature; drop it with spatial features"
            )
        if self.kind == "tree" and self.schedule == "down" and self.readout == "root":
            raise InputError(
                "a downward-only schedule never brings information to the root; "
                "use --readout mean with --schedule down"
            )

    @property
    def feature_key(self) -> str:
        """The node features this encoder reads: a key of :data:`FEATURES`."""
        return self.target if self.features == "paper" else f"{self.target}_spatial"

    @property
    def n_features(self) -> int:
        return len(FEATURES[self.feature_key])


# ---------------------------------------------------------------------- training runs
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


# ---------------------------------------------------------------------- design search
DESIGN_METHODS = ("cma", "embedding", "gradient", "random")
#: The most joints a searched arm may have.
MAX_DESIGN_DOF = 12


@dataclass(frozen=True, kw_only=True)
class IKConfig:
    """How IK is solved: the exact solvers' settings (every backend; ``tolerance`` bounds
    |FK(q) - target| in metres and ``angle_tolerance`` the rotation error in radians where
    an orientation is asked, and the native solvers iterate well past them; ``restarts``
    fresh random starts for the targets still unsolved), and for `robot-embed ik` and
    `LoadedRun.solve` where the exact refinement starts. Bulk work sets its own restarts:
    dataset generation (a target left unsolved is dropped) and design search."""

    tolerance: float = spec_field(
        1e-6, Spec("Position tolerance of a solved target, metres.", low=0, low_open=True)
    )
    angle_tolerance: float = spec_field(
        1e-6, Spec("Rotation tolerance of a solved target, radians.", low=0, low_open=True)
    )
    max_iterations: int = spec_field(
        40, Spec("LM iterations of one start before it counts as stalled.", low=1)
    )
    initial_damping: float = spec_field(
        1e-3, Spec("LM damping of a fresh start.", low=0, low_open=True)
    )

    init: str = spec_field(
        "random",
        Spec(
            "Start the exact LM from random poses alone, or from the model's answers (every "
            "IK hypothesis of the run, each competing with the solver's random candidates; "
            "benchmarks/bench_ik.py finds them no faster on every arm, hence the default).",
            choices=IK_INITS,
        ),
    )
    restarts: int = spec_field(
        48,
        Spec(
            "Restarts of the exact LM for targets not yet solved (bench_ik: 6 solve 94.5 % "
            "of the xArm6's full-pose targets, 24 solve 99.6 %, 48 solve 99.9 %).",
            low=0,
            high=1000,
        ),
    )
    descent_steps: int = spec_field(
        100,
        Spec(
            "Gradient steps through the learned FK on the model's top answer before the "
            "exact refinement (0: none).",
            low=0,
            high=100_000,
        ),
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class DesignConfig:
    """A design search (`robot-embed design`): the design space, the task's tolerance, the
    objective and the method with its budget of exact evaluations (one evaluation = one
    design scored on every target by the exact IK)."""

    dof: tuple[int, ...] = spec_field(
        (3, 4, 5, 6, 7),
        Spec(
            "Joint counts of the serial arms searched: a range or a list [default: 3-7].",
            low=1,
            high=MAX_DESIGN_DOF,
            parse=parse_int_set,
        ),
    )
    prismatic: bool = spec_field(
        False, Spec("Joints may be prismatic as well as revolute (stroke 0..--stroke).")
    )
    max_link: float = spec_field(
        0.5,
        Spec("Longest offset from one joint to the next, metres.", low=0, high=10, low_open=True),
    )
    joint_limit_deg: float = spec_field(
        170.0, Spec("Limit of every revolute joint, +/- degrees.", low=0, high=180, low_open=True)
    )
    stroke: float = spec_field(
        0.4, Spec("Stroke of a prismatic joint, metres.", low=0, high=10, low_open=True)
    )
    tolerance_mm: float = spec_field(
        1.0, Spec("A target is reached within this distance, mm.", low=0, low_open=True)
    )
    tolerance_deg: float = spec_field(
        1.0,
        Spec("... and, where it has an orientation, this angle, degrees.", low=0, low_open=True),
    )
    size_weight: float = spec_field(
        0.02,
        Spec(
            "Objective = reached fraction - this x size (total link length, m): 1 m less "
            "is worth 2% of the targets by default.",
            low=0,
        ),
    )
    method: str = spec_field(
        "embedding",
        Spec(
            "Search method: CMA-ES on the raw design parameters (one run per DOF, the budget "
            "shared), the learned structure-embedding space (an encoder-decoder of designs "
            "and a reach predictor fit to the exact scores), gradient descent on the exact "
            "kinematics (IK solutions held fixed while the link parameters move, re-solved "
            "after every --gradient-steps; a design that reaches every target then shrinks, "
            "its joint positions moving with its links), or random search.",
            choices=DESIGN_METHODS,
        ),
    )
    budget: int = spec_field(1000, Spec("Exact evaluations (designs scored).", low=1))
    population: int = spec_field(16, Spec("Designs scored per batched IK call.", low=2))
    gradient_steps: int = spec_field(
        10,
        Spec("The gradient method's Adam steps between two exact scorings (reach phase).", low=1),
    )
    ik_restarts: int = spec_field(
        3, Spec("Random restarts of the exact IK for targets not yet reached.", low=0, high=50)
    )
    seed: int = spec_field(0, Spec("Seed of the search and of the IK.", low=0, high=2**31 - 1))

    def __post_init__(self) -> None:
        object.__setattr__(self, "dof", tuple(sorted(set(self.dof))))
        validate(self)

    @property
    def max_reach(self) -> float:
        """The farthest any design of the space reaches: every offset at its longest, the
        flange too, and every prismatic stroke out."""
        most = max(self.dof)
        return (most + 1) * self.max_link + (most * self.stroke if self.prismatic else 0.0)


# ---------------------------------------------------------------------- the command line
#: Which runs and robots `evaluate` scores.
SPLITS = ("test", "train", "all")
STRUCTURE_SETS = ("train", "test", "all")
EMBEDDINGS = ("structure", "pose")


@dataclass(frozen=True)
class EvaluateConfig:
    """Which poses and robots a run is scored on (`robot-embed evaluate`)."""

    split: str = spec_field("test", Spec("Which poses (the 8:2 split).", choices=SPLITS))
    structures: str = spec_field(
        "train",
        Spec(
            "Robots seen in training, held-out robots, or all (for a dataset of new robots).",
            choices=STRUCTURE_SETS,
        ),
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class FigureConfig:
    """What the figures of `robot-embed visualize` draw."""

    max_points: int = spec_field(20_000, Spec("Poses drawn at most (a random subset).", low=1))
    points: int = spec_field(TSNE_POINTS, Spec("Points mapped per t-SNE or pose study.", low=4))
    which: str = spec_field("structure", Spec("Structure or pose embeddings.", choices=EMBEDDINGS))
    metric: str = spec_field(
        "loss", Spec("Metric of metrics.csv (loss, fk_mae_m, ik_angle_mae_rad, ...).")
    )
    split: str = spec_field("test", Spec("Learning curves of the split.", choices=SPLITS[:2]))
    seed: int = spec_field(0, Spec("Seed of the subset drawn.", low=0, high=2**31 - 1))

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class ReproduceConfig:
    """One `robot-embed reproduce`: the preset (planar or spatial), the seed and the
    processes of data generation."""

    preset: str = spec_field(
        "quick",
        Spec(
            "toy: a one-minute check; quick: minutes on a laptop; paper: the paper's scale; "
            "spatial: arms, hands and legged robots judged on the real robots of pybullet_data "
            "(spatial-toy: its two-minute check; spatial-long: 2x the robots, its tree model "
            "trained 6x longer, the run that ships in the package).",
            choices=tuple(PRESETS),
        ),
    )
    seed: int = spec_field(0, Spec("Seed of everything random.", low=0, high=2**31 - 1))
    workers: int = spec_field(2, Spec("Processes for data generation.", low=1))

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, kw_only=True)
class IOConfig:
    """What a command reads and writes, and how it prints: the options that are no
    component's settings (each command takes those it needs, some with their own help)."""

    data: str = spec_field(
        REQUIRED, Spec("Dataset directory made by `robot-embed generate`.", path="any")
    )
    out: str = spec_field(REQUIRED, Spec("Where to write.", path="any"))
    out_file: str | None = spec_field(
        None, Spec("A file to write as well [default: none].", flag="--out", path="file")
    )
    run: str | None = spec_field(
        None, Spec("A spatial `train` run [default: the shipped one].", path="any")
    )
    runs: tuple[str, ...] = spec_field(
        REQUIRED,
        Spec(
            "Run whose embeddings to map; repeat for side-by-side columns (ED vs FB, ablations).",
            flag="--run",
            metavar="RUN",
            path="any",
        ),
    )
    labelled_runs: tuple[str, ...] = spec_field(
        REQUIRED,
        Spec(
            "A run to draw, with its legend label (repeat the option).",
            flag="--run",
            metavar="LABEL=RUN",
        ),
    )
    ee: tuple[str, ...] = spec_field(
        (),
        Spec(
            "End-effector link (repeatable) [default: the leaf links after merging fixed joints].",
            metavar="LINK",
        ),
    )
    target: tuple[str, ...] = spec_field(
        (),
        Spec(
            "One EE's target, in the order of `inspect --json`'s end_effectors (repeat per "
            "EE): a position in metres, optionally an orientation as a unit quaternion.",
            metavar="X Y Z [QW QX QY QZ]",
        ),
    )
    targets: str | None = spec_field(
        None,
        Spec(
            "Many targets: a CSV or Parquet file with columns ee0_x ee0_y ee0_z "
            "[ee0_qw ee0_qx ee0_qy ee0_qz] and so on for each EE.",
            path="file",
        ),
    )
    json: bool = spec_field(False, Spec("Print the result as one JSON document."))
    graph: bool = spec_field(
        False,
        Spec(
            "Print the robot's morphology as one JSON document: nodes and edges, per-joint "
            "descriptors, the shortest-path matrix, MuJoCo's qpos/qvel/actuator index maps "
            "(MJCF), and with --run the learned structure embedding and node states."
        ),
    )
    poses: int | None = spec_field(
        None,
        Spec(
            "Write every EE's full pose at this many random joint positions inside the "
            "limits to --out, a targets file for `ik` and `design` [default: none].",
            low=1,
            high=1_000_000,
        ),
    )
    poses_seed: int = spec_field(
        0, Spec("Seed of those joint positions.", flag="--seed", low=0, high=2**31 - 1)
    )
    workers: int | None = spec_field(
        None,
        Spec("Processes; the data are byte-identical for any value [default: CPU count].", low=1),
    )
    move_base: bool = spec_field(
        False,
        Spec(
            "An MJCF robot's floating base moves with its joints (its free joint as six more "
            "joints at the root; targets in the world frame) instead of being held."
        ),
    )
    actuated: tuple[str, ...] = spec_field(
        (),
        Spec(
            "A closed chain's input joint (repeatable), instead of the joints its MJCF "
            "actuators drive; the loops set the others.",
            metavar="JOINT",
        ),
    )
    port: int = spec_field(
        8080, Spec("Local port to serve on (the next free one if it is taken).", low=1, high=65535)
    )
    design: str | None = spec_field(
        None, Spec("A `robot-embed design` folder to show instead of a robot.", path="dir")
    )
    browse: str | None = spec_field(
        None,
        Spec(
            "A dataset (`robot-embed generate`) to browse instead of a robot.",
            flag="--data",
            path="dir",
        ),
    )
    preset: str = spec_field(
        "quick",
        Spec(
            "Sizes: "
            + "; ".join(
                f"{p.name} {p.robots_per_size} x {p.poses_per_robot:,}" for p in PRESETS.values()
            )
            + " (robots per size x poses per robot).",
            choices=tuple(PRESETS),
        ),
    )


@dataclass(frozen=True, kw_only=True)
class LaunchConfig:
    """How `pretrain` and `train` start a run: not saved with it, or saved in another form
    (``raw_angles`` becomes the pose encoder's target, ``target`` the encoder pretrained)."""

    target: str = spec_field(
        REQUIRED,
        Spec("Pretrain the structure encoder or the pose encoder.", choices=EMBEDDINGS),
    )
    raw_angles: bool = spec_field(
        False, Spec("Pose features are raw angles instead of [sin, cos] (the paper's form).")
    )
    resume: bool = spec_field(False, Spec("Continue the run in --out from its checkpoint."))
    compile: bool = spec_field(
        False,
        Spec(
            "Run the training steps through torch.compile (needs a C++ compiler on the CPU, "
            "Triton on CUDA). On 2 CPU cores eager is faster (0.8x at batch 4096, "
            "benchmarks/bench_train.py): the tree passes are already fused by hand."
        ),
    )
