"""Poses of a group of robots: drawn, checked by the acceptance rule, kept per robot.

Three ways to draw candidates, one acceptance rule:

- ``workspace`` on planar trees (the paper): targets uniform by area over each arm's
  annulus, solved by IK (:mod:`robot_embed.kinematics.planar_ik`);
- ``workspace`` on spatial trees: targets spread uniformly over the occupied voxels of
  each robot's primary-EE workspace (from FK of random poses; every EE gets the target of
  the pose whose primary EE was picked), solved by IK from random starts;
- ``joint``: uniform in joint space, exact by construction.

A pose is kept only if FK(q) is within tolerance of its target (where there is one),
inside the joint limits, and no two non-adjacent links collide. The stored EE is the FK of
the stored joint positions, never a solver's reading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from robot_embed.config.data import GenerateConfig
from robot_embed.config.ik import IKConfig
from robot_embed.errors import InputError
from robot_embed.kinematics.collision import CollisionPairs, self_collides
from robot_embed.kinematics.fk import matrix_to_quaternion
from robot_embed.kinematics.ik import solve_ik
from robot_embed.kinematics.ik_setup import IKTargets, random_joint_positions
from robot_embed.kinematics.loops import ASSEMBLY_TOLERANCE, loop_residuals, random_assembled
from robot_embed.kinematics.planar_ik import sample_targets, workspace_radii
from robot_embed.kinematics.table import TreeGroup, tree_groups

#: Collision checks run in chunks of this many poses (bounded memory).
CHECK_CHUNK = 32_768
#: Voxels per axis of the spatial workspace grid.
VOXELS = 12
#: A robot whose capsules collide in every pose for more than this fraction of its link
#: pairs has a capsule radius that does not fit it (a few decorative links may touch).
MAX_ALWAYS = 0.5


@dataclass
class Poses:
    """Kept poses, robots in order. Shapes: robot (P,) index into the group's trees;
    joint_positions (P, J); ee_position (P, K, 3); ee_quaternion (P, K, 4), w first (for
    every robot, the planar reachers too)."""

    robot: np.ndarray
    joint_positions: np.ndarray
    ee_position: np.ndarray
    ee_quaternion: np.ndarray
    #: A closed chain's drawn inputs that did not assemble (dropped).
    unassembled: int = 0


#: Restarts of the exact LM while generating data: a target it leaves unsolved is dropped
#: and another drawn, so a few are enough (a dataset's bytes depend on this number).
GENERATION_RESTARTS = 6


def generation_ik(config: GenerateConfig) -> IKConfig:
    """The exact IK settings that dataset generation solves its targets with."""
    return IKConfig(tolerance=config.tolerance, restarts=GENERATION_RESTARTS)


def accept_poses(
    group: TreeGroup,
    pairs: CollisionPairs,
    robot: Tensor,
    joint_positions: Tensor,
    targets: Tensor | None,
    config: GenerateConfig,
) -> tuple[Tensor, Tensor, Tensor | None]:
    """The acceptance rule on (robot (B,), joint positions (B, J)): FK within
    ``config.tolerance`` of ``targets`` ((B, K, 3) for every EE, or (B, 2) for a planar
    primary EE; ``None`` in joint-space sampling), inside the joint limits (continuous
    joints already wrapped), and no two non-adjacent links in collision.

    Returns (kept (B,) bool, EE positions (B, K, 3), EE rotations (B, K, 3, 3) or None for
    the planar layout), all the FK of ``joint_positions``. The layout, not the robots,
    decides whether rotations are needed: a planar URDF in a spatial dataset has them.
    """
    kept, positions, rotations = [], [], []
    positions_only = group.planar and not config.spatial
    for rows in _chunks(robot):
        r, q = robot[rows], joint_positions[rows]
        if positions_only:
            nodes = group.positions(r, q)
            ee, ee_rotation = nodes[:, group.end_effectors], None
        else:
            frames = group.fk(r, q)
            nodes = frames.position
            ee = nodes[:, group.end_effectors]
            ee_rotation = frames.rotation[:, group.end_effectors]
        ok = group.within_limits(r, group.node_positions(r, q))
        if group.trees[0].loops:  # a closed chain's pose must close its loops
            ok &= loop_residuals(group, r, q) <= ASSEMBLY_TOLERANCE
        if targets is not None:
            t = targets[rows]
            if t.shape[-1] == 2:  # the planar pipeline's primary-EE targets
                error = torch.linalg.vector_norm(ee[:, 0, :2] - t, dim=-1)
            else:
                error = torch.linalg.vector_norm(ee - t, dim=-1).amax(-1)
            ok &= error <= config.tolerance
        ok &= ~self_collides(nodes, pairs, r, config.capsule_radius)
        kept.append(ok)
        positions.append(ee)
        rotations.append(ee_rotation)
    rotation = None if positions_only else torch.cat(rotations)  # type: ignore[arg-type]
    return torch.cat(kept), torch.cat(positions), rotation


def _chunks(robot: Tensor) -> list[slice]:
    """Slices of at most :data:`CHECK_CHUNK` samples, one robot each where ``robot`` comes
    in runs (its constants then broadcast instead of being gathered per sample)."""
    runs = torch.unique_consecutive(robot, return_counts=True)[1].tolist()
    if len(runs) * 64 > robot.shape[0]:  # short runs: chunks of mixed robots
        return [slice(s, s + CHECK_CHUNK) for s in range(0, robot.shape[0], CHECK_CHUNK)]
    out, start = [], 0
    for run in runs:
        out += [
            slice(s, min(s + CHECK_CHUNK, start + run))
            for s in range(start, start + run, CHECK_CHUNK)
        ]
        start += run
    return out


def _spread_targets(
    group: TreeGroup, robot_ids: Tensor, counts: np.ndarray, generator: torch.Generator
) -> Tensor:
    """(sum(counts), K, 3) targets per robot, spread uniformly over the occupied voxels of
    its primary EE's workspace (FK of 8 random poses per target)."""
    out = []
    for r, count in zip(robot_ids.tolist(), counts.tolist(), strict=True):
        if count == 0:
            continue
        draws = max(8 * count, 256)
        robot = torch.full((draws,), r, dtype=torch.long)
        ee = group.positions(robot, random_joint_positions(group, robot, generator))
        ee = ee[:, group.end_effectors]  # (M, K, 3)
        primary = ee[:, 0]
        low, high = primary.min(0).values, primary.max(0).values
        cell = (
            ((primary - low) / (high - low).clamp(min=1e-9) * VOXELS).long().clamp(max=VOXELS - 1)
        )
        voxel = (cell[:, 0] * VOXELS + cell[:, 1]) * VOXELS + cell[:, 2]
        occupied, inverse = torch.unique(voxel, return_inverse=True)
        pick_voxel = torch.randint(occupied.numel(), (count,), generator=generator)
        # A random member of each picked voxel: order members by voxel, index into runs.
        order = torch.argsort(inverse, stable=True)
        sizes = torch.bincount(inverse, minlength=occupied.numel())
        first = torch.cumsum(sizes, 0) - sizes
        offset = (
            torch.rand(count, generator=generator, dtype=torch.float64) * sizes[pick_voxel]
        ).long()
        out.append(ee[order[first[pick_voxel] + offset]])
    return torch.cat(out)


