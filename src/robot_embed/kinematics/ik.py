"""Inverse kinematics behind one interface, :func:`solve_ik`, with two backends.

- ``native``: batched Levenberg–Marquardt in torch over a whole :class:`TreeGroup` at
  once (:mod:`.spatial_ik`), with one stop and restart policy for every robot and a kernel
  per kind of task: a closed chain's keeps its loops closed (:mod:`.loops`), the paper's
  planar reachers' solves a 2×2 system per step (:mod:`.planar_ik`).
- ``pybullet``: ``calculateInverseKinematics`` on the exported URDF, as the paper did;
  kept for fidelity and as the speed/accuracy reference (:mod:`.pybullet_ik`).

Targets are either the planar pipeline's (B, 2) positions of the primary EE, or
:class:`IKTargets`: positions, and optionally orientations, of one or several EEs.
Whatever the backend, the residuals are measured with this library's FK in the group's
dtype, so one acceptance rule judges them all.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from robot_embed.config.ik import IK_BACKENDS, IKConfig
from robot_embed.config.spec import check_choice
from robot_embed.errors import InputError
from robot_embed.kinematics.fk import wrap_angle
from robot_embed.kinematics.ik_setup import IKResult, IKTargets, planar_targets, residuals
from robot_embed.kinematics.loops import ClosedChainSolver, loop_residuals
from robot_embed.kinematics.planar_ik import PlanarSolver
from robot_embed.kinematics.spatial_ik import SpatialSolver, solve_spatial
from robot_embed.kinematics.table import TreeGroup, group_trees
from robot_embed.robots.tree import KinematicTree

BACKENDS = IK_BACKENDS
#: The seed of the random starts of :func:`solve_robots` (a fixed answer for fixed input).
REFINE_SEED = 0


def solve_ik(
    group: TreeGroup,
    robot: Tensor,
    targets: Tensor | IKTargets,
    generator: torch.Generator,
    settings: IKConfig | None = None,
    backend: str = "native",
    seed: Tensor | None = None,
    seeds_only: bool = False,
) -> IKResult:
    """Joint positions that put each sample's EEs on their targets, to ``settings``
    (default :class:`IKConfig`'s: 1e-6 m and rad, 48 restarts; bulk work such as dataset
    generation passes its own).

    Shapes:
        robot: (B,) index into ``group.trees``; targets: (B, 2) metres (planar, primary EE)
            or :class:`IKTargets`; seed: optional (B, J) starting joint positions (learned
            seeds), or (B, S, J) for S candidates per sample, used where their task error
            is below the best random candidate's; random starts otherwise, and for every
            restart. ``seeds_only``: LM from exactly the (B, J) seeds, no random candidate
            competing (where each start leads, as when counting distinct solutions).
        returns :class:`IKResult`: joint positions (B, J), residuals (B,).
    """
    settings = settings or IKConfig()
    check_choice("IK backend", backend, BACKENDS)
    count, width = robot.shape[0], group.n_joints
    if seed is not None and (
        seed.ndim not in (2, 3) or (seed.shape[0], seed.shape[-1]) != (count, width)
    ):
        raise InputError(
            f"expected seeds of shape ({count}, {width}) or ({count}, S, {width}), "
            f"got {tuple(seed.shape)}"
        )
    if seeds_only and (seed is None or seed.ndim != 2 or backend != "native"):
        raise InputError("seeds_only needs (B, J) seeds and the native backend")
    planar = isinstance(targets, Tensor)
    if planar:
        if targets.ndim != 2 or targets.shape[-1] != 2 or targets.shape[0] != robot.shape[0]:
            raise InputError(f"expected planar targets of shape (B, 2), got {tuple(targets.shape)}")
        spatial_targets = planar_targets(group, targets.to(group.dtype))
    else:
        spatial_targets = targets
    iterations = torch.zeros(robot.shape[0], dtype=torch.long)
    if count == 0:  # no target: nothing to start from
        none = torch.zeros(0, dtype=group.dtype)
        return IKResult(torch.zeros(0, width, dtype=group.dtype), none, none.clone(), iterations)
    if backend == "pybullet":
        from robot_embed.kinematics.pybullet_ik import solve_pybullet

        joint_positions = solve_pybullet(group, robot, spatial_targets, generator, settings)
    else:
        kernel = solver_type(group, spatial_targets)
        joint_positions, _, _, iterations = solve_spatial(
            group, robot, spatial_targets, generator, settings, seed, kernel, seeds_only
        )
    if planar and group.planar:  # every planar joint lies in (-π, π]: wrap them all
        joint_positions = wrap_angle(joint_positions)
    else:
        wraps = group.wraps.index_select(0, robot)[:, group.joint_nodes]
        joint_positions = torch.where(wraps, wrap_angle(joint_positions), joint_positions)
    position, angle = residuals(group, robot, joint_positions, spatial_targets)
    if group.trees[0].loops:  # an answer that leaves a loop open is no answer
        position = position.maximum(loop_residuals(group, robot, joint_positions))
    return IKResult(joint_positions, position, angle, iterations)


def solver_type(group: TreeGroup, targets: IKTargets) -> type[SpatialSolver]:
    """The LM kernel for ``targets`` on ``group``: a closed chain's keeps its loops closed;
    planar trees aimed by the position of their primary EE alone, in their plane, take the
    2×2 kernel."""
    if group.trees[0].loops:
        return ClosedChainSolver
    primary = targets.end_effectors.numel() == 1 and int(targets.end_effectors[0]) == group.ee
    in_plane = bool((targets.position[..., 2] == 0).all())
    if group.planar and primary and in_plane and targets.rotation is None:
        return PlanarSolver
    return SpatialSolver


def solve_robots(
    robots: Sequence[KinematicTree],
    position: Tensor,
    rotation: Tensor | None = None,
    settings: IKConfig | None = None,
    seed: Tensor | None = None,
    refine: bool = True,
    end_effectors: Sequence[int] | None = None,
) -> IKResult:
    """Exact IK of any robots (a mix of topologies) to their EEs' targets: the native LM
    from random starts, or from learned seeds ``seed`` (R, J), or (R, S, J) for S candidate
    starts per target, with random restarts where a start stalls; one batch per topology.
    ``refine=False`` measures the seeds alone (unrefined: the first is the answer).
    ``settings`` default to :class:`IKConfig`'s (1e-6 m and rad, 48 restarts). This is the
    way in from robots (``robot-embed ik``; learned seeds are a run's
    :meth:`~robot_embed.runs.LoadedRun.ik_seeds`); :func:`solve_ik` is the same solver on
    one :class:`TreeGroup`.

    Shapes: position (R, K, 3), rotation (R, K, 3, 3) or None, padded past each robot's EEs;
    returns joint positions (R, J) zero-padded, residuals (R,). The targets are for each
    robot's first K EEs, or for its EEs ``end_effectors`` (K indices into its
    ``end_effectors``: ``robot-embed ik`` with EEs named by ``--ee``, where a closed chain's
    loop anchors are EEs too).
    """
    settings = settings or IKConfig()
    if seed is None and not refine:
        raise InputError("refine=False measures seeds and has none to measure: pass seed=")
    count = len(robots)
    out = torch.zeros(count, max(r.n_joints for r in robots), dtype=torch.float64)
    residual, angle = (
        torch.zeros(count, dtype=torch.float64),
        torch.zeros(count, dtype=torch.float64),
    )
    iterations = torch.zeros(count, dtype=torch.long)
    generator = torch.Generator().manual_seed(REFINE_SEED)
    for members in group_trees(robots):
        trees, robot = unique_robots([robots[i] for i in members])
        group = TreeGroup.from_trees(trees)
        rows = torch.as_tensor(members)
        # The targets given: every EE (a refinement), or the model's slots (its answer).
        k, j = min(group.end_effectors.numel(), position.shape[1]), group.n_joints
        slots = torch.arange(k) if end_effectors is None else torch.as_tensor(end_effectors)
        targets = IKTargets(
            position[rows, :k].double(),
            group.end_effectors[slots],
            None if rotation is None else rotation[rows, :k].double(),
        )
        start = None
        if seed is not None:
            lower = group.lower[:, group.joint_nodes][robot]
            upper = group.upper[:, group.joint_nodes][robot]
            if seed.ndim == 3:
                lower, upper = lower[:, None], upper[:, None]
            start = torch.minimum(torch.maximum(seed[rows, ..., :j].double(), lower), upper)
        if refine:
            result = solve_ik(group, robot, targets, generator, settings, seed=start)
            start, iterations[rows] = result.joint_positions, result.iterations
        elif start is not None and start.ndim == 3:
            start = start[:, 0]
        assert start is not None
        out[rows, :j] = start
        residual[rows], angle[rows] = residuals(group, robot, start, targets)
    return IKResult(out, residual, angle, iterations)


def unique_robots(robots: Sequence[KinematicTree]) -> tuple[list[KinematicTree], Tensor]:
    """The distinct robot objects of ``robots`` in first-seen order, and each entry's index
    among them (R,): a robot given for many targets is flattened and embedded once."""
    first: dict[int, int] = {}
    index = [first.setdefault(id(robot), len(first)) for robot in robots]
    trees = list({id(robot): robot for robot in robots}.values())
    return trees, torch.as_tensor(index)
