"""Exact IK from learned seeds against random seeds: the same targets, the same solver.

A learned IK earns its keep as a warm start (cuRobo and PyRoki refine seeds to exact
solutions): here the native LM refines either the model's answer or random poses to
1e-6 m and 1e-6 rad, and we count what each start costs: the share solved, LM iterations
per target (restarts included), and the wall time with the network's forward pass.
"""

from __future__ import annotations

import time

import torch

from robot_embed.kinematics.fk import TreeGroup
from robot_embed.kinematics.ik import solve_ik
from robot_embed.kinematics.ik_setup import IKSettings, IKTargets, random_joint_positions
from robot_embed.robots.tree import KinematicTree
from robot_embed.runs import LoadedRun


def reachable_targets(tree: KinematicTree, count: int, seed: int) -> tuple[TreeGroup, IKTargets]:
    """Full-pose targets of every EE, from FK of random joint positions inside the limits."""
    group = TreeGroup.from_trees([tree])
    robot = torch.zeros(count, dtype=torch.long)
    q = random_joint_positions(group, robot, torch.Generator().manual_seed(seed))
    frames = group.fk(robot, q)[group.end_effectors]
    return group, IKTargets(frames.position, group.end_effectors, frames.rotation)


def compare_seeds(
    run: LoadedRun, tree: KinematicTree, count: int, seed: int, settings: IKSettings
) -> dict[str, dict[str, float]]:
    """{"random": ..., "learned": ...}: solved share, mean LM iterations and seconds for
    ``count`` full-pose targets of ``tree``."""
    group, targets = reachable_targets(tree, count, seed)
    robot = torch.zeros(count, dtype=torch.long)
    out = {}
    start = time.perf_counter()
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(seed + 1), settings)
    out["random"] = _summary(result, settings, time.perf_counter() - start)
    start = time.perf_counter()
    learned = run.solve(
        [tree] * count, targets.position.float(), targets.rotation.float(), True, settings
    )
    out["learned"] = _summary(learned, settings, time.perf_counter() - start)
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
