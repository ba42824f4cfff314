"""What `evaluate` scores and what `visualize` draws (torch-free)."""

from __future__ import annotations

from dataclasses import dataclass

from robot_embed.config.spec import (
    Spec,
    spec_field,
    validate,
)

#: Points of a t-SNE map (`visualize tsne --points`, and every preset's but the ones that
#: say otherwise).
TSNE_POINTS = 2000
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
