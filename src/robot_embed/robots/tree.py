"""Kinematic trees as flat arrays in pre-order: one spatial type for every robot.

A robot is a tree whose nodes are joints and whose edges are links (paper §III). Every
leaf is a *null joint* that marks an end effector (EE). The edge (the incoming link) is
folded into its child node: node ``i`` carries the fixed transform from its parent's
joint frame to its own joint frame (``origin_rotation[i]``, ``origin_xyz[i]``), then its
joint moves it: a rotation about ``axis[i]`` (revolute, continuous) or a translation along
it (prismatic). EE leaves and a branching base have no joint (type ``none``). Fixed URDF
joints are merged away at import, so kinematics and models see movable joints and EE
leaves only. A *mimic* joint follows another: ``q = multiplier · q_source + offset``.

The paper's planar reacher is the special case "axis z, offset along x" (:func:`reacher`).

A closed chain (a four-bar, a delta robot, a leg with rods) is its spanning tree plus
:class:`Loop` closures: a frame on one node that must coincide with a frame on another
(``connect``: their origins, 3 equations; ``weld``: their poses, 6) or a polynomial
coupling of two joints (``joint``: 1). Its joints split into *actuated* ones (the inputs)
and *passive* ones, which the loops determine (:mod:`robot_embed.kinematics.loops`).

Arrays, not object graphs: everything downstream (kinematics, batching, storage) reads
``parents`` and the per-node arrays directly.
"""

from __future__ import annotations

import json
import math
import unicodedata
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from robot_embed.config.robots import FAMILY_DEFAULTS
from robot_embed.errors import InputError

#: Joint types by code; ``none`` marks EE leaves and a branching base.
JOINT_TYPES = ("none", "revolute", "continuous", "prismatic")
NONE, REVOLUTE, CONTINUOUS, PRISMATIC = range(4)
#: Limits of a continuous joint (its angles are wrapped to (-π, π]).
UNLIMITED = math.pi
_EPS = 1e-9
_Z = np.array([0.0, 0.0, 1.0])


def printable(name: str) -> str:
    """``name`` with control and other unprintable characters escaped (safe to print)."""
    if name.isprintable() and not any(unicodedata.category(c) == "Zl" for c in name):
        return name
    return name.encode("unicode_escape").decode("ascii")


def depth_of(parents: np.ndarray) -> np.ndarray:
    """(N,) depth of each node (root 0) of a pre-order ``parents`` array."""
    depth = np.zeros(parents.shape[0], dtype=np.int64)
    for i in range(1, parents.shape[0]):
        depth[i] = depth[parents[i]] + 1
    return depth


def rotation_z(angle: np.ndarray | float) -> np.ndarray:
    """(..., 3, 3) rotations about z."""
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack(
        [np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1), np.stack([zero, zero, one], -1)],
        -2,
    )


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


#: Loop closures by kind, and the equations each one adds.
LOOP_ROWS = {"connect": 3, "weld": 6, "joint": 1}
#: The largest origin offset, prismatic limit or loop anchor a robot may have (m): a file's
#: number beyond it is no robot's (its square is near float64's range, or its reach useless).
MAX_OFFSET = 1e3


@dataclass(frozen=True, eq=False)
class Loop:
    """A loop closure of a kinematic tree.

    ``connect`` and ``weld``: the frame ``(rotation[k], xyz[k])`` fixed to node
    ``nodes[k]`` (-1: the base frame), for k = 0, 1, coincide: their origins (connect, a
    ball joint between the two bodies) or their whole poses (weld).
    ``joint``: the position of node ``nodes[0]`` equals the polynomial
    ``Σ_k polynomial[k] · q_b^k`` of node ``nodes[1]``'s position ``q_b`` (MuJoCo's
    ``equality joint``, its references folded in; ``nodes[1] = -1``: a constant), plus
    ``Σ_j weights[j] · q_{terms[j]}``: the linear terms of further joints (a fixed tendon
    over three or more joints held by an ``equality tendon``: dm_control's quadruped).

    Shapes: rotation (2, 3, 3); xyz (2, 3) metres; polynomial (5,); weights (len(terms),).
    """

    kind: str
    nodes: tuple[int, int]
    rotation: np.ndarray = field(default_factory=lambda: np.stack([np.eye(3)] * 2))
    xyz: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    polynomial: np.ndarray = field(default_factory=lambda: np.zeros(5))
    name: str = "loop"
    #: What the file calls the two frames (MJCF bodies or sites), for display.
    anchors: tuple[str, str] = ("a", "b")
    terms: tuple[int, ...] = ()
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        if self.kind not in LOOP_ROWS:
            raise InputError(
                f"loop '{printable(self.name)}': expected a kind in {sorted(LOOP_ROWS)}, "
                f"got {printable(str(self.kind))!r}"
            )
        object.__setattr__(self, "nodes", tuple(int(n) for n in self.nodes))
        object.__setattr__(self, "terms", tuple(int(n) for n in self.terms))
        if self.terms and self.kind != "joint":
            raise InputError(
                f"loop '{printable(self.name)}': only a joint coupling has linear terms"
            )
        shapes = (("rotation", (2, 3, 3)), ("xyz", (2, 3)), ("polynomial", (5,)))
        for key, shape in (*shapes, ("weights", (len(self.terms),))):
            array = np.asarray(getattr(self, key), dtype=np.float64)
            if array.shape != shape or not np.all(np.isfinite(array)):
                what, attribute = {
                    "xyz": ("anchor positions", "anchor"),
                    "rotation": ("anchor rotations", "relpose"),
                    "polynomial": ("coupling polynomial", "polycoef"),
                    "weights": ("coupling weights", "tendons' coef"),
                }[key]
                raise InputError(
                    f"loop '{printable(self.name)}': its {what} must be finite numbers "
                    f"(shape {shape}); check the equality's {attribute} in the file"
                )
            object.__setattr__(self, key, _frozen(array))
        if np.abs(self.xyz).max() > MAX_OFFSET:
            raise InputError(
                f"loop '{printable(self.name)}': an anchor beyond {MAX_OFFSET:g} m of its "
                "frame's origin, which no robot has; check the equality's anchor in the file"
            )

    @property
    def rows(self) -> int:
        """The equations this closure adds."""
        return LOOP_ROWS[self.kind]

    def __repr__(self) -> str:
        return f"Loop({self.kind!r}, nodes={self.nodes}, name={printable(self.name)!r})"

    def same(self, other: Loop) -> bool:
        return (
            self.kind == other.kind
            and self.nodes == other.nodes
            and self.terms == other.terms
            and all(
                np.array_equal(getattr(self, k), getattr(other, k))
                for k in ("rotation", "xyz", "polynomial", "weights")
            )
        )


