"""The library's kinematics of an MJCF robot held against MuJoCo's own ``mj_kinematics``.

The tests and ``benchmarks/bench_mjcf.py`` judge the MJCF reader with it, and a user can
check a model of their own the same way: :func:`mujoco_deviation` maps joint positions to
MuJoCo's qpos, runs ``mj_kinematics`` and returns the largest difference over every body
and site the robot carries (positions in metres, rotation-matrix entries).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from robot_embed.kinematics.table import frame_poses
from robot_embed.robots.mjcf import qpos_from_joint_positions
from robot_embed.robots.tree import KinematicTree


def mujoco_frames(
    model: Any, tree: KinematicTree, qpos: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's poses of ``tree.source``'s frames at each qpos (B, nq): positions
    (B, F, 3) and rotations (B, F, 3, 3)."""
    import mujoco

    source, data = tree.source, mujoco.MjData(model)
    assert source is not None
    kinds = {"body": mujoco.mjtObj.mjOBJ_BODY, "site": mujoco.mjtObj.mjOBJ_SITE}
    ids = []
    for kind, name in zip(source.frame_kinds, source.frame_names, strict=True):
        found = mujoco.mj_name2id(model, kinds[kind], name)  # unnamed: `body<id>`, `site<id>`
        ids.append(found if found >= 0 else int(name.removeprefix(kind)))
    body = [i for i, k in enumerate(source.frame_kinds) if k == "body"]
    site = [i for i, k in enumerate(source.frame_kinds) if k == "site"]
    positions = np.zeros((len(qpos), len(ids), 3))
    rotations = np.zeros((len(qpos), len(ids), 3, 3))
    for row, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for rows, xpos, xmat in (
            (body, data.xpos, data.xmat),
            (site, data.site_xpos, data.site_xmat),
        ):
            index = [ids[i] for i in rows]
            positions[row, rows] = xpos[index]
            rotations[row, rows] = xmat[index].reshape(-1, 3, 3)
    return positions, rotations


def mujoco_deviation(
    model: Any,
    tree: KinematicTree,
    joint_positions: np.ndarray,
    base_pose: np.ndarray | None = None,
) -> float:
    """The largest difference between the library's FK (float64) and MuJoCo's of every
    body and site, at joint positions (B, DOF) and the floating base's poses (B, 7)."""
    q = np.asarray(joint_positions, dtype=np.float64)
    qpos = qpos_from_joint_positions(tree, q, base_pose)
    ours = frame_poses(
        tree, torch.as_tensor(q), None if base_pose is None else torch.as_tensor(base_pose)
    )
    position, rotation = mujoco_frames(model, tree, qpos)
    return max(
        float(np.abs(ours.position.numpy() - position).max(initial=0.0)),
        float(np.abs(ours.rotation.numpy() - rotation).max(initial=0.0)),
    )
