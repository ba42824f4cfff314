"""One assembly of a kinematic tree from any robot file's parsed joints.

Each reader (URDF, MJCF) turns its file into :class:`Node` records — a parent, the fixed
transform from the parent's joint frame, the joint that moves the node (``None`` at an EE)
and a link name — and :func:`preorder` and :func:`build_tree` lay them out as the arrays of
:class:`~robot_embed.robots.tree.KinematicTree`: pruned to the paths to the EEs, in
pre-order, mimic joints resolved to the node that drives them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from robot_embed.errors import InputError
from robot_embed.robots.tree import JOINT_TYPES, NONE, KinematicTree, SourceMap, printable


class Joint(Protocol):
    """What a reader's joint gives the tree: ``kind`` is a movable name of
    :data:`~robot_embed.robots.tree.JOINT_TYPES`; ``mimic`` is (driving joint's name,
    multiplier, offset) or ``None``."""

    name: str
    kind: str
    axis: np.ndarray
    limits: tuple[float, float]
    mimic: tuple[str, float, float] | None


@dataclass
class MovableJoint:
    """A joint as a reader builds it (the fields of :class:`Joint`)."""

    name: str
    kind: str
    axis: np.ndarray
    limits: tuple[float, float]
    mimic: tuple[str, float, float] | None = field(default=None)


class Node:
    """A node under construction: its parent node, origin (R, t), joint and link; ``aid``:
    a leaf that only keeps a branch (a loop's anchor, a mimic joint's driver), no EE asked
    for (:attr:`~robot_embed.robots.tree.KinematicTree.auxiliary`)."""

    def __init__(
        self,
        parent: int,
        r: np.ndarray,
        t: np.ndarray,
        joint: Joint | None,
        link: str,
        aid: bool = False,
    ) -> None:
        self.parent, self.r, self.t, self.joint, self.link = parent, r, t, joint, link
        self.aid = aid


def kept_paths(nodes: list[Node], first_leaf: int) -> set[int]:
    """The nodes on the paths to the leaves from ``first_leaf`` on (:func:`keep_path`)."""
    kept: set[int] = set()
    for leaf in range(first_leaf, len(nodes)):
        keep_path(nodes, nodes[leaf].parent, kept)
    return kept


def keep_path(nodes: list[Node], node: int, kept: set[int]) -> None:
    """Add ``node`` and its ancestors to ``kept`` (the nodes on a kept path; ``-1``, the
    base, is none), stopping at the first already there."""
    while node >= 0 and node not in kept:
        kept.add(node)
        node = nodes[node].parent


def keep_drivers(
    nodes: list[Node], first_leaf: int, couplings: Sequence[Sequence[int]] = ()
) -> None:
    """A bare leaf at the driving joint of each mimic joint on a path to a leaf (from
    ``first_leaf`` on: the EEs, a loop's anchors) where no such path passes the driver, so
    that :func:`preorder` keeps the driver's branch (ToddlerBot's hip yaw follows a motor
    on a gear body beside the leg: ``--ee`` on the feet left it out, and the tree refused
    a mimic joint without its driver); so too at every joint of each of ``couplings`` (its
    nodes; -1: none) of which one is on such a path, as its waist's roll and yaw follow
    two motors by tendons (which of a coupling's joints it is solved for is the file's
    order, not the mechanism's). The leaves go last, as anchors do; one at a
    time, the deepest driver first, since its path may pass the others (two joints of one
    gear body), which then need no leaf of their own."""
    kept = kept_paths(nodes, first_leaf)
    joints = {n.joint.name: i for i, n in enumerate(nodes) if n.joint is not None}
    while True:
        drivers = {
            joints[n.joint.mimic[0]]
            for i, n in enumerate(nodes)
            if i in kept and n.joint is not None and n.joint.mimic and n.joint.mimic[0] in joints
        }
        drivers |= {n for joints in couplings if kept.intersection(joints) for n in joints}
        drivers -= kept | {-1}
        if not drivers:
            return
        driver = max(drivers, key=lambda d: (_depth(nodes, d), -d))
        nodes.append(Node(driver, np.eye(3), np.zeros(3), None, nodes[driver].link, aid=True))
        keep_path(nodes, driver, kept)


def _depth(nodes: list[Node], node: int) -> int:
    """How many ancestors ``node`` has."""
    depth = 0
    while nodes[node].parent >= 0:
        node, depth = nodes[node].parent, depth + 1
    return depth


def preorder(nodes: list[Node], first_ee: int, base: str) -> tuple[list[Node], dict[int, int]]:
    """The nodes on a path to an EE, in pre-order (siblings in file order, EEs last), with
    ``parent`` rewritten as an index into the result; a branching base gets a root node.
    Branches that lead to aid leaves alone (loop anchors, mimic drivers) come after their
    siblings, so the EEs asked for come first (the first is the primary). Also returns
    where each kept node went (``-1`` stays ``-1``: the base frame)."""
    keep = [False] * len(nodes)
    wanted = [False] * len(nodes)  # on a path to an EE asked for (not an aid leaf)
    for ee in range(first_ee, len(nodes)):
        node, aid = ee, nodes[ee].aid
        while node >= 0 and not (keep[node] and (wanted[node] or aid)):
            keep[node] = True
            wanted[node] = wanted[node] or not aid
            node = nodes[node].parent
    children: dict[int, list[int]] = {-1: []}
    for i, n in enumerate(nodes):
        if keep[i]:
            children.setdefault(n.parent, []).append(i)
            children.setdefault(i, [])
    for row in children.values():
        row.sort(key=lambda i: not wanted[i])  # stable: file order otherwise
    laid: list[Node] = []
    new_index = {-1: -1}
    if len(children[-1]) > 1:  # a branching base is a `none` node of its own
        laid.append(Node(-1, np.eye(3), np.zeros(3), None, base))
        new_index[-1] = 0
    stack = list(reversed(children[-1]))
    while stack:
        i = stack.pop()
        n = nodes[i]
        new_index[i] = len(laid)
        laid.append(Node(new_index[n.parent], n.r, n.t, n.joint, n.link, n.aid))
        stack.extend(reversed(children[i]))
    new_index[-1] = -1  # the base frame itself (a branching root node sits at its origin)
    return laid, new_index


def build_tree(
    name: str, laid: list[Node], source: str, source_map: SourceMap | None = None
) -> KinematicTree:
    """Arrays of the laid-out nodes; mimic joints resolved to their master's node, aid
    leaves marked :attr:`~robot_embed.robots.tree.KinematicTree.auxiliary`."""
    joint_index = {n.joint.name: k for k, n in enumerate(laid) if n.joint is not None}
    mimic_source = np.full(len(laid), -1)
    multiplier, offset = np.ones(len(laid)), np.zeros(len(laid))
    for k, n in enumerate(laid):
        if n.joint is None or n.joint.mimic is None:
            continue
        master, multiplier[k], offset[k] = n.joint.mimic
        where = f"{source}: mimic joint '{printable(n.joint.name)}'"
        if master not in joint_index:
            raise InputError(
                f"{where} follows '{printable(master)}', which is not a movable joint on a "
                "path to an end effector"
            )
        master_joint = laid[joint_index[master]].joint
        if master_joint is not None and master_joint.mimic is not None:
            raise InputError(
                f"{where} follows another mimic joint; point it at the joint that drives both"
            )
        mimic_source[k] = joint_index[master]
    try:  # a number no robot has (a 1e300 m link) is the file's: name it
        return KinematicTree(
            parents=np.asarray([n.parent for n in laid]),
            joint_types=np.asarray(
                [NONE if n.joint is None else JOINT_TYPES.index(n.joint.kind) for n in laid]
            ),
            origin_xyz=np.stack([n.t for n in laid]),
            origin_rotation=np.stack([n.r for n in laid]),
            axis=np.stack([np.zeros(3) if n.joint is None else n.joint.axis for n in laid]),
            joint_lower=np.asarray([0.0 if n.joint is None else n.joint.limits[0] for n in laid]),
            joint_upper=np.asarray([0.0 if n.joint is None else n.joint.limits[1] for n in laid]),
            mimic_source=mimic_source,
            mimic_multiplier=multiplier,
            mimic_offset=offset,
            joint_names=tuple(n.link if n.joint is None else n.joint.name for n in laid),
            link_names=tuple(n.link for n in laid),
            name=name,
            source=source_map,
            auxiliary=np.asarray([n.aid for n in laid]) if any(n.aid for n in laid) else None,
        )
    except InputError as error:
        raise InputError(f"{source}: {error}") from None