def coupling_terms(loops: Sequence[Loop]) -> tuple[np.ndarray, np.ndarray]:
    """The linear terms of ``loops``, padded to T, the most any has: nodes (E, T), -1 past a
    loop's own, and weights (E, T), 0 there."""
    width = max((len(lp.terms) for lp in loops), default=0)
    nodes = np.full((len(loops), width), -1, dtype=np.int64)
    weights = np.zeros((len(loops), width))
    for k, lp in enumerate(loops):
        nodes[k, : len(lp.terms)], weights[k, : len(lp.terms)] = lp.terms, lp.weights
    return nodes, weights


def loops_json(loops: tuple[Loop, ...]) -> str:
    """A tree's loop closures as JSON ("" for a tree): what ``structures.parquet`` stores."""
    if not loops:
        return ""
    return json.dumps(
        [
            {
                "kind": lp.kind,
                "nodes": list(lp.nodes),
                "rotation": lp.rotation.reshape(-1).tolist(),
                "xyz": lp.xyz.reshape(-1).tolist(),
                "polynomial": lp.polynomial.tolist(),
                "name": lp.name,
                "anchors": list(lp.anchors),
            }
            | ({"terms": list(lp.terms), "weights": lp.weights.tolist()} if lp.terms else {})
            for lp in loops
        ]
    )


