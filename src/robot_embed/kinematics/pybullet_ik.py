"""PyBullet's ``calculateInverseKinematics`` behind the :func:`solve_ik` interface.

Traps measured on these arms and avoided here:

- default joint damping (0.5) leaves a median error of 50–130 mm: pass ``jointDamping`` 1e-6;
- PyBullet caches a URDF by file name: every robot gets a file of its own;
- IK state goes stale after ``removeBody``: ``resetSimulation`` for every robot;
- ``IK_SDLS`` segfaults in 3.2.7: the default solver (DLS) is used;
- URDF joint limits are ignored: the caller checks limits after wrapping;
- each solve starts from a fresh random pose, never from the previous sample's state.
"""

from __future__ import annotations

import math
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from torch import Tensor

from robot_embed.kinematics.fk import TreeGroup
from robot_embed.kinematics.ik import IKSettings, random_node_angles
from robot_embed.robots.tree import KinematicTree
from robot_embed.robots.urdf import to_urdf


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


def solve_pybullet(
    group: TreeGroup,
    robot: Tensor,
    targets: Tensor,
    generator: torch.Generator,
    settings: IKSettings,
    max_iterations: int = 1000,
    residual_threshold: float = 1e-12,
) -> Tensor:
    """(B, J) joint angles from PyBullet, at its most accurate settings."""
    import pybullet

    joints = group.joint_nodes.tolist()
    out = torch.zeros(robot.shape[0], len(joints), dtype=targets.dtype)
    with pybullet_client() as (client, folder):
        for r in torch.unique(robot).tolist():
            rows = torch.nonzero(robot == r).squeeze(-1)
            with pybullet_robot(group.trees[r], client, folder) as body:
                for row in rows.tolist():
                    best, best_err = None, float("inf")
                    for _ in range(settings.restarts + 1):
                        start = random_node_angles(group, robot[row : row + 1], generator)[0]
                        for node in joints:
                            pybullet.resetJointState(
                                body, node, float(start[node]), physicsClientId=client
                            )
                        target = [float(targets[row, 0]), float(targets[row, 1]), 0.0]
                        solution = pybullet.calculateInverseKinematics(
                            body,
                            group.ee,
                            target,
                            jointDamping=[1e-6] * len(joints),
                            maxNumIterations=max_iterations,
                            residualThreshold=residual_threshold,
                            physicsClientId=client,
                        )
                        for node, angle in zip(joints, solution, strict=True):
                            pybullet.resetJointState(body, node, angle, physicsClientId=client)
                        reached = pybullet.getLinkState(
                            body, group.ee, computeForwardKinematics=True, physicsClientId=client
                        )[0]  # the inertial frame: double precision, at the link origin
                        err = math.hypot(reached[0] - target[0], reached[1] - target[1])
                        q = torch.tensor(solution, dtype=targets.dtype)
                        if err < best_err:
                            best, best_err = q, err
                        if err <= settings.tolerance:
                            break
                    out[row] = best
    return out
