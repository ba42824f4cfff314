"""Design search: find the arm that reaches a task's targets, judged by exact IK.

Every method asks one :class:`ExactScorer` to score its candidates, so all of them pay the
same for an evaluation (one design scored on every target) and stop at the same budget:

- ``random``: designs drawn uniformly from the space;
- ``cma``: CMA-ES (``cma``) on the raw parameters, normalised to the unit box, one
  strategy per joint count in the range, asked in turn so each gets an equal share of the
  budget (a type gene thresholded at 0 relaxes the revolute/prismatic choice);
- ``gradient``: gradient descent on the exact kinematics (:mod:`.gradient`);
- ``embedding``: search in a learned structure-embedding space (:mod:`.embedding`).

The objective is the reached fraction minus ``size_weight`` × size (total link length,
metres): reach first, then the smaller arm.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import Tensor

from robot_embed.configs import DESIGN_METHODS, DesignConfig, check_choice
from robot_embed.design.embedding import embedding_search
from robot_embed.design.gradient import gradient_search
from robot_embed.design.space import Design, bounds, decode, sample, size
from robot_embed.errors import InputError
from robot_embed.kinematics.fk import TreeGroup, group_trees
from robot_embed.kinematics.ik import solve_ik
from robot_embed.kinematics.ik_setup import IKSettings, IKTargets, require_finite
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


def ik_settings(config: DesignConfig) -> IKSettings:
    """The exact IK's settings for a search: its tolerance is what "reached" means."""
    return IKSettings(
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
    settings: IKSettings,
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
    for members in group_trees(trees):
        group = TreeGroup.from_trees([trees[i] for i in members])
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


# ---------------------------------------------------------------------- methods
def _random(config: DesignConfig, scorer: ExactScorer, rng: np.random.Generator) -> Iterator[int]:
    while True:
        scorer.score(sample(config, rng, config.population))
        yield len(scorer.history)


def _cma(config: DesignConfig, scorer: ExactScorer, rng: np.random.Generator) -> Iterator[int]:
    import cma

    strategies = {}
    for dof in config.dof:
        low, high = bounds(config, dof)
        seed = int(rng.integers(1, 2**31 - 1))
        options = {"bounds": [0.0, 1.0], "popsize": config.population, "seed": seed}
        options["verbose"] = -9
        strategies[dof] = (
            cma.CMAEvolutionStrategy(np.full(low.size, 0.5), 0.3, options),
            low,
            high,
        )
    while True:
        for dof, (strategy, low, high) in strategies.items():
            unit = strategy.ask()
            designs = [Design(dof, low + (high - low) * np.asarray(x)) for x in unit]
            scored = scorer.score(designs)
            yield len(scorer.history)
            if len(scored) < len(unit):  # the budget ended inside this generation
                return
            strategy.tell(unit, [-s.score for s in scored])


METHODS: dict[str, Callable[[DesignConfig, ExactScorer, np.random.Generator], Iterator[int]]] = {
    "random": _random,
    "cma": _cma,
    "gradient": gradient_search,
    "embedding": embedding_search,
}


@dataclass
class SearchResult:
    """The best design found (as a tree and as parameters) and every evaluated design."""

    best: KinematicTree
    best_record: Evaluated
    history: list[Evaluated] = field(default_factory=list)


def search(
    task: Task | Tensor,
    space: DesignConfig | None = None,
    *,
    method: str | None = None,
    budget: int | None = None,
    seed: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> SearchResult:
    """Search ``space`` (a :class:`DesignConfig`; its defaults if ``None``) for the arm that
    best reaches ``task`` (a :class:`Task`, or target positions (T, 3)) until ``budget``
    exact evaluations are spent; ``method``, ``budget`` and ``seed`` override the config's.

    ``progress(evaluations_so_far)`` is called after every batch.
    """
    given = {"method": method, "budget": budget, "seed": seed}
    config = replace(space or DesignConfig(), **{k: v for k, v in given.items() if v is not None})
    task = task if isinstance(task, Task) else Task(torch.as_tensor(task, dtype=torch.float64))
    check_choice("design method", config.method, DESIGN_METHODS)
    task.check_reach(config)
    scorer = ExactScorer(task, config, config.method)
    rng = np.random.default_rng(config.seed)
    try:
        for done in METHODS[config.method](config, scorer, rng):
            if progress is not None:
                progress(done)
    except BudgetSpent:
        pass
    best = max(scorer.history, key=lambda r: (r.score, -r.evaluation))
    return SearchResult(decode(config, best.design, "best"), best, scorer.history)
