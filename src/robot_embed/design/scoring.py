"""Scoring designs exactly: a task's targets, the batched exact IK of many designs on all
of them, and the one budget counter that every search method spends (one evaluation = one
design scored on every target)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from robot_embed.config.design import DesignConfig
from robot_embed.config.ik import IKConfig
from robot_embed.design.space import Design, decode, size
from robot_embed.errors import InputError
from robot_embed.kinematics.ik import solve_ik
from robot_embed.kinematics.ik_setup import IKTargets, require_finite
from robot_embed.kinematics.table import tree_groups
from robot_embed.robots.tree import KinematicTree


@dataclass(frozen=True)
class Task:
    """EE targets of one serial arm: positions (T, 3) metres in the base frame and
    optionally rotations (T, 3, 3)."""

    position: Tensor
    rotation: Tensor | None = None

    def __post_init__(self) -> None:
        if self.position.ndim != 2 or self.position.shape[-1] != 3 or not len(self.position):
            raise InputError(f"expected targets (T, 3), got {tuple(self.position.shape)}")
        if self.rotation is not None and self.rotation.shape != (len(self.position), 3, 3):
            raise InputError(
                f"expected target rotations (T, 3, 3), got {tuple(self.rotation.shape)}"
            )
        require_finite(self.position, self.rotation, "targets")

    def check_reach(self, config: DesignConfig) -> None:
        """Refuse targets that no design of the space can reach."""
        far = float(torch.linalg.vector_norm(self.position, dim=-1).max())
        if far > config.max_reach:
            raise InputError(
                f"a target lies {far:.3f} m from the base, beyond the {config.max_reach:.3f} m "
                "that the largest design reaches; raise --max-link or the --dof range"
            )


@dataclass
class Evaluated:
    """One scored design, in the order the budget counter saw it."""

    method: str
    evaluation: int
    design: Design
    reached: float
    size: float
    score: float
    seconds: float


class BudgetSpent(Exception):
    """The scorer refused a batch: the budget of exact evaluations is used up."""


def ik_settings(config: DesignConfig) -> IKConfig:
    """The exact IK's settings for a search: its tolerance is what "reached" means."""
    return IKConfig(
        tolerance=config.tolerance_mm * 1e-3,
        angle_tolerance=math.radians(config.tolerance_deg),
        restarts=config.ik_restarts,
    )


class ExactScorer:
    """Scores designs on every target of ``task`` by the exact LM IK (joint limits
    respected, random restarts), many designs and targets in one batched call per joint
    count; counts the evaluations against ``config.budget``."""

    def __init__(self, task: Task, config: DesignConfig, method: str) -> None:
        self.task, self.config, self.method = task, config, method
        self.settings = ik_settings(config)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.history: list[Evaluated] = []
        #: The IK solutions (D, T, J) of the last scored batch (the gradient method's start).
        self.solutions: Tensor | None = None
        self.started = time.perf_counter()

    @property
    def left(self) -> int:
        return self.config.budget - len(self.history)

    def score(self, designs: list[Design], seeds: Tensor | None = None) -> list[Evaluated]:
        """Score ``designs`` (at most what the budget has left; :class:`BudgetSpent` when
        nothing is left), the IK started from ``seeds`` (D, T, J) where given. The scored
        designs' IK solutions are kept in ``solutions`` (D, T, J)."""
        if self.left <= 0:
            raise BudgetSpent
        designs = designs[: self.left]
        seeds = None if seeds is None else seeds[: len(designs)]
        _, self.solutions, solved = solve_designs(
            self.task, self.config, designs, self.settings, self.generator, seeds
        )
        reached = solved.double().mean(-1)
        seconds = time.perf_counter() - self.started
        out = []
        for design, fraction in zip(designs, reached.tolist(), strict=True):
            metres = size(self.config, design)
            score = fraction - self.config.size_weight * metres
            record = Evaluated(
                self.method, len(self.history), design, fraction, metres, score, seconds
            )
            self.history.append(record)
            out.append(record)
        return out


def solve_designs(
    task: Task,
    config: DesignConfig,
    designs: list[Design],
    settings: IKConfig,
    generator: torch.Generator,
    seeds: Tensor | None = None,
) -> tuple[list[KinematicTree], Tensor, Tensor]:
    """The exact IK of every target on every design: (trees, joint positions (D, T, J)
    zero-padded to the widest design, solved (D, T) bool). ``seeds`` (D, T, J'): starting
    joint positions, zero-padded (used where better than the random starts)."""
    trees = [decode(config, d, f"design{i}") for i, d in enumerate(designs)]
    count, widest = len(task.position), max(d.dof for d in designs)
    q = torch.zeros(len(designs), count, widest, dtype=torch.float64)
    solved = torch.zeros(len(designs), count, dtype=torch.bool)
    for members, group in tree_groups(trees):
        robot = torch.arange(len(members)).repeat_interleave(count)
        rotation = None
        if task.rotation is not None:
            rotation = task.rotation.double().repeat(len(members), 1, 1)[:, None]
        targets = IKTargets(
            task.position.double().repeat(len(members), 1)[:, None],
            group.end_effectors[:1],
            rotation,
        )
        seed = None
        if seeds is not None:
            seed = seeds[members, :, : group.n_joints].reshape(-1, group.n_joints).double()
        result = solve_ik(group, robot, targets, generator, settings, seed=seed)
        rows = torch.as_tensor(members)
        q[rows, :, : group.n_joints] = result.joint_positions.view(len(members), count, -1)
        solved[rows] = result.solved(settings).view(len(members), count)
    return trees, q, solved
