"""PyBullet's ``calculateInverseKinematics`` behind the :func:`solve_ik` interface.

It runs at the fastest settings that reach the native solver's acceptance (measured in
``benchmarks/bench_generate.py`` and ``benchmarks/bench_kinematics.py``): each try starts
from a fresh random pose passed as ``currentPositions`` (no ``resetJointState``), runs at
most 100 iterations, and all tries of a round are checked with one batched FK of this
library instead of a ``getLinkState`` per try; the unsolved (off target, or outside the
joint limits, which PyBullet's IK ignores) go to the next round.

Traps measured on these robots and avoided here:

- default joint damping (0.5) leaves a median error of 50–130 mm: pass ``jointDamping`` 1e-6;
- PyBullet caches a URDF by file name: every robot gets a file of its own;
- IK state goes stale after ``removeBody``: ``resetSimulation`` for every robot;
- ``IK_SDLS`` segfaults in 3.2.7: the default solver (DLS) is used;
- URDF joint limits are ignored by its IK: a solution outside them counts as unsolved;
- PyBullet has no mimic joints, and orientation targets for one EE only: both refused.
"""

from __future__ import annotations

import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from robot_embed.config.ik import IKConfig
from robot_embed.errors import InputError
from robot_embed.kinematics.fk import wrap_angle
from robot_embed.kinematics.ik_setup import IKTargets, random_joint_positions, residuals
from robot_embed.kinematics.table import TreeGroup
from robot_embed.robots.tree import KinematicTree
from robot_embed.robots.urdf import to_urdf

MAX_ITERATIONS = 100


@contextmanager
def pybullet_robot(tree: KinematicTree, client: int, folder: Path) -> Iterator[int]:
    """Load ``tree`` into a freshly reset simulation; yields the body id."""
    import pybullet

    pybullet.resetSimulation(physicsClientId=client)
    path = folder / f"robot_{uuid.uuid4().hex}.urdf"
    path.write_text(to_urdf(tree))
    try:
        yield pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
    finally:
        path.unlink(missing_ok=True)


@contextmanager
def pybullet_client() -> Iterator[tuple[int, Path]]:
    """A DIRECT (headless) PyBullet client and a scratch folder for URDF files."""
    import pybullet

    client = pybullet.connect(pybullet.DIRECT)
    try:
        with tempfile.TemporaryDirectory(prefix="robot_embed_pb_") as folder:
            yield client, Path(folder)
    finally:
        pybullet.disconnect(physicsClientId=client)


def _xyzw(rotation: np.ndarray) -> list[float]:
    """A rotation matrix as PyBullet's quaternion (x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rotation).as_quat().tolist()


def solve_pybullet(
    group: TreeGroup,
    robot: Tensor,
    targets: IKTargets,
    generator: torch.Generator,
    settings: IKConfig,
    max_iterations: int = MAX_ITERATIONS,
    residual_threshold: float = 1e-12,
) -> Tensor:
    """(B, J) joint positions from PyBullet (see the module docstring)."""
    import pybullet

    if group.has_mimic:
        raise InputError("PyBullet's IK has no mimic joints; use the native IK backend")
    ees = targets.end_effectors.tolist()
    if targets.rotation is not None and len(ees) > 1:
        raise InputError("PyBullet's IK takes an orientation for one end effector only")
    out = random_joint_positions(group, robot, generator)
    position = targets.position.numpy()
    rotation = None if targets.rotation is None else targets.rotation.numpy()
    damping = [1e-6] * group.n_joints
    with pybullet_client() as (client, folder):
        for r in torch.unique(robot).tolist():
            rows = torch.nonzero(robot == r).squeeze(-1)
            with pybullet_robot(group.trees[r], client, folder) as body:
                todo = rows
                for attempt in range(settings.restarts + 1):
                    if attempt:
                        out[todo] = random_joint_positions(group, robot[todo], generator)
                    for row in todo.tolist():
                        start = out[row].tolist()
                        if len(ees) == 1:
                            extra = (
                                {}
                                if rotation is None
                                else {"targetOrientation": _xyzw(rotation[row, 0])}
                            )
                            solution = pybullet.calculateInverseKinematics(
                                body,
                                ees[0],
                                position[row, 0].tolist(),
                                currentPositions=start,
                                jointDamping=damping,
                                maxNumIterations=max_iterations,
                                residualThreshold=residual_threshold,
                                physicsClientId=client,
                                **extra,
                            )
                        else:
                            solution = pybullet.calculateInverseKinematics2(
                                body,
                                ees,
                                position[row].tolist(),
                                currentPositions=start,
                                jointDamping=damping,
                                maxNumIterations=max_iterations,
                                residualThreshold=residual_threshold,
                                physicsClientId=client,
                            )
                        out[row] = torch.as_tensor(solution, dtype=out.dtype)
                    # The unsolved retry: off target, or (PyBullet's IK ignores the URDF's
                    # limits) outside the joint limits once continuous joints are wrapped.
                    sub = robot[todo]
                    wraps = group.wraps.index_select(0, sub)[:, group.joint_nodes]
                    q = torch.where(wraps, wrap_angle(out[todo]), out[todo])
                    pos, ang = residuals(group, sub, q, targets.rows(todo))
                    inside = group.within_limits(sub, group.node_positions(sub, q))
                    todo = todo[
                        (pos > settings.tolerance) | (ang > settings.angle_tolerance) | ~inside
                    ]
                    if todo.numel() == 0:
                        break
    return out
