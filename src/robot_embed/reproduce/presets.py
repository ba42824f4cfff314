"""The presets of `reproduce`: sizes and schedules of each scale of each pipeline
(torch-free: the CLI builds its options from them)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from robot_embed.config.evaluation import TSNE_POINTS
from robot_embed.config.models import EncoderConfig
from robot_embed.config.robots import LINKAGES
from robot_embed.config.spec import (
    Spec,
    check_choice,
    spec_field,
    validate,
)

#: The pipelines of `reproduce`: the paper's planar experiments, or the spatial ones.
PIPELINES = ("paper", "spatial", "closed")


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
    # steps, fine-tuning on a real arm, the IK targets and hypotheses.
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
    #: The closed-chain pipeline's families (:data:`LINKAGES`).
    linkages: tuple[str, ...] = LINKAGES

    def spatial_encoder(
        self, kind: str, target: str, max_nodes: int, **changes: Any
    ) -> EncoderConfig:
        """An encoder of a spatial run of this preset: its :attr:`encoder` sizes, spatial
        features, ``kind`` (``tree`` or ``mlp``), ``target`` and ``changes``."""
        fixed = {"kind": kind, "target": target, "features": "spatial", "max_nodes": max_nodes}
        return EncoderConfig(**fixed, **dict(self.encoder), **changes)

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
        tsne_points=150,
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
# Closed chains (`reproduce.closed`): the graph, tree and MLP models on the same data.
PRESETS["closed-toy"] = replace(  # a one-minute check that every stage runs (not a result)
    PRESETS["spatial-toy"], name="closed-toy", pipeline="closed", robots_per_size=5, mtl_steps=30
)
PRESETS["closed"] = replace(  # about 67 min on 2 cores
    PRESETS["spatial"],
    name="closed",
    pipeline="closed",
    robots_per_size=40,
    poses_per_robot=400,
    mtl_steps=9000,
)
# The shipped run: the spatial preset with twice the robots and its tree model trained 6x
# longer (about 75 min in all on 2 cores).
PRESETS["spatial-long"] = replace(
    PRESETS["spatial"], name="spatial-long", robots_per_size=120, mtl_steps=42_000
)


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
            "trained 6x longer, the run that ships in the package); closed: closed-chain "
            "linkages, parallel robots and legs, graph vs tree vs MLP (about 67 min; "
            "closed-toy: its one-minute check).",
            choices=tuple(PRESETS),
        ),
    )
    seed: int = spec_field(0, Spec("Seed of everything random.", low=0, high=2**31 - 1))
    workers: int = spec_field(2, Spec("Processes for data generation.", low=1))

    def __post_init__(self) -> None:
        validate(self)
