"""A robot's morphology as plain data, for projects that condition on a body's structure.

Cross-embodiment work (MetaMorph, URMA, Body Transformer, SMP) hand-writes for each body
what the library already holds: the graph of joints and links, per-joint descriptors, the
shortest-path (hop) matrix that attention masks and positional encodings read, and the
index maps from the simulator's ``qpos``/``qvel``/actuators to nodes. :func:`morphology`
gives all of it from one robot (any file the library reads), and with a trained run its
learned structure embedding and per-node states (``robot-embed inspect --graph``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import shortest_path

from robot_embed.robots.tree import JOINT_TYPES, KinematicTree

if TYPE_CHECKING:
    from robot_embed.runs import LoadedRun


def _number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def hop_distances(tree: KinematicTree) -> np.ndarray:
    """(N, N) int: links between every two nodes along the tree."""
    child = np.arange(1, tree.n_nodes)
    edges = csr_array(
        (np.ones(child.size), (tree.parents[1:], child)), shape=(tree.n_nodes, tree.n_nodes)
    )
    return shortest_path(edges, directed=False, unweighted=True).astype(np.int64)


def _simulator_maps(tree: KinematicTree) -> dict[str, Any] | None:
    """MuJoCo's qpos, qvel and actuator indices → nodes (``None`` unless read from MJCF)."""
    source = tree.source
    if source is None:
        return None
    qpos: list[list[int]] = [[] for _ in range(source.nq)]
    widths = {"free": 6, "ball": 3}
    qvel: list[list[int]] = [
        [] for _ in range(sum(widths.get(kind, 1) for kind in source.joint_kinds))
    ]
    joints = []
    for j, (kind, nodes) in enumerate(zip(source.joint_kinds, source.joint_nodes, strict=True)):
        q_at, v_at = source.qpos_address[j], source.dof_address[j]
        q_width, v_width = len(source.qpos0[j]), widths.get(kind, 1)
        for k in range(q_width):
            qpos[q_at + k] = list(nodes)
        for k in range(v_width):
            qvel[v_at + k] = list(nodes)
        joints.append(
            {
                "name": source.joint_names[j],
                "kind": kind,
                "qpos": list(range(q_at, q_at + q_width)),
                "qvel": list(range(v_at, v_at + v_width)),
                "nodes": list(nodes),
                "floating_base": kind == "free" and source.base is not None and not nodes,
            }
        )
    actuators = [
        {
            "name": name,
            "joint": source.joint_names[j] if j >= 0 else None,
            "nodes": list(source.joint_nodes[j]) if j >= 0 else [],
        }
        for name, j in zip(source.actuator_names, source.actuator_joint, strict=True)
    ]
    return {
        "nq": source.nq,
        "nv": len(qvel),
        "nu": len(actuators),
        "qpos_nodes": qpos,
        "qvel_nodes": qvel,
        "joints": joints,
        "actuators": actuators,
        "floating_base": source.base,
        "left_out": list(source.left_out),
    }


def morphology(robot: KinematicTree, run: LoadedRun | None = None) -> dict[str, Any]:
    """The robot's graph and descriptors as JSON-ready data.

    ``nodes`` in pre-order, each with its ``name``, ``link``, joint ``type``, ``parent``,
    ``depth``, unit ``axis``, ``lower``/``upper`` (``None`` where unbounded), the fixed
    transform from its parent (``origin_xyz``, ``origin_rotation`` row-major), whether it
    is an end effector and the node a mimic joint follows (``mimic_of``); ``edges``
    (parent, child); ``shortest_path``, the (N, N) hop matrix; ``dof_nodes``, the node of
    each joint position; ``mujoco``, the index maps of an MJCF robot (``qpos_nodes[i]``:
    the nodes qpos number ``i`` sets; ``qvel_nodes`` likewise; per joint and actuator,
    its indices and nodes) or ``None``. With ``run``: ``embedding``, the learned structure
    embedding, and ``node_states``, each node's final message-passing state.
    """
    depth = robot.depth
    nodes = [
        {
            "index": i,
            "name": robot.joint_names[i],
            "link": robot.link_names[i],
            "type": JOINT_TYPES[robot.joint_types[i]],
            "parent": int(robot.parents[i]),
            "depth": int(depth[i]),
            "axis": [float(v) for v in robot.axis[i]],
            "lower": _number(robot.joint_lower[i]) if robot.movable[i] else None,
            "upper": _number(robot.joint_upper[i]) if robot.movable[i] else None,
            "origin_xyz": [float(v) for v in robot.origin_xyz[i]],
            "origin_rotation": [float(v) for v in robot.origin_rotation[i].ravel()],
            "is_end_effector": bool(robot.is_end_effector[i]),
            "mimic_of": int(robot.mimic_source[i]) if robot.mimic_source[i] >= 0 else None,
        }
        for i in range(robot.n_nodes)
    ]
    out: dict[str, Any] = {
        "name": robot.name,
        "n_nodes": robot.n_nodes,
        "dof": robot.n_joints,
        "nodes": nodes,
        "edges": [[int(robot.parents[i]), i] for i in range(1, robot.n_nodes)],
        "shortest_path": hop_distances(robot).tolist(),
        "dof_nodes": [int(i) for i in robot.joint_nodes],
        "end_effectors": [int(i) for i in robot.end_effectors],
        "mujoco": _simulator_maps(robot),
    }
    if run is not None:
        embedding, states = run.embed_nodes(robot)
        out["embedding"] = embedding.tolist()
        out["node_states"] = states.tolist()
    return out
