"""Settings of the exact IK solvers (torch-free)."""

from __future__ import annotations

from dataclasses import dataclass

from robot_embed.config.spec import (
    Spec,
    spec_field,
    validate,
)

#: Starts of the exact IK refinement: the model's answers, or random poses alone.
IK_INITS = ("model", "random")
IK_BACKENDS = ("native", "pybullet")


@dataclass(frozen=True, kw_only=True)
class IKConfig:
    """How IK is solved: the exact solvers' settings (every backend; ``tolerance`` bounds
    |FK(q) - target| in metres and ``angle_tolerance`` the rotation error in radians where
    an orientation is asked, and the native solvers iterate well past them; ``restarts``
    fresh random starts for the targets still unsolved), and for `robot-embed ik` where
    the exact refinement starts (random poses, or a run's ``ik_seeds``). Bulk work sets
    its own restarts: dataset generation (a target left unsolved is dropped) and design
    search."""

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
            "not faster on every arm, hence the default: docs/results/ik.md).",
            choices=IK_INITS,
        ),
    )
    restarts: int = spec_field(
        48,
        Spec(
            "Restarts of the exact LM for targets not yet solved (how many each count "
            "solves: docs/results/ik.md).",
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