def _draw(
    group: TreeGroup,
    robot: Tensor,
    counts: np.ndarray,
    config: GenerateConfig,
    generator: torch.Generator,
    backend: str,
    radii: tuple[Tensor, Tensor] | None,
) -> tuple[Tensor, Tensor | None, int]:
    """Candidate joint positions for ``robot`` (B,) (``counts`` per robot, in order), their
    targets (``None`` in joint-space sampling), and how many of them a closed chain could
    not assemble."""
    if config.poses == "joint":  # a closed chain's passive joints assembled
        q, residual = random_assembled(group, robot, generator)
        return q, None, int((residual > ASSEMBLY_TOLERANCE).sum())
    ik_targets: Tensor | IKTargets
    if radii is not None:  # the planar pipeline: the annulus of the primary EE
        targets = ik_targets = sample_targets(radii[0][robot], radii[1][robot], generator)
    else:
        targets = _spread_targets(group, torch.arange(len(group.trees)), counts, generator)
        ik_targets = IKTargets(targets, group.end_effectors)
    settings = generation_ik(config)
    q = solve_ik(group, robot, ik_targets, generator, settings, backend).joint_positions
    return q, targets, 0


def _radii(
    group: TreeGroup, config: GenerateConfig, generator: torch.Generator
) -> tuple[Tensor, Tensor] | None:
    if config.poses == "workspace" and group.planar:
        return workspace_radii(group, generator)
    return None


