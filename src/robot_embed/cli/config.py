"""The options that are no component's settings: what a command reads and writes, and
how `pretrain` and `train` start a run."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from robot_embed.config.evaluation import EMBEDDINGS
from robot_embed.config.spec import (
    REQUIRED,
    Spec,
    check_choice,
    spec_field,
)
from robot_embed.reproduce.presets import PRESETS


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
            "One EE's target, in the order of `inspect --json`'s end_effectors, or of the "
            "EEs named with --ee (repeat per EE): a position in metres, optionally an "
            "orientation as a unit quaternion.",
            metavar="X Y Z [QW QX QY QZ]",
        ),
    )
    targets: str | None = spec_field(
        None,
        Spec(
            "Many targets: a CSV or Parquet file with columns ee0_x ee0_y ee0_z "
            "[ee0_qw ee0_qx ee0_qy ee0_qz] and so on for each EE (or each EE named with "
            "--ee, in that order: a closed chain's loop anchors are EEs too).",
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
            "Triton on CUDA). The tree passes are already fused by hand, so on a few CPU "
            "cores eager may well be faster (docs/results/speed.md)."
        ),
    )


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
