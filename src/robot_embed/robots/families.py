"""Seeded families of random robots: the paper's reacher, spatial arms, hands, legged bodies.

Every family draws from a NumPy generator only, so a seed fixes the robots exactly. The
arm family's ranges come from the published kinematic parameters of arms that no
benchmark here judges (the real robots of ``pybullet_data`` — KUKA iiwa, Franka Panda,
xArm6 — stay out of them, as they stay out of training): Universal Robots UR5 and UR10,
ABB IRB 120, Fanuc LR Mate 200iD, Kinova Gen3 (7 DOF) and Rethink Sawyer. The hand and
legged families' ranges are read off pybullet_data's hands and legged robots
(``robot-embed inspect`` prints them):

- **arm** — a serial chain: every joint turns about its local z; consecutive axes are
  perpendicular (a ±90° turn about x between frames) three times in four, else parallel
  (UR5's joints 2–4, IRB 120's and LR Mate's 2–3; Gen3 and Sawyer: never). The base joint
  sits 0.08–0.35 m up (UR5 0.089, UR10 0.128, Gen3 0.285, IRB 120 0.290, Sawyer 0.317,
  LR Mate 0.330); each later offset runs along the previous axis or across it, 0.05–0.45 m
  long (UR5 0.425/0.392, IRB 120 0.270/0.302, LR Mate 0.330/0.335, Gen3 0.21–0.11, Sawyer
  0.40/0.40/0.17) or zero one time in five (the coincident wrist axes of IRB 120 and LR
  Mate), with a lateral step of 3–11 cm one time in four (LR Mate 0.050/0.035, IRB 120
  0.070, Sawyer 0.081, UR5's wrist 0.109/0.095). Limits ±100–175° (IRB 120 ±110–165°, LR
  Mate ±100–170°, Gen3 ±129–148°), a continuous joint one time in five (Gen3's joints 1,
  3, 5 and 7; UR's ±360° and IRB 120's ±400° wrist behave as one), a prismatic stage of
  0.1–0.4 m one joint in ten (no arm above has one: it keeps sliders in the family); a
  5–20 cm flange (IRB 120 0.072, LR Mate 0.080, UR5 0.082, Sawyer 0.11, Gen3 0.18).
- **hand** — a palm (the fixed base) with 2–4 fingers of 3–4 joints: abduction about z
  (±15–30°) and flexion about y (knuckle −15…+100°, then 0…+110° per phalanx of
  2.5–5 cm), fingers 3.5 cm apart on a 7–10 cm palm, the first one turned in as a thumb.
- **legged** — a body (the fixed base) with 2–4 legs of hip abduction about x (±30–50°),
  hip pitch about y and knee about y with thigh and shin of 12–35 cm, like the A1
  (0.2/0.2 m, hip ±46°, knee −154…−52°), Laikago and Mini Cheetah; legs at the corners of
  a 20–60 × 8–30 cm body (two legs: a biped's hips; three: a tripod).

Each sampled robot is then written in random joint frames (:func:`reframe`): the same
motion, other URDF conventions (axes along x, y or z of either sign, frames turned by 90°
or 180°, sometimes by any angle), as real files differ in them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from robot_embed.config.robots import FAMILY_DEFAULTS, LINKAGES
from robot_embed.errors import InputError
from robot_embed.robots import linkages
from robot_embed.robots.tree import (
    CONTINUOUS,
    NONE,
    PRISMATIC,
    REVOLUTE,
    UNLIMITED,
    KinematicTree,
    reacher,
    rotation_z,
)
from robot_embed.robots.urdf import rpy_to_matrix

_X, _Y, _Z = np.eye(3)
#: The paper's reacher: link lengths and joint limit, as configured.
REACHER = FAMILY_DEFAULTS["reacher"]


def sample_reachers(
    n_joints: int,
    count: int,
    rng: np.random.Generator,
    length_range: tuple[float, float] = REACHER["link_length"],
    joint_limit: float = math.radians(REACHER["joint_limit_deg"]),
    first_id: int = 0,
) -> list[KinematicTree]:
    """``count`` reachers with ``n_joints`` links of lengths U(low, high) metres."""
    low, high = length_range
    if not 0.0 < low <= high:
        raise InputError(f"expected a link-length range 0 < low <= high (got {low}:{high})")
    lengths = rng.uniform(low, high, size=(count, n_joints))
    return [
        reacher(row, joint_limit, name=f"reacher{n_joints}_{first_id + k}")
        for k, row in enumerate(lengths)
    ]


class _Builder:
    """Nodes appended in pre-order (a child right after its parent's earlier subtree)."""

    def __init__(self) -> None:
        self.parents: list[int] = []
        self.types: list[int] = []
        self.xyz: list[np.ndarray] = []
        self.rotation: list[np.ndarray] = []
        self.axis: list[np.ndarray] = []
        self.lower: list[float] = []
        self.upper: list[float] = []

    def add(
        self,
        parent: int,
        kind: int,
        xyz: np.ndarray,
        rotation: np.ndarray | None = None,
        axis: np.ndarray | None = None,
        limits: tuple[float, float] = (0.0, 0.0),
    ) -> int:
        self.parents.append(parent)
        self.types.append(kind)
        self.xyz.append(np.asarray(xyz, dtype=np.float64))
        self.rotation.append(np.eye(3) if rotation is None else rotation)
        self.axis.append(np.zeros(3) if kind == NONE else np.asarray(axis, dtype=np.float64))
        if kind == CONTINUOUS:
            limits = (-UNLIMITED, UNLIMITED)
        self.lower.append(limits[0])
        self.upper.append(limits[1])
        return len(self.parents) - 1

    def tree(self, name: str) -> KinematicTree:
        return KinematicTree(
            parents=np.asarray(self.parents),
            joint_types=np.asarray(self.types),
            origin_xyz=np.stack(self.xyz),
            origin_rotation=np.stack(self.rotation),
            axis=np.stack(self.axis),
            joint_lower=np.asarray(self.lower),
            joint_upper=np.asarray(self.upper),
            name=name,
        )


def _deg(rng: np.random.Generator, low: float, high: float) -> float:
    return math.radians(rng.uniform(low, high))


def random_arm(n_joints: int, rng: np.random.Generator, name: str) -> KinematicTree:
    """One spatial serial arm of the ``arm`` family (see the module docstring)."""
    b = _Builder()
    limit = _deg(rng, 150, 175)
    node = b.add(-1, REVOLUTE, [0.0, 0.0, rng.uniform(0.08, 0.35)], None, _Z, (-limit, limit))
    for _ in range(1, n_joints):
        turn = rng.random() < 0.75
        rotation = rpy_to_matrix(rng.choice([-1.0, 1.0]) * math.pi / 2, 0.0, 0.0) if turn else None
        offset = np.zeros(3)
        if rng.random() < 0.8:
            along = _Z if rng.random() < 0.5 else rng.choice([-1.0, 1.0]) * _Y
            offset += rng.uniform(0.05, 0.45) * along
        if rng.random() < 0.25:
            offset += rng.choice([-1.0, 1.0]) * rng.uniform(0.03, 0.11) * _X
        draw = rng.random()
        if draw < 0.1:
            node = b.add(node, PRISMATIC, offset, rotation, _Z, (0.0, rng.uniform(0.1, 0.4)))
        elif draw < 0.3:
            node = b.add(node, CONTINUOUS, offset, rotation, _Z)
        else:
            limits = (-_deg(rng, 100, 175), _deg(rng, 100, 175))
            node = b.add(node, REVOLUTE, offset, rotation, _Z, limits)
    b.add(node, NONE, [0.0, 0.0, rng.uniform(0.05, 0.20)])
    return b.tree(name)


def random_hand(fingers: int, rng: np.random.Generator, name: str) -> KinematicTree:
    """One hand of the ``hand`` family: a palm with ``fingers`` fingers."""
    b = _Builder()
    palm = b.add(-1, NONE, np.zeros(3))
    length = rng.uniform(0.07, 0.10)
    spread = np.linspace(-0.035, 0.035, fingers) if fingers > 1 else np.zeros(1)
    for k in range(fingers):
        thumb = k == 0 and fingers >= 3
        if thumb:
            mount = [rng.uniform(0.02, 0.04), -0.045, 0.0]
            yaw = -_deg(rng, 40, 70)
        else:
            mount = [length, spread[k] + rng.uniform(-0.005, 0.005), 0.0]
            yaw = _deg(rng, -10, 10)
        abduction = _deg(rng, 15, 30)
        node = b.add(palm, REVOLUTE, mount, rotation_z(yaw), _Z, (-abduction, abduction))
        node = b.add(node, REVOLUTE, np.zeros(3), None, _Y, (-_deg(rng, 5, 15), _deg(rng, 80, 100)))
        for _ in range(int(rng.integers(1, 3))):
            phalanx = [rng.uniform(0.025, 0.05), 0.0, 0.0]
            node = b.add(node, REVOLUTE, phalanx, None, _Y, (0.0, _deg(rng, 80, 110)))
        b.add(node, NONE, [rng.uniform(0.015, 0.03), 0.0, 0.0])
    return b.tree(name)


def random_legged(legs: int, rng: np.random.Generator, name: str) -> KinematicTree:
    """One body of the ``legged`` family: ``legs`` legs of hip, hip pitch and knee."""
    b = _Builder()
    body = b.add(-1, NONE, np.zeros(3))
    half_length, half_width = rng.uniform(0.10, 0.30), rng.uniform(0.04, 0.15)
    if legs == 1:
        mounts = [(0.0, half_width)]
    elif legs == 2:
        mounts = [(0.0, half_width), (0.0, -half_width)]
    elif legs == 3:
        mounts = [
            (half_length * math.cos(a), half_width * math.sin(a))
            for a in (0.0, 2 * math.pi / 3, 4 * math.pi / 3)
        ]
    else:
        corners = [(1, 1), (1, -1), (-1, 1), (-1, -1)]
        mounts = [(sx * half_length, sy * half_width) for sx, sy in corners[: min(legs, 4)]] + [
            (0.0, (-1) ** k * half_width) for k in range(legs - 4)
        ]
    for x, y in mounts:
        side = 1.0 if y >= 0 else -1.0
        abduction = _deg(rng, 30, 50)
        node = b.add(body, REVOLUTE, [x, y, 0.0], None, _X, (-abduction, abduction))
        hip = [0.0, side * rng.uniform(0.03, 0.09), 0.0]
        node = b.add(node, REVOLUTE, hip, None, _Y, (-_deg(rng, 40, 70), _deg(rng, 90, 180)))
        knee = (-_deg(rng, 150, 160), -_deg(rng, 30, 55))
        node = b.add(node, REVOLUTE, [0.0, 0.0, -rng.uniform(0.12, 0.35)], None, _Y, knee)
        b.add(node, NONE, [0.0, 0.0, -rng.uniform(0.12, 0.35)])
    return b.tree(name)


#: The spatial families: robots of one size value (joints, fingers or legs) each.
FAMILY_SAMPLERS: dict[str, Callable[[int, np.random.Generator, str], KinematicTree]] = {
    "arm": random_arm,
    "hand": random_hand,
    "legged": random_legged,
}


def sample_family(
    family: str, size: int, count: int, rng: np.random.Generator, first_id: int = 0
) -> list[KinematicTree]:
    """``count`` robots of a spatial ``family`` with ``size`` joints (arm), fingers (hand)
    or legs (legged), named ``{family}{size}_{id}``."""
    if family in LINKAGES:  # closed chains, drawn as MJCF at their rest pose (no reframe)
        return [
            replace(linkages.sample(family, rng), name=f"{family}_{first_id + k}")
            for k in range(count)
        ]
    sampler = FAMILY_SAMPLERS[family]
    return [
        reframe(sampler(size, rng, f"{family}{size}_{first_id + k}"), rng) for k in range(count)
    ]


def _axis_aligned_rotations() -> np.ndarray:
    """(24, 3, 3) every rotation that maps the axes onto the axes (signed permutations)."""
    out = []
    for order in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        for signs in np.ndindex(2, 2, 2):
            m = np.eye(3)[list(order)] * (1 - 2 * np.asarray(signs))[:, None]
            if np.linalg.det(m) > 0:
                out.append(m)
    return np.stack(out)


_AXIS_ALIGNED = _axis_aligned_rotations()


def reframe(tree: KinematicTree, rng: np.random.Generator, share: float = 0.75) -> KinematicTree:
    """The same robot written in other joint frames, as URDF authors do (the iiwa turns its
    frames by 180° about z, Laikago's joints turn about x and -z, Panda's fingers sit 45°
    off): a share of the nodes get a random axis-aligned frame C (some also turned by a
    random angle about one axis), and the node's origin, rotation and axis are rewritten so
    that every link moves exactly as before (world frame W_i becomes W_i C_i; positions,
    and so the EE positions, are unchanged; EE orientations turn by their C)."""
    n = tree.n_nodes
    frames = np.repeat(np.eye(3)[None], n, axis=0)
    for i in np.nonzero(rng.random(n) < share)[0]:
        frames[i] = _AXIS_ALIGNED[rng.integers(len(_AXIS_ALIGNED))]
        if rng.random() < 0.2:
            frames[i] = frames[i] @ rpy_to_matrix(
                *(np.eye(3)[rng.integers(3)] * rng.uniform(-math.pi, math.pi))
            )
    # A branching base's `none` root is the base frame itself (the URDF importer lays it at
    # identity), so it keeps its frame.
    frames[(tree.parents < 0) & (tree.joint_types == NONE)] = np.eye(3)
    parent = np.where(tree.parents >= 0, tree.parents, 0)
    before = np.where((tree.parents >= 0)[:, None, None], frames[parent], np.eye(3))
    transpose = before.transpose(0, 2, 1)
    return replace(
        tree,
        origin_xyz=np.einsum("nij,nj->ni", transpose, tree.origin_xyz),
        origin_rotation=transpose @ tree.origin_rotation @ frames,
        axis=np.einsum("nji,nj->ni", frames, tree.axis),
    )
