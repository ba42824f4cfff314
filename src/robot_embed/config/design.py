"""Design search: the design space, objective and method (torch-free)."""

from __future__ import annotations

from dataclasses import dataclass

from robot_embed.config.spec import (
    Spec,
    parse_int_set,
    spec_field,
    validate,
)

DESIGN_METHODS = ("cma", "embedding", "gradient", "random")
#: The most joints a searched arm may have.
MAX_DESIGN_DOF = 12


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
