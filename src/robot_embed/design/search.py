"""Design search: find the arm that reaches a task's targets, judged by exact IK.

Every method asks one :class:`~robot_embed.design.scoring.ExactScorer` to score its
candidates, so all of them pay the same for an evaluation (one design scored on every
target) and stop at the same budget:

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

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import Tensor

from robot_embed.config.design import DESIGN_METHODS, DesignConfig
from robot_embed.config.spec import check_choice
from robot_embed.design.embedding import embedding_search
from robot_embed.design.gradient import gradient_search
from robot_embed.design.scoring import BudgetSpent, Evaluated, ExactScorer, Task
from robot_embed.design.space import Design, bounds, decode, sample
from robot_embed.robots.tree import KinematicTree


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
