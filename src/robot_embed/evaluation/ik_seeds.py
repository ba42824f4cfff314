"""Exact IK from learned seeds against random seeds: the same targets, the same solver.

A learned IK earns its keep as a warm start (cuRobo and PyRoki refine seeds to exact
solutions): here the native LM refines either the model's answers or random poses to
1e-6 m and 1e-6 rad, and we count what each start costs: the share solved, LM iterations
per target (restarts included), and the wall time with the network's forward pass. Both
draw their random candidates from the refinement's stream (:data:`REFINE_SEED`), and the
targets from a stream of their own, so that no candidate is a target's own pose.

Random starts also run with :data:`RESTART_LADDER` restarts, which buys success with time:
each model start is compared with the best random success within its own wall time
(``random_at_equal_time``), and random starts report their best success over the ladder
and what it cost (``best_solved``, ``best_seconds``).

Where the time goes (:func:`hard_targets`): the batched solver iterates until its last
target ends, so a few targets that need restart after restart set the wall time. A seed
wins only if it converges on those more often than a random start does; we count it.
"""

from __future__ import annotations

import time
from dataclasses import replace

import torch

from robot_embed.config.ik import IKConfig
from robot_embed.kinematics.ik import REFINE_SEED, solve_ik, solve_robots
from robot_embed.kinematics.ik_setup import IKTargets, random_joint_positions
from robot_embed.kinematics.table import TreeGroup
from robot_embed.kinematics.targets import random_targets
from robot_embed.robots.tree import KinematicTree
from robot_embed.runs import DESCENT_STEPS, LoadedRun
from robot_embed.seeds import mixed_seed

#: The starts compared: random poses, the IK decoder's answer, and that answer after the
#: descent through the learned FK.
STARTS = ("random", "decoder", "learned")
#: Tag of the targets' random stream.
_TARGET_STREAM = 0x1C
#: Restarts of the random-start solver, from cheapest to most successful.
RESTART_LADDER = (0, 2, 6, 12, 24, 48)
#: A target is hard where random starts need more LM iterations than this (restarts included).
HARD_ITERATIONS = 100


def reachable_targets(tree: KinematicTree, count: int, seed: int) -> tuple[TreeGroup, IKTargets]:
    """Full-pose targets of every EE, from FK of random joint positions inside the limits
    (:func:`random_targets`, on a stream of ``seed`` apart from the solvers' candidates)."""
    group = TreeGroup.from_trees([tree])
    position, rotation = random_targets(tree, count, mixed_seed(seed, _TARGET_STREAM))
    return group, IKTargets(position, group.end_effectors, rotation)


def compare_seeds(
    run: LoadedRun, tree: KinematicTree, count: int, seed: int, settings: IKConfig
) -> dict[str, dict[str, float]]:
    """{"random": ..., "decoder": ..., "learned": ...}: solved share, mean LM iterations
    and seconds for ``count`` full-pose targets of ``tree``, from random starts, from the
    IK decoder's answers (every hypothesis of a mixture), and from them with the top one
    moved by the descent through the learned FK; see the module docstring for the rest."""
    _, targets = reachable_targets(tree, count, seed)
    robots = [tree] * count

    def timed(init: str, steps: int, restarts: int) -> dict[str, float]:
        start = time.perf_counter()
        told = replace(settings, restarts=restarts)
        seeds = None
        if init == "model":
            seeds = run.ik_seeds(robots, targets.position, targets.rotation, steps)
        result = solve_robots(robots, targets.position, targets.rotation, told, seeds)
        return _summary(result, settings, time.perf_counter() - start)

    ladder = {r: timed("random", 0, r) for r in sorted({*RESTART_LADDER, settings.restarts})}
    best = max(ladder.values(), key=lambda r: (r["solved"], -r["seconds"]))
    default = ladder[settings.restarts]
    out = {"random": {**default, "best_solved": best["solved"], "best_seconds": best["seconds"]}}
    for name, steps in (("decoder", 0), ("learned", DESCENT_STEPS)):
        entry = timed("model", steps, settings.restarts)
        within = [r["solved"] for r in ladder.values() if r["seconds"] <= entry["seconds"]]
        out[name] = {**entry, "random_at_equal_time": max(within, default=0.0)}
    return out


def hard_targets(
    run: LoadedRun, tree: KinematicTree, count: int, seed: int, settings: IKConfig
) -> dict[str, float]:
    """The targets of :func:`compare_seeds` that random starts need more than
    :data:`HARD_ITERATIONS` LM iterations for, the solver's iterations (its loop runs
    until the last target ends) against the median target's, and on the hard targets the
    share of single starts (no restarts) that reach the tolerance: from each of the model's
    hypotheses (the pass alone) and from as many random poses."""
    group, targets = reachable_targets(tree, count, seed)
    result = solve_robots([tree] * count, targets.position, targets.rotation, settings)
    hard = torch.nonzero(result.iterations > HARD_ITERATIONS).squeeze(-1)
    out = {
        "hard": float(hard.numel()),
        "loop_iterations": float(result.iterations.max()),
        "median_iterations": float(result.iterations.double().median()),
    }
    if not hard.numel():
        return {**out, "converge_from_model": float("nan"), "converge_from_random": float("nan")}
    k, chosen = run.hypotheses, targets.rows(hard)
    samples = run.sample_ik([tree] * hard.numel(), chosen.position, chosen.rotation, k, 0)
    robot = torch.zeros(hard.numel() * k, dtype=torch.long)
    generator = torch.Generator().manual_seed(REFINE_SEED)
    repeated = targets.rows(hard.repeat_interleave(k))  # each target once per start
    single = replace(settings, restarts=0)
    for name, starts in (
        ("model", samples[..., : tree.n_joints].reshape(-1, tree.n_joints)),
        ("random", random_joint_positions(group, robot, generator)),
    ):
        result = solve_ik(group, robot, repeated, generator, single, seed=starts, seeds_only=True)
        reached = result.solved(single)
        out[f"converge_from_{name}"] = float(reached.double().mean())
    return out


def _summary(result: object, settings: IKConfig, seconds: float) -> dict[str, float]:
    solved = result.solved(settings)  # type: ignore[attr-defined]
    iterations = result.iterations.double()  # type: ignore[attr-defined]
    return {
        "solved": float(solved.double().mean()),
        "mean_iterations": float(iterations.mean()),
        "seconds": seconds,
        "targets_per_second": solved.numel() / max(seconds, 1e-9),
    }