def generate_poses(group: TreeGroup, config: GenerateConfig, generator: torch.Generator) -> Poses:
    """Exactly ``config.poses_per_robot`` kept poses for each robot of ``group``.

    Raises:
        InputError: a robot whose poses the acceptance rule keeps too rarely to fill.
    """
    n_robots = len(group.trees)
    pairs = CollisionPairs.from_trees(group.trees, config.capsule_radius)
    radii = _radii(group, config, generator)
    need = np.full(n_robots, config.poses_per_robot)
    kept: list[tuple] = []
    oversample = 1.15
    unassembled = 0
    for _ in range(100):
        if not need.any():
            break
        counts = np.ceil(need * oversample).astype(np.int64) + (need > 0)
        robot = torch.repeat_interleave(torch.arange(n_robots), torch.as_tensor(counts))
        q, targets, dropped = _draw(group, robot, counts, config, generator, config.ik, radii)
        unassembled += dropped
        ok_t, ee, rotation = accept_poses(group, pairs, robot, q, targets, config)
        ok, robot_np = ok_t.numpy(), robot.numpy()
        # Keep the first `need[r]` good poses of each robot, in sampling order.
        ok_before = np.concatenate([[0], np.cumsum(ok)])
        block_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = ok_before[:-1] - ok_before[block_start][robot_np]  # good poses before, per robot
        take = ok & (rank < need[robot_np])
        if rotation is None:  # the planar fast path: the kept poses' rotations alone
            rotation = group.fk(robot[take], q[take]).rotation[:, group.end_effectors]
        else:
            rotation = rotation[take]
        quaternion = matrix_to_quaternion(rotation).numpy()
        kept.append((robot_np[take], q.numpy()[take], ee.numpy()[take], quaternion))
        need -= np.bincount(robot_np[take], minlength=n_robots)
        oversample = min(4.0, oversample * 1.5)
    if need.any():
        bad = group.trees[int(np.flatnonzero(need)[0])]
        raise InputError(
            f"robot {bad.name}: the acceptance rule kept too few poses to fill it (IK "
            "misses, joint limits or self-collisions); lower --capsule-radius or the size"
        )
    robot = np.concatenate([k[0] for k in kept])
    order = np.argsort(robot, kind="stable")
    quaternions = np.concatenate([k[3] for k in kept])[order]
    return Poses(
        robot=robot[order],
        joint_positions=np.concatenate([k[1] for k in kept])[order],
        ee_position=np.concatenate([k[2] for k in kept])[order],
        ee_quaternion=quaternions,
        unassembled=unassembled,
    )


def acceptance_rate(
    group: TreeGroup, config: GenerateConfig, generator: torch.Generator, samples: int = 256
) -> float:
    """The fraction of candidate poses the acceptance rule keeps, from ``samples`` draws
    per robot (native IK): a quick pilot that refuses an impossible request up front."""
    n_robots = len(group.trees)
    robot = torch.arange(n_robots).repeat_interleave(samples)
    counts = np.full(n_robots, samples)
    radii = _radii(group, config, generator)
    q, targets, _ = _draw(group, robot, counts, config, generator, "native", radii)
    pairs = CollisionPairs.from_trees(group.trees, config.capsule_radius)
    if float(pairs.always.max()) > MAX_ALWAYS:  # capsules that touch whatever the pose
        return 0.0
    kept, _, _ = accept_poses(group, pairs, robot, q, targets, config)
    return float(kept.double().mean())


def per_robot_acceptance(
    trees: list, config: GenerateConfig, generator: torch.Generator, samples: int = 64
) -> np.ndarray:
    """(R,) the fraction of uniform joint-space poses of each robot that the acceptance
    rule keeps (limits and self-collision): the screen of random robot designs. A robot
    whose capsules touch whatever the pose scores 0, as in :func:`acceptance_rate`."""
    rates = np.zeros(len(trees))
    for members, group in tree_groups(trees):
        robot = torch.arange(len(members)).repeat_interleave(samples)
        q, _ = random_assembled(group, robot, generator)
        pairs = CollisionPairs.from_trees(group.trees, config.capsule_radius)
        kept, _, _ = accept_poses(group, pairs, robot, q, None, config)
        rate = kept.double().view(len(members), samples).mean(1).numpy()
        rates[members] = np.where(pairs.always.numpy() > MAX_ALWAYS, 0.0, rate)
    return rates