def _index(value: object) -> int:
    """A node index read from JSON: an integer (2.5 or true is no node)."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if not (number and math.isfinite(value) and value == int(value)):  # type: ignore[arg-type]
        raise ValueError(f"node index {value!r} is not an integer")
    return int(value)


def loops_from_json(text: str, where: str) -> tuple[Loop, ...]:
    """The closures :func:`loops_json` wrote (none for ""); ``where`` names the source."""
    if not text:
        return ()
    try:
        records = json.loads(text)
        return tuple(
            Loop(
                kind=str(r["kind"]),
                nodes=(_index(r["nodes"][0]), _index(r["nodes"][1])),
                rotation=np.asarray(r["rotation"], dtype=np.float64).reshape(2, 3, 3),
                xyz=np.asarray(r["xyz"], dtype=np.float64).reshape(2, 3),
                polynomial=np.asarray(r["polynomial"], dtype=np.float64),
                name=str(r["name"]),
                anchors=(str(r["anchors"][0]), str(r["anchors"][1])),
                terms=tuple(_index(n) for n in r.get("terms", ())),
                weights=np.asarray(r.get("weights", ()), dtype=np.float64),
            )
            for r in records
        )
    except (ValueError, TypeError, KeyError, IndexError) as error:
        raise InputError(f"{where}: malformed loops ({error})") from None


@dataclass(frozen=True, eq=False)
class SourceMap:
    """How a robot file's own joints and frames map onto a tree's nodes (MJCF: MuJoCo's).

    Joints, in the file's order (MuJoCo's joint ids): ``joint_names``, ``joint_kinds``
    (``hinge``, ``slide``, ``ball``, ``free``), ``joint_nodes`` (the nodes each one drives:
    one, or three for a ball, whose Euler angles are three nodes; none for the floating
    base, a loose object or a joint of a branch that leads to no EE) and ``qpos0`` (each
    joint's rest qpos, what a joint the tree does not hold is given). ``base``: the body of
    the floating base (a free joint at the root), or ``None`` for a fixed base.

    Frames (every body and site the robot carries): ``frame_names``, ``frame_kinds``
    (``body`` or ``site``), and each frame's pose in the frame of its node
    ``frame_node`` (-1: the base frame): ``frame_rotation`` (F, 3, 3), ``frame_xyz`` (F, 3).

    Actuators: ``actuator_names`` and ``actuator_joint``, the index into ``joint_names`` of
    the joint each one drives (-1 where it drives a tendon, site or body).

    ``keyframes``: the file's keyframes' qpos (MuJoCo's ``key_qpos``, ``nq`` numbers each).

    ``left_out``: what the file holds that the tree does not (constraints, objects), one
    phrase each.
    """

    joint_names: tuple[str, ...]
    joint_kinds: tuple[str, ...]
    joint_nodes: tuple[tuple[int, ...], ...]
    qpos0: tuple[tuple[float, ...], ...]
    frame_names: tuple[str, ...]
    frame_kinds: tuple[str, ...]
    frame_node: np.ndarray
    frame_rotation: np.ndarray
    frame_xyz: np.ndarray
    base: str | None = None
    left_out: tuple[str, ...] = ()
    actuator_names: tuple[str, ...] = ()
    actuator_joint: tuple[int, ...] = ()
    keyframes: tuple[tuple[float, ...], ...] = ()

    @property
    def nq(self) -> int:
        """Numbers in the file's qpos (a ball 4, a free joint 7, others 1)."""
        return sum(len(q) for q in self.qpos0)

    @property
    def qpos_address(self) -> tuple[int, ...]:
        """Each joint's first index into qpos (MuJoCo's ``jnt_qposadr``)."""
        widths = [len(q) for q in self.qpos0]
        return tuple(sum(widths[:j]) for j in range(len(widths)))

    @property
    def dof_address(self) -> tuple[int, ...]:
        """Each joint's first index into qvel (MuJoCo's ``jnt_dofadr``: a free joint has 6
        velocities, a ball 3, others 1)."""
        widths = [{"free": 6, "ball": 3}.get(kind, 1) for kind in self.joint_kinds]
        return tuple(sum(widths[:j]) for j in range(len(widths)))


@dataclass(frozen=True, eq=False)
class KinematicTree:
    """A kinematic tree, nodes in pre-order (parent before child).

    Shapes (N nodes):
        parents: (N,) int, -1 at the root, ``parents[i] < i``.
        joint_types: (N,) int codes into :data:`JOINT_TYPES`.
        origin_xyz: (N, 3) metres; origin_rotation: (N, 3, 3): node ``i``'s joint frame in
            its parent's (moved) joint frame; the root's in the base frame.
        axis: (N, 3) unit joint axes in the node's own frame (0 at ``none`` nodes).
        joint_lower, joint_upper: (N,) radians or metres; ``none`` nodes 0..0, continuous
            joints -π..π.
        mimic_source: (N,) node that drives a mimic joint, -1 elsewhere;
            mimic_multiplier, mimic_offset: (N,).
        joint_names, link_names: N names (URDF joint, and the link it moves or the EE link).
        source: how the file's joints and frames map onto the nodes (MJCF), or ``None``.
        loops: the closures of a closed chain (:class:`Loop`); empty for a tree.
        actuated: (N,) bool, the joints that are inputs; ``None``: every joint of a tree,
            and for a closed chain the ones :func:`~robot_embed.kinematics.loops.passive`
            does not pick as passive.
        auxiliary: (N,) bool, the leaves a reader adds only to keep a branch (a loop's
            anchor on a rod or rocker, the driver of a mimic joint beside the chain): EEs
            of the tree, which the models predict, but none that a user aims
            (:attr:`aimed`); ``None``: none.
    """

    parents: np.ndarray
    joint_types: np.ndarray
    origin_xyz: np.ndarray
    origin_rotation: np.ndarray
    axis: np.ndarray
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    mimic_source: np.ndarray | None = None
    mimic_multiplier: np.ndarray | None = None
    mimic_offset: np.ndarray | None = None
    joint_names: tuple[str, ...] | None = None
    link_names: tuple[str, ...] | None = None
    name: str = "robot"
    source: SourceMap | None = None
    loops: tuple[Loop, ...] = ()
    actuated: np.ndarray | None = None
    auxiliary: np.ndarray | None = None

    def __post_init__(self) -> None:
        parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        n = parents.shape[0]
        if n < 2:
            raise InputError(f"expected at least 2 nodes (a joint and an end effector), got {n}")
        object.__setattr__(self, "parents", _frozen(parents))
        types = np.asarray(self.joint_types, dtype=np.int64).reshape(-1)
        if types.shape[0] != n or types.min() < 0 or types.max() >= len(JOINT_TYPES):
            raise InputError(f"expected one joint type code in 0..3 per node ({n})")
        object.__setattr__(self, "joint_types", _frozen(types))
        shapes = {
            "origin_xyz": (n, 3),
            "origin_rotation": (n, 3, 3),
            "axis": (n, 3),
            "joint_lower": (n,),
            "joint_upper": (n,),
        }
        defaults = {
            "mimic_source": np.full(n, -1),
            "mimic_multiplier": np.ones(n),
            "mimic_offset": np.zeros(n),
        }
        for key in ("mimic_multiplier", "mimic_offset"):
            shapes[key] = (n,)
        for key, shape in shapes.items():
            value = getattr(self, key)
            array = np.asarray(defaults[key] if value is None else value, dtype=np.float64)
            if array.size != math.prod(shape):
                raise InputError(f"expected {key} of shape {shape}, got {array.shape}")
            array = array.reshape(shape)
            # An unbounded prismatic joint (PyBullet's lower > upper) has limits -inf..inf.
            finite = np.isfinite(array) | (
                (types == PRISMATIC) & (array == (-np.inf if key == "joint_lower" else np.inf))
                if key in ("joint_lower", "joint_upper")
                else False
            )
            if not np.all(finite):
                bad = np.argwhere(~finite)[0]
                raise InputError(
                    f"expected finite {key} (got {array[tuple(bad)]} at node {bad[0]})"
                )
            object.__setattr__(self, key, _frozen(array))
        source = self.mimic_source
        source = np.asarray(defaults["mimic_source"] if source is None else source, dtype=np.int64)
        object.__setattr__(self, "mimic_source", _frozen(source.reshape(n)))
        for key, prefix in (("joint_names", "joint"), ("link_names", "link")):
            names = getattr(self, key)
            if names is None:
                names = tuple(
                    f"ee_{i}" if prefix == "joint" and self.is_end_effector[i] else f"{prefix}_{i}"
                    for i in range(n)
                )
            names = tuple(str(v) for v in names)
            if len(names) != n:
                raise InputError(f"expected one of {key} per node ({n}), got {len(names)}")
            object.__setattr__(self, key, names)
        object.__setattr__(self, "loops", tuple(self.loops))
        for key in ("actuated", "auxiliary"):
            if getattr(self, key) is not None:
                flags = np.asarray(getattr(self, key), dtype=bool).reshape(-1)
                if flags.shape[0] != n:
                    raise InputError(f"expected one {key} flag per node ({n})")
                object.__setattr__(self, key, _frozen(flags))
        if self.auxiliary is not None:
            if np.any(self.auxiliary & ~self.is_end_effector):
                raise InputError("expected auxiliary flags on leaves (end effectors) alone")
            if np.all(self.auxiliary[self.is_end_effector]):
                raise InputError("expected an end effector that is not auxiliary")
        self._validate()
        self._validate_loops()

    def _validate(self) -> None:
        parents, n = self.parents, self.n_nodes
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
        types, leaf = self.joint_types, self.is_end_effector
        for i in range(n):
            where = f"node {i} ({printable(self.joint_names[i])})"
            if leaf[i] and types[i] != NONE:
                raise InputError(
                    f"expected an end-effector leaf at {where}, got a {JOINT_TYPES[types[i]]} "
                    "joint that moves nothing; end the branch with an EE node"
                )
            if not leaf[i] and types[i] == NONE and i != 0:
                raise InputError(f"expected a joint at inner {where}; merge fixed joints first")
            lower, upper = self.joint_lower[i], self.joint_upper[i]
            if types[i] == NONE:
                if lower != 0.0 or upper != 0.0:
                    raise InputError(f"expected limits 0..0 at {where} (got {lower}..{upper})")
                continue
            if abs(np.linalg.norm(self.axis[i]) - 1.0) > _EPS:
                raise InputError(f"expected a unit joint axis at {where} (got {self.axis[i]})")
            if types[i] == CONTINUOUS and (lower != -UNLIMITED or upper != UNLIMITED):
                raise InputError(f"expected limits -pi..pi at continuous {where}")
            if not lower <= upper:
                raise InputError(
                    f"expected joint limits lower <= upper at {where} ({lower}..{upper})"
                )
        limits = np.abs(np.stack([self.joint_lower, self.joint_upper], 1))
        stroke = np.where(np.isfinite(limits), limits, 0.0).max(1)  # (an unbounded slide: inf)
        for bad, what in (
            (np.abs(self.origin_xyz).max(1) > MAX_OFFSET, "origin offset"),
            ((types == PRISMATIC) & (stroke > MAX_OFFSET), "prismatic limit"),
        ):
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise InputError(
                    f"node {i} ({printable(self.joint_names[i])}): {what} beyond "
                    f"{MAX_OFFSET:g} m, which no robot has; check it in the file"
                )
        rotation = self.origin_rotation
        orthonormal = np.abs(rotation @ rotation.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
        bad = np.flatnonzero((orthonormal > 1e-9) | (np.linalg.det(rotation) < 0))
        if bad.size:
            raise InputError(f"expected a rotation matrix as the origin of node {bad[0]}")
        for i in np.flatnonzero(self.mimic_source >= 0):
            s = int(self.mimic_source[i])
            if s >= n or types[i] == NONE or types[s] == NONE or self.mimic_source[s] >= 0:
                raise InputError(
                    f"expected mimic node {i} to follow a movable, non-mimic node (got {s})"
                )

    def _validate_loops(self) -> None:
        n = self.n_nodes
        movable = self.movable & (self.mimic_source < 0)
        for loop in self.loops:
            where = f"loop '{printable(loop.name)}'"
            a, b = loop.nodes
            if not (-1 <= a < n and -1 <= b < n):
                raise InputError(f"{where}: names a node outside the tree's {n}")
            if loop.kind == "joint":
                coupled = [a, *([b] if b >= 0 else []), *loop.terms]  # b -1: a constant
                inside = all(0 <= k < n and movable[k] for k in coupled)
                if not inside or len(set(coupled)) < len(coupled):
                    raise InputError(f"{where}: a joint coupling needs distinct independent joints")
                continue
            path_a = set(self.path_to(a).tolist()) if a >= 0 else set()
            path_b = set(self.path_to(b).tolist()) if b >= 0 else set()
            between = sorted(path_a ^ path_b)
            if not self.movable[between].any():
                raise InputError(
                    f"{where}: closes a loop of one rigid body (no joint between its two "
                    "frames); name two bodies that a joint moves apart"
                )
        if self.loops and self.actuated is not None and not np.any(self.actuated & movable):
            raise InputError("a closed chain needs at least one actuated joint")

    # ------------------------------------------------------------------ derived arrays
    @property
    def n_nodes(self) -> int:
        return int(self.parents.shape[0])

    @cached_property
    def is_end_effector(self) -> np.ndarray:
        """(N,) bool: leaves are end effectors (null joints)."""
        has_child = np.zeros(self.n_nodes, dtype=bool)
        has_child[self.parents[1:]] = True
        return _frozen(~has_child)

    @cached_property
    def movable(self) -> np.ndarray:
        """(N,) bool: nodes with a joint (driven by a joint position or a mimic source)."""
        return _frozen(self.joint_types != NONE)

    @cached_property
    def joint_nodes(self) -> np.ndarray:
        """Nodes of the independent joint positions (the DOF), in pre-order."""
        return _frozen(np.flatnonzero(self.movable & (self.mimic_source < 0)))

    @property
    def n_joints(self) -> int:
        """Degrees of freedom (mimic joints follow others and are not counted)."""
        return int(self.joint_nodes.shape[0])

    @cached_property
    def end_effectors(self) -> np.ndarray:
        """Indices of the EE leaves, in pre-order (the first aimed one is the primary EE)."""
        return _frozen(np.flatnonzero(self.is_end_effector))

    @cached_property
    def aimed(self) -> np.ndarray:
        """Indices into :attr:`end_effectors` of the EEs a user aims: all but the
        :attr:`auxiliary` leaves."""
        if self.auxiliary is None:
            return _frozen(np.arange(len(self.end_effectors)))
        return _frozen(np.flatnonzero(~self.auxiliary[self.end_effectors]))

    @property
    def primary_end_effector(self) -> int:
        """The EE that planar datasets store and planar IK targets: the first aimed one in
        pre-order (a loop's anchor leaf before it is none)."""
        return int(self.end_effectors[self.aimed[0]])

    @cached_property
    def depth(self) -> np.ndarray:
        """(N,) int: the root is at depth 0."""
        return _frozen(depth_of(self.parents))

    @property
    def height(self) -> int:
        return int(self.depth.max())

    @property
    def is_chain(self) -> bool:
        return bool(np.all(self.parents[1:] == np.arange(self.n_nodes - 1)))

    @cached_property
    def path_to_primary(self) -> np.ndarray:
        """Nodes from the root to the primary EE, root first."""
        return self.path_to(self.primary_end_effector)

    def path_to(self, node: int) -> np.ndarray:
        path = []
        while node != -1:
            path.append(node)
            node = int(self.parents[node])
        return np.asarray(path[::-1], dtype=np.int64)

    @cached_property
    def ancestor_matrix(self) -> np.ndarray:
        """(N, N) bool: ``[a, n]`` when node ``a`` is ``n`` or one of its ancestors."""
        out = np.eye(self.n_nodes, dtype=bool)
        for i in range(1, self.n_nodes):
            out[:, i] |= out[:, self.parents[i]]
        return _frozen(out)

    @property
    def topology_key(self) -> tuple[int, ...]:
        """Trees with equal keys share parents and can be batched densely."""
        return tuple(int(p) for p in self.parents)

    @cached_property
    def link_lengths(self) -> np.ndarray:
        """(N,) metres: length of each node's incoming link (the origin offset)."""
        x, y, z = self.origin_xyz.T
        return _frozen(np.hypot(np.hypot(x, y), z))

    @cached_property
    def has_link(self) -> np.ndarray:
        """(N,) bool: node ``i``'s incoming offset is a link of the robot (its capsule in
        the self-collision check, :func:`~robot_embed.robots.mjcf.to_mjcf` and the URDF):
        not zero, and not the offset to a body that three passive slides of a closed chain
        translate (the joints of one body are a chain of nodes at zero offsets). Such a
        body floats: a closed chain's platform (the delta's, the Stewart platform's) is
        held by its loops, not by a bar from the base to it. A gantry's driven axes keep
        their offsets; where no actuator names the inputs, every slide counts as passive
        (three at one body are a platform's far more often than a gantry's)."""
        out = self.link_lengths > 0
        if not self.loops:
            return _frozen(out)
        undriven = ~self.actuated if self.actuated is not None else np.ones(self.n_nodes, bool)
        children = [np.flatnonzero(self.parents == i) for i in range(self.n_nodes)]
        for i in np.flatnonzero(out):
            axes, rotation, j = [], np.eye(3), int(i)
            while True:  # the nodes of the body that the offset reaches
                if self.joint_types[j] == PRISMATIC and undriven[j]:
                    axes.append(rotation @ self.axis[j])
                if len(children[j]) != 1 or self.link_lengths[children[j][0]] > 0:
                    break
                j = int(children[j][0])
                rotation = rotation @ self.origin_rotation[j]
            out[i] = len(axes) < 3 or np.linalg.matrix_rank(np.stack(axes), tol=1e-9) < 3
        return _frozen(out)

    @cached_property
    def is_planar(self) -> bool:
        """Every joint turns about z and every offset lies in the xy-plane: the tree moves
        in the plane, and :mod:`robot_embed.kinematics` takes its planar fast path."""
        r = self.origin_rotation
        rz_only = (
            np.all(r[:, 2, 2] == 1.0)
            and not np.any(r[:, 0:2, 2])
            and not np.any(r[:, 2, 0:2])
            and not np.any(self.origin_xyz[:, 2])
        )
        movable = self.movable
        axes_z = np.all(self.axis[movable] == _Z)
        return bool(
            rz_only
            and axes_z
            and not np.any(self.joint_types == PRISMATIC)
            and not np.any(self.mimic_source >= 0)
        )

    @cached_property
    def frame_yaw(self) -> np.ndarray:
        """(N,) radians: yaw of each origin rotation (planar trees)."""
        r = self.origin_rotation
        return _frozen(np.arctan2(r[:, 1, 0], r[:, 0, 0]))

    @cached_property
    def link_direction(self) -> np.ndarray:
        """(N,) radians: direction of each incoming link in the parent's frame (planar)."""
        return _frozen(np.arctan2(self.origin_xyz[:, 1], self.origin_xyz[:, 0]))

    @cached_property
    def reach(self) -> float:
        """Metres: the longest root-to-EE path, offsets plus prismatic strokes (an upper
        bound of the distance from the base that an EE can reach, exact for an arm that can
        stretch out straight; inf with an unbounded prismatic joint)."""
        stroke = np.where(
            self.joint_types == PRISMATIC,
            np.maximum(np.abs(self.joint_lower), np.abs(self.joint_upper)),
            0.0,
        )
        per_node = self.link_lengths + stroke
        total = np.zeros(self.n_nodes)
        total[0] = per_node[0]
        for i in range(1, self.n_nodes):
            total[i] = total[self.parents[i]] + per_node[i]
        return float(total[self.end_effectors].max())

    @property
    def dof_names(self) -> tuple[str, ...]:
        """Joint names of the DOF, in the order of joint positions."""
        return tuple(self.joint_names[i] for i in self.joint_nodes)

    @property
    def ee_links(self) -> tuple[str, ...]:
        """Link names of the EEs, in pre-order."""
        return tuple(self.link_names[i] for i in self.end_effectors)

    # ---------------------------------------------------------------- comparisons
    _GEOMETRY = (
        "parents",
        "joint_types",
        "origin_xyz",
        "origin_rotation",
        "axis",
        "joint_lower",
        "joint_upper",
        "mimic_source",
        "mimic_multiplier",
        "mimic_offset",
    )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, KinematicTree):
            return NotImplemented
        return (
            all(np.array_equal(getattr(self, key), getattr(other, key)) for key in self._GEOMETRY)
            and len(self.loops) == len(other.loops)
            and all(a.same(b) for a, b in zip(self.loops, other.loops, strict=True))
            and np.array_equal(self.actuated_nodes, other.actuated_nodes)
            and self._rest_source == other._rest_source
        )

    @property
    def _rest_source(self) -> tuple:
        """What a closed chain's rest pose is found from besides its geometry: the file's
        ``qpos0`` and keyframes (caches keyed by the tree keep one rest pose per robot)."""
        if not self.loops or self.source is None:
            return ()
        return (self.source.qpos0, self.source.keyframes)

    @property
    def is_closed(self) -> bool:
        """The robot closes loops (a closed chain, not a tree)."""
        return bool(self.loops)

    @cached_property
    def actuated_nodes(self) -> np.ndarray:
        """(N,) bool: the joints said to be inputs (every independent joint when
        ``actuated`` is ``None``; :func:`~robot_embed.kinematics.loops.passive` decides a
        closed chain's then)."""
        movable = self.movable & (self.mimic_source < 0)
        return _frozen(movable if self.actuated is None else movable & self.actuated)

    def __hash__(self) -> int:
        return hash((self.topology_key, self.origin_xyz.tobytes()))

    def __repr__(self) -> str:
        return (
            f"KinematicTree(name={printable(self.name)!r}, dof={self.n_joints}, "
            f"nodes={self.n_nodes}, end_effectors={len(self.end_effectors)})"
        )


def planar_tree(
    parents: np.ndarray | list[int],
    link_lengths: np.ndarray | list[float],
    joint_lower: np.ndarray | list[float],
    joint_upper: np.ndarray | list[float],
    link_angles: np.ndarray | list[float] | None = None,
    name: str = "robot",
) -> KinematicTree:
    """A planar tree: every joint turns about z; node ``i``'s link leaves its parent's
    frame at angle ``link_angles[i]`` with length ``link_lengths[i]``, and its frame is
    turned by the same angle. Leaves are EEs; joints limited to ±π or more are continuous.
    """
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    n = parents.shape[0]
    lengths = np.asarray(link_lengths, dtype=np.float64).reshape(-1)
    angles = np.zeros(n) if link_angles is None else np.asarray(link_angles, dtype=np.float64)
    lower = np.asarray(joint_lower, dtype=np.float64).reshape(-1)
    upper = np.asarray(joint_upper, dtype=np.float64).reshape(-1)
    named = (("link_lengths", lengths), ("link_angles", angles), ("joint_lower", lower))
    for key, array in (*named, ("joint_upper", upper)):
        if array.shape != (n,):
            raise InputError(f"expected {key} to have one value per node ({n}), got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise InputError(f"expected finite {key}")
    if np.any(lengths[1:] <= 0):
        bad = int(np.flatnonzero(lengths[1:] <= 0)[0]) + 1
        raise InputError(f"expected link lengths > 0 (got {lengths[bad]} at link {bad})")
    has_child = np.zeros(n, dtype=bool)
    has_child[parents[1:][parents[1:] >= 0]] = True
    continuous = (lower <= -UNLIMITED) & (upper >= UNLIMITED)
    types = np.where(~has_child, NONE, np.where(continuous, CONTINUOUS, REVOLUTE))
    xyz = np.stack([lengths * np.cos(angles), lengths * np.sin(angles), np.zeros(n)], -1)
    xyz[angles == 0.0, 0] = lengths[angles == 0.0]  # exact offsets along x
    xyz[angles == 0.0, 1] = 0.0
    rotation = rotation_z(angles)
    rotation[angles == 0.0] = np.eye(3)
    axis = np.where(has_child[:, None], _Z, 0.0)
    return KinematicTree(
        parents=parents,
        joint_types=types,
        origin_xyz=xyz,
        origin_rotation=rotation,
        axis=axis,
        joint_lower=np.where(continuous, -UNLIMITED, lower),
        joint_upper=np.where(continuous, UNLIMITED, upper),
        name=name,
    )


def reacher(
    link_lengths: np.ndarray | list[float],
    joint_limit: float = math.radians(FAMILY_DEFAULTS["reacher"]["joint_limit_deg"]),
    name: str = "reacher",
) -> KinematicTree:
    """A planar serial chain: n revolute joints about z, n links along local x.

    The base joint is unlimited (continuous), the others are limited to ±``joint_limit``;
    the last node is the EE leaf (paper §IV-A, the Gym Reacher family).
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
    return planar_tree(
        parents=np.arange(-1, n, dtype=np.int64),
        link_lengths=np.concatenate([[0.0], lengths]),
        joint_lower=-limit,
        joint_upper=limit,
        name=name,
    )


def describe(tree: KinematicTree) -> dict:
    """The tree as plain data (what ``robot-embed inspect --json`` prints).

    ``joints`` are the DOF in the order of joint positions, each with ``name``, ``type``,
    ``parent`` (the nearest movable ancestor's joint, ``None`` at the base), ``axis`` and
    ``lower``/``upper`` (``None`` where unlimited); ``mimic_joints`` follow one of them;
    ``end_effectors`` are the link names of the EEs a user aims (:attr:`KinematicTree.aimed`),
    in pre-order, and ``aid_leaves`` those of the auxiliary leaves (loop anchors and mimic
    drivers, which the tree keeps as EEs too); ``reach_m`` is :attr:`KinematicTree.reach`
    (``None`` if unbounded); ``shape`` is ``chain``, ``tree`` or ``closed chain`` (a tree
    with loops, whose ``dof`` count its joints). A robot read from MJCF adds ``mujoco``: its
    ``njnt`` and ``nq``, the ``floating_base`` body (or ``None``) and ``left_out``, what the
    tree does not hold.
    """

    def parent_joint(i: int) -> str | None:
        node = int(tree.parents[i])
        while node >= 0 and not tree.movable[node]:
            node = int(tree.parents[node])
        return None if node < 0 else tree.joint_names[node]

    def joint(i: int) -> dict:
        kind = JOINT_TYPES[tree.joint_types[i]]
        bounded = kind != "continuous"
        lower, upper = float(tree.joint_lower[i]), float(tree.joint_upper[i])
        return {
            "name": tree.joint_names[i],
            "type": kind,
            "parent": parent_joint(i),
            "axis": [float(v) for v in tree.axis[i]],
            "lower": lower if bounded and math.isfinite(lower) else None,
            "upper": upper if bounded and math.isfinite(upper) else None,
        }

    mimic = [
        dict(
            joint(i),
            follows=tree.joint_names[int(tree.mimic_source[i])],
            multiplier=float(tree.mimic_multiplier[i]),
            offset=float(tree.mimic_offset[i]),
        )
        for i in np.flatnonzero(tree.mimic_source >= 0)
    ]
    reach = tree.reach
    source = tree.source
    extra = (
        {}
        if source is None
        else {
            "mujoco": {
                "njnt": len(source.joint_names),
                "nq": source.nq,
                "floating_base": source.base,
                "left_out": list(source.left_out),
            }
        }
    )
    return {
        **extra,
        "name": tree.name,
        "dof": tree.n_joints,
        "joints": [joint(int(i)) for i in tree.joint_nodes],
        "mimic_joints": mimic,
        "end_effectors": [tree.ee_links[k] for k in tree.aimed],
        "aid_leaves": [e for k, e in enumerate(tree.ee_links) if k not in tree.aimed],
        "shape": "closed chain" if tree.loops else "chain" if tree.is_chain else "tree",
        "planar": tree.is_planar,
        "reach_m": reach if math.isfinite(reach) else None,
    }


def describe_lines(summary: dict) -> list[str]:
    """:func:`describe`'s data as the table ``robot-embed inspect`` prints: one line per
    joint (degrees for revolute joints, metres for prismatic ones), then the EEs and reach."""
    name = printable(summary["name"])
    # a closed chain's DOF are its mobility (printed with its loops), not its joints
    joints = "joints" if summary["shape"] == "closed chain" else "DOF"
    lines = [
        f"{name}: {summary['dof']} {joints}, {len(summary['end_effectors'])} end effector(s), "
        f"{summary['shape']}{', planar' if summary['planar'] else ''}",
        f"{'joint':<28} {'type':<10} {'parent':<28} {'axis':<21} {'limits':>22}",
    ]
    rows = [(j, "") for j in summary["joints"]] + [
        (j, f" = {j['multiplier']:g} x {printable(j['follows'])} {j['offset']:+g}")
        for j in summary["mimic_joints"]
    ]
    for joint, mimic in rows:
        axis = " ".join(f"{v:+.3f}" for v in joint["axis"])
        # millimetres' digits for a slide (a gripper finger's 0..0.04 m read +0.0..+0.0)
        scale, unit, digits = (
            (1.0, "m", 3) if joint["type"] == "prismatic" else (180 / math.pi, "deg", 1)
        )
        if joint["lower"] is None and joint["upper"] is None:
            limits = "unlimited"
        else:
            low = "-inf" if joint["lower"] is None else f"{joint['lower'] * scale:+.{digits}f}"
            high = "inf" if joint["upper"] is None else f"{joint['upper'] * scale:+.{digits}f}"
            limits = f"{low}..{high} {unit}"
        parent = printable(joint["parent"]) if joint["parent"] is not None else "-"
        lines.append(
            f"{printable(joint['name']):<28} {joint['type']:<10} {parent:<28} {axis:<21} "
            f"{limits:>22}{mimic}"
        )
    lines.append("end effectors: " + ", ".join(printable(e) for e in summary["end_effectors"]))
    if summary["aid_leaves"]:
        lines.append(
            "leaves that close loops or keep mimic drivers (EEs of the learned models, not "
            "targets): " + ", ".join(printable(e) for e in summary["aid_leaves"])
        )
    reach = summary["reach_m"]
    shown = "unbounded (a prismatic joint without limits)" if reach is None else f"{reach:.4f} m"
    lines.append(f"reach: {shown} (longest root-to-EE path)")
    if "mujoco" in summary:
        mj = summary["mujoco"]
        base = mj["floating_base"]
        lines.append(
            f"MuJoCo: {mj['njnt']} joints, nq {mj['nq']}; base: "
            + (f"floating ('{printable(base)}', kinematics relative to it)" if base else "fixed")
        )
        lines += [f"left out: {printable(phrase)}" for phrase in mj["left_out"]]
    if "closed_chain" in summary:
        cc = summary["closed_chain"]
        lines.append(
            f"closed chain: {len(cc['loops'])} loop(s), {cc['equations']} equations of rank "
            f"{cc['rank']}; mobility {cc['mobility']}"
        )
        lines += [
            f"  {lp['kind']} '{printable(lp['name'])}': "
            + " - ".join(printable(n) for n in lp["between"])
            for lp in cc["loops"]
        ]
        for key in ("actuated", "free", "passive"):
            if key != "free" or cc[key]:  # free: inputs no actuator drives
                lines.append(f"{key}: " + (", ".join(printable(n) for n in cc[key]) or "-"))
    return lines
