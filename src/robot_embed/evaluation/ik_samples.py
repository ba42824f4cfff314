"""Generative IK scored as IKFlow scores it: every sample's error by exact FK, the best of
K, the share inside the joint limits, and how many distinct solutions the samples lead to.

For one robot and full-pose targets from FK of random joint positions (the stream of
:func:`~robot_embed.evaluation.ik_seeds.reachable_targets`), the model draws K joint
configurations per target (:meth:`LoadedRun.sample_ik`: one batched pass, every sample
then moved by the descent through the model's own FK unless ``descent_steps=0``). A sample's
error is its worst EE's (position in mm, rotation in degrees); the best of K is the sample
of least mm + degrees. Diversity counts distinct exact solutions: LM from each sample
alone (no random candidates, no restarts) to 1e-6, then solutions further apart than
:data:`DISTINCT_RAD` in some joint are distinct; 64 uniform random starts, refined the
same way, give the reference count.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import torch
from torch import Tensor

from robot_embed.config.ik import IKConfig
from robot_embed.evaluation.ik_seeds import reachable_targets
from robot_embed.kinematics.ik import REFINE_SEED, solve_ik
from robot_embed.kinematics.ik_setup import IKTargets, random_joint_positions, residuals
from robot_embed.kinematics.table import TreeGroup
from robot_embed.robots.tree import KinematicTree
from robot_embed.runs import DESCENT_STEPS, LoadedRun

#: Two exact solutions are distinct when some joint differs by more than this (rad or m).
DISTINCT_RAD = 0.05
#: A sample is inside its limits to this (rad or m): float32 rounding of a clamped value.
LIMIT_SLACK = 1e-6
#: Random LM starts per target that the samples' distinct solutions are compared with.
RANDOM_STARTS = 64


def score_samples(
    run: LoadedRun,
    tree: KinematicTree,
    count: int,
    seed: int,
    k: int,
    settings: IKConfig,
    descent_steps: int = DESCENT_STEPS,
) -> dict[str, float]:
    """Medians over ``count`` targets of ``tree``: per-sample and best-of-``k`` errors,
    the share of samples inside the limits, distinct exact solutions from the samples and
    from :data:`RANDOM_STARTS` random starts, and the sampling's seconds (the samples as
    :meth:`LoadedRun.sample_ik` draws them with ``descent_steps``)."""
    group, targets = reachable_targets(tree, count, seed)
    start = time.perf_counter()
    samples = run.sample_ik([tree] * count, targets.position, targets.rotation, k, descent_steps)
    seconds = time.perf_counter() - start
    q = samples[..., : tree.n_joints].double().flatten(0, 1)  # (count * k, J), target-major
    robot = torch.zeros(count * k, dtype=torch.long)
    wide = _repeat(targets, k)
    position, angle = residuals(group, robot, q, wide)
    mm, degrees = (position * 1e3).view(count, k), torch.rad2deg(angle).view(count, k)
    best = (mm + degrees).argmin(1, keepdim=True)
    lower = group.lower[0, group.joint_nodes]
    upper = group.upper[0, group.joint_nodes]
    # To float32's resolution: a sample the descent clamped to a limit is stored in float32.
    inside = ((q >= lower - LIMIT_SLACK) & (q <= upper + LIMIT_SLACK)).all(-1)
    rng = torch.Generator().manual_seed(REFINE_SEED)
    starts = random_joint_positions(
        group, torch.zeros(count * RANDOM_STARTS, dtype=torch.long), rng
    )
    return {
        "samples": k,
        "sample_position_mm": float(mm.median()),
        "sample_rotation_deg": float(degrees.median()),
        "best_position_mm": float(mm.gather(1, best).median()),
        "best_rotation_deg": float(degrees.gather(1, best).median()),
        "inside_limits": float(inside.double().mean()),
        "distinct_from_samples": _distinct(group, targets, q, k, settings),
        "distinct_from_random": _distinct(group, targets, starts, RANDOM_STARTS, settings),
        "seconds": seconds,
    }


def _repeat(targets: IKTargets, k: int) -> IKTargets:
    """Each target repeated ``k`` times in a row (target-major)."""
    rotation = None if targets.rotation is None else targets.rotation.repeat_interleave(k, 0)
    return IKTargets(targets.position.repeat_interleave(k, 0), targets.end_effectors, rotation)


def _distinct(
    group: TreeGroup, targets: IKTargets, starts: Tensor, k: int, settings: IKConfig
) -> float:
    """Median over targets of the distinct exact solutions that LM reaches from ``k``
    starts per target (``starts``: (count * k, J), target-major)."""
    count = targets.position.shape[0]
    robot = torch.zeros(count * k, dtype=torch.long)
    exact = replace(settings, restarts=0)
    generator = torch.Generator().manual_seed(0)  # unused: no restarts, no random starts
    result = solve_ik(
        group, robot, _repeat(targets, k), generator, exact, seed=starts, seeds_only=True
    )
    solved = result.solved(exact).view(count, k)
    q = result.joint_positions.view(count, k, -1)  # continuous joints wrapped
    rotates = group.rotates[0, group.joint_nodes] > 0
    gap = (q[:, :, None] - q[:, None]).abs()  # (count, k, k, J)
    near = torch.where(rotates, torch.minimum(gap, 2 * math.pi - gap), gap).amax(-1) <= DISTINCT_RAD
    # Greedy, every target at once: a solution counts unless near one already counted.
    kept = torch.zeros_like(solved)
    for j in range(k):
        kept[:, j] = solved[:, j] & ~(near[:, j] & kept).any(-1)
    counts = kept.sum(-1)
    return float(counts.double().median())
