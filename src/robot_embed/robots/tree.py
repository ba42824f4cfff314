"""Kinematic trees as flat arrays in pre-order.

A robot is a tree whose nodes are joints and whose edges are links (paper §III). Every
leaf is a *null joint* that marks an end effector (EE). The edge feature (the incoming
link) is folded into its child node, so node ``i`` carries the length of the link from
its parent to it (0 for the root).

The geometry is planar: every joint turns about z. Node ``i``'s incoming link leaves its
parent's frame at the fixed angle ``link_angles[i]`` (0 for a serial chain) and has
length ``link_lengths[i]``; the joint at node ``i`` then turns by ``q[i]``. Leaves have no
joint variable (their limits are ``0..0``).

Arrays, not object graphs: everything downstream (kinematics, batching, storage) reads
``parents`` and the per-node arrays directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from robot_embed.errors import InputError

#: Joint limits at or beyond ±π mean "unlimited" (angles are wrapped to (-π, π]).
UNLIMITED = math.pi


@dataclass(frozen=True, eq=False)
class KinematicTree:
    """A planar kinematic tree, nodes in pre-order.

    Shapes (N nodes):
        parents: (N,) int, -1 at the root, ``parents[i] < i``.
        link_lengths: (N,) float, metres, incoming link of each node (0 at the root).
        joint_lower, joint_upper: (N,) float, radians; leaves are 0..0.
        link_angles: (N,) float, radians, fixed direction of the incoming link in the
            parent's frame (all 0 for a serial chain).
    """

    parents: np.ndarray
    link_lengths: np.ndarray
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    link_angles: np.ndarray | None = None
    name: str = "robot"

    def __post_init__(self) -> None:
        parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        n = parents.shape[0]
        angles = np.zeros(n) if self.link_angles is None else self.link_angles
        arrays = {
            "link_lengths": self.link_lengths,
            "joint_lower": self.joint_lower,
            "joint_upper": self.joint_upper,
            "link_angles": angles,
        }
        object.__setattr__(self, "parents", parents)
        for key, value in arrays.items():
            array = np.asarray(value, dtype=np.float64).reshape(-1)
            if array.shape[0] != n:
                raise InputError(
                    f"expected {key} to have one value per node ({n}), got {array.shape[0]}"
                )
            if not np.all(np.isfinite(array)):
                bad = int(np.flatnonzero(~np.isfinite(array))[0])
                raise InputError(f"expected finite {key} (got {array[bad]} at node {bad})")
            array.setflags(write=False)
            object.__setattr__(self, key, array)
        parents.setflags(write=False)
        self._validate()

    def _validate(self) -> None:
        parents, n = self.parents, self.n_nodes
        if n < 2:
            raise InputError(f"expected at least 2 nodes (a joint and an end effector), got {n}")
        if parents[0] != -1:
            raise InputError(f"expected node 0 to be the root (parent -1), got parent {parents[0]}")
        # Pre-order: each node's parent is on the path from the root to the previous node.
        path: list[int] = [0]
        for i in range(1, n):
            p = int(parents[i])
            while path and path[-1] != p:
                path.pop()
            if not path:
                raise InputError(
                    f"expected nodes in pre-order with one root (node {i} has parent {p}, "
                    "which is not an ancestor of the node before it); reorder the nodes"
                )
            path.append(i)
        lengths = self.link_lengths
        if lengths[0] != 0.0:
            raise InputError(f"expected link length 0 at the root (got {lengths[0]})")
        if n > 1 and np.any(lengths[1:] <= 0):
            bad = int(np.flatnonzero(lengths[1:] <= 0)[0]) + 1
            raise InputError(f"expected link lengths > 0 (got {lengths[bad]} at link {bad})")
        lower, upper = self.joint_lower, self.joint_upper
        for i in range(n):
            if self.is_end_effector[i]:
                if lower[i] != 0.0 or upper[i] != 0.0:
                    raise InputError(
                        f"expected limits 0..0 at end-effector node {i} "
                        f"(got {lower[i]}..{upper[i]})"
                    )
            elif not -UNLIMITED <= lower[i] <= upper[i] <= UNLIMITED:
                raise InputError(
                    f"expected joint limits with -pi <= lower <= upper <= pi "
                    f"(got {lower[i]}..{upper[i]} at joint {i})"
                )

    # ------------------------------------------------------------------ derived arrays
    @property
    def n_nodes(self) -> int:
        return int(self.parents.shape[0])

    @cached_property
    def is_end_effector(self) -> np.ndarray:
        """(N,) bool: leaves are end effectors (null joints)."""
        has_child = np.zeros(self.n_nodes, dtype=bool)
        has_child[self.parents[1:]] = True
        return ~has_child

    @cached_property
    def joint_nodes(self) -> np.ndarray:
        """Indices of the nodes that carry a joint variable (all but the leaves)."""
        return np.flatnonzero(~self.is_end_effector)

    @property
    def n_joints(self) -> int:
        return int(self.joint_nodes.shape[0])

    @cached_property
    def end_effectors(self) -> np.ndarray:
        """Indices of the EE leaves, in pre-order; the first is the primary EE."""
        return np.flatnonzero(self.is_end_effector)

    @property
    def primary_end_effector(self) -> int:
        """The EE that datasets store and IK targets (the only one on a chain)."""
        return int(self.end_effectors[0])

    @cached_property
    def depth(self) -> np.ndarray:
        """(N,) int: the root is at depth 0."""
        depth = np.zeros(self.n_nodes, dtype=np.int64)
        for i in range(1, self.n_nodes):
            depth[i] = depth[self.parents[i]] + 1
        return depth

    @property
    def is_chain(self) -> bool:
        return bool(np.all(self.parents[1:] == np.arange(self.n_nodes - 1)))

    @cached_property
    def path_to_primary(self) -> np.ndarray:
        """Nodes from the root to the primary EE, root first."""
        node, path = self.primary_end_effector, []
        while node != -1:
            path.append(node)
            node = int(self.parents[node])
        return np.asarray(path[::-1], dtype=np.int64)

    @property
    def topology_key(self) -> tuple[int, ...]:
        """Trees with equal keys share parents and can be batched densely."""
        return tuple(int(p) for p in self.parents)

    def joint_name(self, i: int) -> str:
        return f"ee_{i}" if self.is_end_effector[i] else f"joint_{i}"

    # ---------------------------------------------------------------- comparisons
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, KinematicTree):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, key), getattr(other, key))
            for key in ("parents", "link_lengths", "joint_lower", "joint_upper", "link_angles")
        )

    def __hash__(self) -> int:
        return hash((self.topology_key, self.link_lengths.tobytes()))

    def __repr__(self) -> str:
        lengths = ", ".join(f"{v:.3f}" for v in self.link_lengths[1:])
        return f"KinematicTree(name={self.name!r}, joints={self.n_joints}, links=[{lengths}])"


def reacher(
    link_lengths: np.ndarray | list[float],
    joint_limit: float = math.radians(170.0),
    name: str = "reacher",
) -> KinematicTree:
    """A planar serial chain: n revolute joints about z, n links along local x.

    The base joint is unlimited, the others are limited to ±``joint_limit``; the last node
    is the EE leaf (paper §IV-A, the Gym Reacher family).
    """
    lengths = np.asarray(link_lengths, dtype=np.float64).reshape(-1)
    n = lengths.shape[0]
    if n < 1:
        raise InputError("expected at least one link length for a reacher")
    if not 0.0 < joint_limit <= UNLIMITED:
        raise InputError(f"expected a joint limit in (0, pi] radians (got {joint_limit})")
    limit = np.full(n + 1, joint_limit)
    limit[0] = UNLIMITED
    limit[n] = 0.0
    return KinematicTree(
        parents=np.arange(-1, n, dtype=np.int64),
        link_lengths=np.concatenate([[0.0], lengths]),
        joint_lower=-limit,
        joint_upper=limit,
        name=name,
    )


def sample_reachers(
    n_joints: int,
    count: int,
    rng: np.random.Generator,
    length_range: tuple[float, float] = (0.1, 0.4),
    joint_limit: float = math.radians(170.0),
) -> list[KinematicTree]:
    """``count`` reachers with ``n_joints`` links of lengths U(low, high) metres."""
    low, high = length_range
    if not 0.0 < low <= high:
        raise InputError(f"expected a link-length range 0 < low <= high (got {low}:{high})")
    lengths = rng.uniform(low, high, size=(count, n_joints))
    return [reacher(row, joint_limit) for row in lengths]
