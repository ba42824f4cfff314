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
"""

from __future__ import annotations

import time
from dataclasses import replace

import torch

from robot_embed.kinematics.ik_setup import IKSettings, IKTargets, random_joint_positions
from robot_embed.kinematics.table import TreeGroup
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


def reachable_targets(tree: KinematicTree, count: int, seed: int) -> tuple[TreeGroup, IKTargets]:
    """Full-pose targets of every EE, from FK of random joint positions inside the limits
    (a stream of ``seed`` apart from the solvers' candidates)."""
    group = TreeGroup.from_trees([tree])
    robot = torch.zeros(count, dtype=torch.long)
    generator = torch.Generator().manual_seed(mixed_seed(seed, _TARGET_STREAM))
    q = random_joint_positions(group, robot, generator)
    frames = group.fk(robot, q)[group.end_effectors]
    return group, IKTargets(frames.position, group.end_effectors, frames.rotation)


def compare_seeds(
    run: LoadedRun, tree: KinematicTree, count: int, seed: int, settings: IKSettings
) -> dict[str, dict[str, float]]:
    """{"random": ..., "decoder": ..., "learned": ...}: solved share, mean LM iterations
    and seconds for ``count`` full-pose targets of ``tree``, from random starts, from the
    IK decoder's answers (every hypothesis of a mixture), and from them with the top one
    moved by the descent through the learned FK; see the module docstring for the rest."""
    _, targets = reachable_targets(tree, count, seed)
    robots = [tree] * count

    def timed(init: str, steps: int, restarts: int) -> dict[str, float]:
        start = time.perf_counter()
        result = run.solve(
            robots,
            targets.position,
            targets.rotation,
            settings=replace(settings, restarts=restarts),
            descent_steps=steps,
            init=init,
        )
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


def _summary(result: object, settings: IKSettings, seconds: float) -> dict[str, float]:
    solved = result.solved(settings)  # type: ignore[attr-defined]
    iterations = result.iterations.double()  # type: ignore[attr-defined]
    return {
        "solved": float(solved.double().mean()),
        "mean_iterations": float(iterations.mean()),
        "seconds": seconds,
        "targets_per_second": solved.numel() / max(seconds, 1e-9),
    }
