"""The encoders: message passing, features and sizes (torch-free)."""

from __future__ import annotations

from dataclasses import dataclass

from robot_embed.config.spec import (
    Spec,
    spec_field,
    validate,
)
from robot_embed.errors import InputError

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
