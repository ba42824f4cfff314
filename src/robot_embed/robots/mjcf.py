"""MJCF import: the robot of a MuJoCo model, read from MuJoCo's own compiled model.

MuJoCo compiles the XML (defaults and ``childclass``, degrees or radians, Euler sequences,
the five spellings of an orientation, ``<include>``, ``autolimits``); this module reads the
compiled arrays (``body_pos``, ``body_quat``, ``jnt_pos``, ``jnt_axis``, ``qpos0``,
``jnt_range``) and never the raw XML's numbers, so every spelling means what it means to
MuJoCo, and ``mj_kinematics`` is the truth the tests compare against.

The joint positions are MuJoCo's ``qpos``, so simulator data feeds in as it is:

- a ``hinge`` turns about its own ``pos`` (the pivot) by ``qpos - ref``; a ``slide`` moves
  by ``qpos - ref``: the node's fixed transform holds the pivot and ``-ref``, so the node's
  joint position *is* qpos (limits: ``range`` where limited; an unlimited hinge is
  continuous, an unlimited slide unbounded);
- several joints in one body are applied in order, as MuJoCo does: one node each;
- a ``ball`` (4 qpos numbers, a unit quaternion ``w x y z``) is three continuous nodes
  about the body's x, y and z axes in turn (intrinsic x-y-z Euler angles). Why: every
  algorithm (FK, the LM's Jacobian, the models' per-node features) stays one Rodrigues
  formula per node, and every rotation has such angles, so the map is exact both ways
  (:func:`qpos_from_joint_positions`, :func:`joint_positions_from_qpos`); the price is the
  Euler angles' singularity at a middle angle of ±90°, where the LM's damping carries it
  through. A ball's ``range`` (a cone) is not a box of Euler angles and is not enforced;
- a ``free`` joint at the robot's root is the floating base: kinematics are relative to
  that body, whose pose (qpos's 7 numbers) places them in the world
  (:func:`robot_embed.kinematics.frame_poses`' ``base_pose``); with ``move_base`` it is six
  more joints at the root (three slides and three Euler turns), so IK moves the base too. A
  free body that carries no other joint is a loose object, not part of the robot;
- ``equality joint`` couplings that are linear are mimic joints (URDF's), also in a chain
  (a joint following a mimic joint follows its source); ``equality tendon`` on fixed
  tendons that tie one joint to another are such couplings too; ``connect`` and ``weld``
  (closed chains, between bodies or sites), polynomial couplings and tendon couplings over
  three or more joints (linear terms: dm_control's quadruped holds ``pitch + knee +
  ankle``) are the tree's :class:`~robot_embed.robots.tree.Loop` closures, and the joints
  that the actuators drive (directly, or through a fixed tendon: its joints that no
  coupling sets) are its actuated joints (the passive ones follow from the loops; a caller
  can name the actuated joints instead). A branch that only closes a loop ends in a leaf
  at its anchor. A limited fixed tendon of a narrow range that no actuator pulls
  (:data:`TENDON_HOLD_WIDTH`: ToddlerBot's waist ties its motors to its joints by tendons
  held within ±0.03 and ±0.001) is such a coupling, held at its range's middle. With
  ``--ee``, a coupling one of whose joints is kept keeps them all, and a loop that sets no
  joint on a path to an EE is left out. Other couplings (spatial tendons, a polynomial of
  a tendon over several joints) and wider tendon ranges (an inequality) are left out, in
  one warning line (``inspect --json`` lists them under ``left_out``).

End effectors are the leaf bodies (as URDF's leaf links), or any bodies and sites named by
``end_effectors`` (MJCF marks tool frames with sites). Geometry files (meshes, textures,
height fields, skins) are not loaded: kinematics needs none, so absent ones do not stop a
load (one warning line names them) and a robot with meshes reads in tens of milliseconds.
Hostile input is refused in one line: files over :data:`MAX_MJCF_BYTES` (with their
includes), DTDs and entities, an ``<include>`` that leaves the model's folder or loops, a
model MuJoCo cannot compile (its message), a model without joints.
"""

from __future__ import annotations

import logging
import math
import os
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple
from xml.sax.saxutils import quoteattr

import numpy as np

from robot_embed.errors import InputError
from robot_embed.robots.assembly import (
    MovableJoint,
    Node,
    build_tree,
    keep_drivers,
    keep_path,
    kept_paths,
    preorder,
)
from robot_embed.robots.tree import (
    CONTINUOUS,
    NONE,
    PRISMATIC,
    UNLIMITED,
    KinematicTree,
    Loop,
    SourceMap,
    printable,
)
from robot_embed.robots.urdf import DEFAULT_CAPSULE_RADIUS
from robot_embed.robots.xml import read_capped, xml_root

#: A model file and its includes larger than this together are refused (a Menagerie robot
#: is well under 1 MB); at most this many bytes + 1 are read of any one file.
MAX_MJCF_BYTES = 16 << 20
MAX_INCLUDES = 256
#: MuJoCo's joint type codes (``mjtJoint``), compared as ints: its enums are not hashable
#: like ints inside ``x in (...)``.
FREE, BALL, SLIDE, HINGE = 0, 1, 2, 3
_KINDS = {FREE: "free", BALL: "ball", SLIDE: "slide", HINGE: "hinge"}
_EQ_KINDS = {0: "connect", 1: "weld", 2: "joint", 3: "tendon", 4: "flex", 7: "distance"}
_EQ_CONNECT, _EQ_WELD, _EQ_JOINT, _EQ_TENDON = 0, 1, 2, 3
_SITE = 6  # mjOBJ_SITE
#: Actuator transmissions through a joint (``mjTRN_JOINT``, ``mjTRN_JOINTINPARENT``).
_BY_JOINT = (0, 1)
#: Through a tendon (``mjTRN_TENDON``); a tendon's wrap around a joint (``mjWRAP_JOINT``).
_BY_TENDON, _WRAP_JOINT = 3, 1
_BALL_AXES = np.eye(3)
#: A limited fixed tendon over two joints or more, which no actuator pulls, whose range is
#: at most this wide (in its length's units: its joints' radians or metres, times their
#: coef) and at most :data:`TENDON_HOLD_SHARE` of what its joints' ranges span, is read as
#: a coupling held at the range's middle: a gear train's ratio that the file keeps within
#: a slack, as ToddlerBot's waist ties its two motors to its roll and yaw (±0.03 of 6.5,
#: ±0.001 of 7.0). Any other range limits the joints (an inequality) and is left out, named.
TENDON_HOLD_WIDTH = 0.1
TENDON_HOLD_SHARE = 0.02
#: The custom ``<text>`` in which :func:`to_mjcf` names a closed chain's aimed EEs (one per
#: line; MJCF has no word for the leaves that only close a loop): a file read without
#: ``end_effectors`` (``--ee``) aims those.
AIMED_TEXT = "robot_embed:aimed"

_log = logging.getLogger(__name__)


# ---------------------------------------------------------------------- rotations
def quaternion_matrix(quaternion: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions ``w x y z`` (normalised here) → (..., 3, 3) rotations."""
    q = np.asarray(quaternion, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    skew = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * skew + (1 - math.cos(angle)) * (skew @ skew)


def euler_from_quaternion(quaternion: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions → (..., 3) intrinsic x-y-z Euler angles (a, b, c), with
    ``R = Rx(a) · Ry(b) · Rz(c)``, b in [-π/2, π/2] (at b = ±π/2 the turn is put in a)."""
    r = quaternion_matrix(quaternion)
    b = np.arcsin(np.clip(r[..., 0, 2], -1.0, 1.0))
    locked = np.hypot(r[..., 0, 0], r[..., 0, 1]) < 1e-12
    a = np.where(
        locked, np.arctan2(r[..., 2, 1], r[..., 1, 1]), np.arctan2(-r[..., 1, 2], r[..., 2, 2])
    )
    c = np.where(locked, 0.0, np.arctan2(-r[..., 0, 1], r[..., 0, 0]))
    return np.stack([a, b, c], -1)


def quaternion_from_euler(angles: np.ndarray) -> np.ndarray:
    """(..., 3) intrinsic x-y-z Euler angles → (..., 4) unit quaternions ``w x y z``
    (w ≥ 0): the inverse of :func:`euler_from_quaternion`."""
    half = 0.5 * np.asarray(angles, dtype=np.float64)
    c, s = np.cos(half), np.sin(half)
    zero = np.zeros_like(c[..., 0])
    q = np.stack([c[..., 0], s[..., 0], zero, zero], -1)
    for k, index in ((1, 2), (2, 3)):
        turn = np.stack([c[..., k], zero, zero, zero], -1)
        turn[..., index] = s[..., k]
        q = _multiply(q, turn)
    return np.where(q[..., :1] < 0, -q, q)


def _multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton products of (..., 4) quaternions ``w x y z``."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        -1,
    )


# ---------------------------------------------------------------------- files
def _check_includes(path: Path, data: bytes) -> None:
    """Every ``<include>`` of the model, and theirs, names a file inside the model's folder
    and none includes itself; the files together stay under :data:`MAX_MJCF_BYTES`."""
    folder = path.resolve().parent
    budget = MAX_MJCF_BYTES - len(data)
    count = 0

    def visit(current: Path, text: bytes, chain: tuple[Path, ...]) -> None:
        nonlocal budget, count
        for element in xml_root(text, str(current), "MJCF model").iter("include"):
            name = element.get("file")
            if not name:
                raise InputError(f"{current}: an <include> needs file=...")
            target = (folder / name).resolve()
            if not target.is_relative_to(folder):
                raise InputError(
                    f"{current}: <include file='{printable(name)}'> leaves the model's folder "
                    f"{folder}; copy the file beside the model"
                )
            if target in chain:
                raise InputError(
                    f"{current}: <include file='{printable(name)}'> includes itself (a loop)"
                )
            count += 1
            if count > MAX_INCLUDES:
                raise InputError(f"{path}: more than {MAX_INCLUDES} includes; not a robot model")
            if not target.is_file():
                raise InputError(
                    f"{current}: <include file='{printable(name)}'> names no file ({target})"
                )
            included = read_capped(target, MAX_MJCF_BYTES, "MJCF include")
            budget -= len(included)
            if budget < 0:
                raise InputError(
                    f"{path}: the model and its includes are larger than {MAX_MJCF_BYTES} "
                    "bytes; refusing it"
                )
            visit(target, included, (*chain, target))

    visit(path, data, (path.resolve(),))


def _asset_path(spec: Any, directory: str, file: str) -> Path:
    base = Path(spec.modelfiledir or ".")
    return Path(file) if os.path.isabs(file) else base / (directory or "") / file


def _without_geometry(spec: Any, source: str) -> None:
    """Replace every mesh, texture, height field and skin by a placeholder before MuJoCo
    compiles: kinematics needs no geometry (body frames never depend on it), loading it is
    most of a robot file's compile time, and users often hold an XML without its assets
    (the absent files are named in one line). Where a free body is aligned to its inertia
    (``alignfree``), which meshes shape, meshes that are present stay."""
    import mujoco

    def absent(directory: str, file: str) -> bool:
        return bool(file) and not _asset_path(spec, directory, file).is_file()

    aligned = spec.compiler.alignfree or any(
        int(j.type) == FREE and int(j.align) == 1 for j in spec.joints
    )
    missing = [m.file for m in spec.meshes if absent(spec.meshdir, m.file)]
    stripped = {m.name for m in spec.meshes if not aligned or absent(spec.meshdir, m.file)}
    fields = {h.name for h in spec.hfields}
    missing += [h.file for h in spec.hfields if absent(spec.meshdir, h.file)]
    for geom in spec.geoms:  # a small sphere where the mesh or height field was
        if geom.meshname in stripped or geom.hfieldname in fields:
            geom.type, geom.meshname, geom.hfieldname = mujoco.mjtGeom.mjGEOM_SPHERE, "", ""
            geom.size = [0.01, 0.0, 0.0]
    for asset in [m for m in spec.meshes if m.name in stripped] + list(spec.hfields):
        spec.delete(asset)
    for texture in spec.textures:
        missing += [f for f in (texture.file, *texture.cubefiles) if absent(spec.texturedir, f)]
        texture.file = ""
        texture.cubefiles = [""] * len(texture.cubefiles)
        texture.builtin = mujoco.mjtBuiltin.mjBUILTIN_FLAT
        texture.width = texture.height = 2
    for skin in list(spec.skins):
        missing += [skin.file] if absent(spec.meshdir, skin.file) else []
        spec.delete(skin)
    if missing:
        shown = ", ".join(printable(f) for f in missing[:3])
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        _log.warning(
            f"{source}: {len(missing)} asset file(s) absent ({shown}{more}); kinematics "
            "needs no geometry, so placeholders stand in for them"
        )


def _mujoco_message(error: Exception) -> str:
    """MuJoCo's error as one line."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return printable("; ".join(lines)).removeprefix("Error: ").replace("XML Error: ", "")


def _spec(model: Path | str, source: str) -> Any:
    """MuJoCo's parse of a file (a path) or of XML text (a string). MuJoCo's own warnings
    go to this module's debug log, not into a ``MUJOCO_LOG.TXT`` in the user's folder."""
    import mujoco

    mujoco.set_mju_user_warning(lambda message: _log.debug(f"{source}: MuJoCo: {message}"))
    try:
        if isinstance(model, Path):
            return mujoco.MjSpec.from_file(str(model))
        return mujoco.MjSpec.from_string(model)
    except ValueError as error:
        raise InputError(
            f"{source}: MuJoCo cannot read the model ({_mujoco_message(error)})"
        ) from None


def compile_spec(spec: Any, source: str) -> Any:
    """MuJoCo's model of ``spec``, for kinematics: without its geometry's files (see
    :func:`_without_geometry`); a moving body without mass, which only dynamics cares
    about, given a tiny one."""
    _without_geometry(spec, source)
    try:
        with warnings.catch_warnings():  # MuJoCo's deprecation notes are not the user's
            warnings.simplefilter("ignore")
            return spec.compile()
    except ValueError as error:
        if "mass and inertia of moving bodies" not in str(error):
            raise _not_compiled(source, error) from None
    spec.compiler.boundmass, spec.compiler.boundinertia = 1e-9, 1e-12
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return spec.compile()
    except ValueError as error:
        raise _not_compiled(source, error) from None


def _not_compiled(source: str, error: ValueError) -> InputError:
    """MuJoCo's refusal of a model, in one line that names the element to fix."""
    return InputError(
        f"{source}: MuJoCo cannot compile the model ({_mujoco_message(error)}); fix that "
        "element of the file"
    )


def load_mujoco(path: str | Path) -> Any:
    """MuJoCo's compiled model (``MjModel``) of an MJCF file, checked as :func:`read_mjcf`
    checks it: the model the tests and benchmarks compare the library against."""

    path = Path(path)
    data = read_capped(path, MAX_MJCF_BYTES, "MJCF model")
    root = xml_root(data, str(path), "MJCF model")
    if root.tag != "mujoco":
        hint = "; it is a URDF: read it with read_urdf or read_robot" if root.tag == "robot" else ""
        raise InputError(
            f"{path}: expected an MJCF model (a <mujoco> root element), got "
            f"<{printable(str(root.tag))}>{hint}"
        )
    _check_includes(path, data)
    text = None if path.is_file() else data.decode("utf-8", "replace")
    return compile_spec(_spec(path if text is None else text, str(path)), str(path))


def parse_mjcf(
    text: str | bytes,
    source: str = "MJCF",
    end_effectors: Sequence[str] = (),
    move_base: bool = False,
    actuated: Sequence[str] = (),
) -> KinematicTree:
    """The robot of MJCF text (no ``<include>``: read a file with :func:`read_mjcf`)."""

    data = text.encode() if isinstance(text, str) else bytes(text)
    if len(data) > MAX_MJCF_BYTES:
        raise InputError(f"{source}: larger than {MAX_MJCF_BYTES} bytes; refusing it")
    root = xml_root(data, source, "MJCF model")
    if root.tag != "mujoco":
        raise InputError(f"{source}: expected a <mujoco> root element, got <{printable(root.tag)}>")
    if root.find(".//include") is not None:
        raise InputError(f"{source}: <include> needs the model's folder; read it with read_mjcf")
    spec = _spec(data.decode("utf-8", "replace"), source)
    return model_tree(compile_spec(spec, source), source, end_effectors, move_base, actuated)


def read_mjcf(
    path: str | Path,
    ee: Sequence[str] = (),
    move_base: bool = False,
    actuated: Sequence[str] = (),
) -> KinematicTree:
    """The robot of an MJCF file (see the module docstring); ``ee``: body or site names to
    use as end effectors instead of the leaf bodies; ``move_base``: the floating base moves
    with the joints; ``actuated``: a closed chain's input joints (:func:`model_tree`).

    Raises:
        InputError: hostile or malformed input, or a model with no robot in it.
    """
    return model_tree(load_mujoco(path), str(path), ee, move_base, actuated)


# ---------------------------------------------------------------------- the tree
class _Names:
    """MuJoCo's names of a model's objects; an unnamed one is ``<kind><id>``."""

    def __init__(self, model: Any) -> None:
        import mujoco

        self.model, self.mujoco = model, mujoco

    def __call__(self, kind: str, index: int) -> str:
        enum = getattr(self.mujoco.mjtObj, f"mjOBJ_{kind.upper()}")
        return self.mujoco.mj_id2name(self.model, enum, index) or f"{kind}{index}"


def _robot_roots(model: Any, source: str, name: _Names) -> tuple[list[int], int | None, list[str]]:
    """The world's children that make the robot, the floating base body (or ``None``) and
    what is left out. The robot: the subtree with the most hinge, slide and ball joints, and
    every other fixed subtree beside a fixed one; free bodies without such joints are loose
    objects."""
    types = model.jnt_type.astype(int)
    roots = model.body_rootid[model.jnt_bodyid]
    counts: dict[int, int] = {}
    for root, kind in zip(roots.tolist(), types.tolist(), strict=True):
        counts[root] = counts.get(root, 0) + (kind != FREE)
    if model.njnt == 0:
        raise InputError(f"{source}: the model has no joints; nothing moves (not a robot)")
    floating = {int(model.jnt_bodyid[j]) for j in np.flatnonzero(types == FREE)}
    moving = [r for r in sorted(counts) if counts[r] > 0]
    if not moving:
        raise InputError(
            f"{source}: every joint is the free joint of a loose object; a robot needs "
            "hinge, slide or ball joints"
        )
    best = max(moving, key=lambda r: counts[r])
    chosen = [best] if best in floating else [r for r in moving if r not in floating]
    left = [
        f"the loose object '{printable(name('body', r))}' (a free body)"
        if counts[r] == 0
        else f"the floating body '{printable(name('body', r))}' and its {counts[r]} joint(s)"
        for r in sorted(counts)
        if r not in chosen and r in floating
    ]
    return chosen, best if best in floating else None, left


def model_tree(
    model: Any,
    source: str,
    end_effectors: Sequence[str] = (),
    move_base: bool = False,
    actuated: Sequence[str] = (),
) -> KinematicTree:
    """The robot of a compiled MuJoCo model (``MjModel``); see the module docstring.
    ``actuated``: a closed chain's input joints by name, instead of the actuators'.
    ``move_base``: a floating base's free joint is six nodes at the root (slides along the
    world's x, y, z, then turns about x, y, z: its quaternion's Euler angles), so IK and
    FK move the base too and the base frame is the world's."""
    name = _Names(model)
    roots, floating, left_out = _robot_roots(model, source, name)
    if move_base and floating is None:
        raise InputError(f"{source}: --move-base moves a floating base; this robot's is fixed")
    types = model.jnt_type.astype(int)
    nodes: list[Node] = []
    joint_nodes: dict[int, list[int]] = {}
    # Where each body's frame sits: (owner node, -1 the base; rotation, offset in it).
    frame: dict[int, tuple[int, np.ndarray, np.ndarray]] = {0: (-1, np.eye(3), np.zeros(3))}
    with_joints = set(model.body_rootid[model.jnt_bodyid].tolist())
    for b in range(1, model.nbody):
        root = int(model.body_rootid[b])
        # outside the robot: a subtree without joints is part of the world (a fixed
        # robot's base frame), unless it hangs from a mocap body (a target the simulation
        # moves, which an equality drags the robot to: no loop's link); any other is left out
        mocap = model.body_mocapid[root] >= 0 and root not in with_joints
        if mocap or (root not in roots and (floating is not None or root in with_joints)):
            continue
        parent = int(model.body_parentid[b])
        if b == floating and not move_base:
            frame[b] = (-1, np.eye(3), np.zeros(3))
            continue
        if b == floating:  # the free joint as six nodes: three slides, three turns
            j, link, first = int(model.body_jntadr[b]), name("body", b), len(nodes)
            for k in range(6):
                kind, axis = (
                    ("prismatic", _BALL_AXES[k]) if k < 3 else ("continuous", _BALL_AXES[k - 3])
                )
                limits = (-math.inf, math.inf) if k < 3 else (-UNLIMITED, UNLIMITED)
                spec = MovableJoint(
                    f"{name('joint', j)}:{'xyz'[k % 3]}{'' if k < 3 else 'r'}", kind, axis, limits
                )
                nodes.append(Node(len(nodes) - 1 if k else -1, np.eye(3), np.zeros(3), spec, link))
            joint_nodes[j] = list(range(first, first + 6))
            frame[b] = (len(nodes) - 1, np.eye(3), np.zeros(3))
            continue
        owner, r, t = frame[parent]
        t = t + r @ model.body_pos[b]
        r = r @ quaternion_matrix(model.body_quat[b])
        link = name("body", b)
        for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
            joint, kind = name("joint", j), int(types[j])
            pivot = model.jnt_pos[j].astype(np.float64)
            ref = float(model.qpos0[model.jnt_qposadr[j]])
            axis = model.jnt_axis[j] / np.linalg.norm(model.jnt_axis[j])
            if kind == BALL:
                first = len(nodes)
                for k, letter in enumerate("xyz"):
                    origin = (r, t + r @ pivot) if k == 0 else (np.eye(3), np.zeros(3))
                    spec = MovableJoint(
                        f"{joint}:{letter}", "continuous", _BALL_AXES[k], (-UNLIMITED, UNLIMITED)
                    )
                    nodes.append(Node(owner if k == 0 else len(nodes) - 1, *origin, spec, link))
                joint_nodes[j] = [first, first + 1, first + 2]
                owner, r, t = len(nodes) - 1, np.eye(3), -pivot
                continue
            limited = bool(model.jnt_limited[j])
            low, high = (float(v) for v in model.jnt_range[j])
            if kind == HINGE:
                spec = MovableJoint(
                    joint,
                    "revolute" if limited else "continuous",
                    axis,
                    (low, high) if limited else (-UNLIMITED, UNLIMITED),
                )
                nodes.append(
                    Node(owner, r @ axis_angle_matrix(axis, -ref), t + r @ pivot, spec, link)
                )
                residual = -pivot
            else:
                spec = MovableJoint(
                    joint, "prismatic", axis, (low, high) if limited else (-math.inf, math.inf)
                )
                nodes.append(Node(owner, r, t - ref * (r @ axis), spec, link))
                residual = np.zeros(3)
            joint_nodes[j] = [len(nodes) - 1]
            owner, r, t = len(nodes) - 1, np.eye(3), residual
        frame[b] = (owner, r, t)
    if not nodes:
        raise InputError(f"{source}: the robot has no movable joint")
    sites = {
        s: (frame[b][0], frame[b][1] @ quaternion_matrix(model.site_quat[s]),
            frame[b][2] + frame[b][1] @ model.site_pos[s])
        for s in range(model.nsite)
        if (b := int(model.site_bodyid[s])) in frame and (b != 0 or floating is None)
    }  # fmt: skip
    left, loops, leaves, labels = _couplings(model, source, name, nodes, joint_nodes, frame, sites)
    left_out += left
    bodies = {b: f for b, f in frame.items() if b != 0}
    named = end_effectors or _aimed_text(model)
    by = "--ee" if end_effectors or not named else f"the custom text {AIMED_TEXT}'s EE"
    chosen = _end_effectors(model, source, name, bodies, sites, named, nodes, by)
    first_ee = len(nodes)
    for _, (owner, r, t), link in chosen:
        nodes.append(Node(owner, r, t, None, link))
    _anchor_leaves(nodes, first_ee, loops, leaves)
    base = name("body", floating) if floating is not None and not move_base else name("body", 0)
    laid, where = preorder(nodes, first_ee, base)
    kept = [lp for lp in loops if all(n in where for n in (*lp.nodes, *lp.terms))]
    why = {  # a coupling of joints on branches that lead to no EE; a loop that sets none
        True: "couples joints on branches to no end effector",
        False: "closes a loop that sets no joint on a path to an end effector",
    }
    left_out += [
        f"{label} ({why[lp.kind == 'joint']})"
        for lp, label in zip(loops, labels, strict=True)
        if lp not in kept
    ]
    if left_out:  # one line for all: the robot is the spanning tree of what it holds
        _log.warning(f"{source}: left out {len(left_out)}: " + "; ".join(left_out))
    held = None if move_base else floating
    source_map = _source_map(model, name, where, joint_nodes, bodies, sites, held, left_out)
    title = model.names.split(b"\x00", 1)[0].decode("utf-8", "replace") or Path(source).stem
    closures = tuple(
        replace(lp, nodes=(where[lp.nodes[0]], where[lp.nodes[1]]),
                terms=tuple(where[n] for n in lp.terms))
        for lp in kept
    )  # fmt: skip
    tree = build_tree(title, laid, source, source_map)
    if not closures:
        return tree
    closed = replace(tree, loops=closures)
    return replace(closed, actuated=_actuated(model, source, joint_nodes, where, closed, actuated))


def _actuated(
    model: Any,
    source: str,
    joint_nodes: dict[int, list[int]],
    where: dict[int, int],
    tree: KinematicTree,
    names: Sequence[str],
) -> np.ndarray | None:
    """(N,) the actuated joints of a closed chain: the joints named by ``names``, else the
    ones the actuators drive, directly or through a fixed tendon (``None`` when no
    actuator drives a joint: the rank decides)."""
    if names:
        known = {n: k for k, n in enumerate(tree.joint_names) if tree.movable[k]}
        missing = [n for n in names if n not in known]
        if missing:
            raise InputError(
                f"{source}: --actuated '{printable(missing[0])}' is no joint of the robot "
                f"(its joints: {', '.join(printable(n) for n in list(known)[:10])})"
            )
        out = np.zeros(tree.n_nodes, dtype=bool)
        out[[known[n] for n in names]] = True
        return _some_left(out, tree, f"{source}: --actuated names")
    out = np.zeros(tree.n_nodes, dtype=bool)
    # a coupling's follower is set by its coupling, not through a tendon that pulls it too
    # (dm_control's quadruped: its tendons over pitch, knee and ankle, whose sum is held)
    followers = {lp.nodes[0] for lp in tree.loops if lp.kind == "joint"}
    for a in range(model.nu):
        target, kind = int(model.actuator_trnid[a, 0]), int(model.actuator_trntype[a])
        if kind in _BY_JOINT:
            nodes = [where[n] for n in joint_nodes.get(target, []) if n in where]
        elif kind == _BY_TENDON:  # a fixed tendon's joints (Menagerie's 2F-85: its drivers)
            joints = [j for j, _ in _fixed_tendon(model, target) or ()]
            nodes = [where[n] for j in joints for n in joint_nodes.get(j, []) if n in where]
            nodes = [n for n in nodes if n not in followers]
        else:
            continue
        out[nodes] = True
    return _some_left(out, tree, f"{source}: its actuators drive") if out.any() else None


def _some_left(actuated: np.ndarray, tree: KinematicTree, who: str) -> np.ndarray:
    """``actuated`` (N,), refused where it takes every joint of the closed chain (the
    loops then have none to set: no input closes them)."""
    dof = tree.movable & (tree.mimic_source < 0)
    if bool(actuated[dof].all()):
        raise InputError(
            f"{who} every joint of the closed chain ({int(dof.sum())}); its loops need "
            "joints to set: name its inputs alone with --actuated JOINT"
        )
    return actuated


def _anchor_leaves(
    nodes: list[Node], first_ee: int, loops: list[Loop], names: list[tuple[str, str]]
) -> None:
    """A leaf at the anchor of each loop frame whose node no EE's path passes (the branch
    of a rod or rocker that only closes a loop), so that the branch is kept; named by
    ``names`` (each loop's two, in order); then the branches of mimic drivers and couplings
    (:func:`~robot_embed.robots.assembly.keep_drivers`). Only the loops that set a joint on
    a kept path (or one that a kept joint sets as a mimic joint) get leaves, found on a
    scratch copy until none is left that does, since a loop's leaves or a coupling's can
    make another loop's joints kept: a loop that sets none (ToddlerBot's neck, with ``--ee``
    on its feet) moves no EE, and is left out."""
    couplings = [(*lp.nodes, *lp.terms) for lp in loops if lp.kind == "joint"]
    frames = [(lp, pair) for lp, pair in zip(loops, names, strict=True) if lp.kind != "joint"]
    # a cycle's joints and their leaders do not change as leaves are added: found once
    cycles = [{_lead(nodes, n) for n in _cycle_joints(nodes, lp.nodes)} for lp, _ in frames]
    waiting, scratch = list(zip(frames, cycles, strict=True)), list(nodes)
    setting: set[int] = set()  # the ids of the loops that set a kept joint
    while waiting:
        keep_drivers(scratch, first_ee, couplings)
        kept = {_lead(scratch, n) for n in kept_paths(scratch, first_ee)}
        moving = [entry for entry, cycle in waiting if kept & cycle]
        if not moving:
            break
        setting |= {id(lp) for lp, _ in moving}
        waiting = [(entry, cycle) for entry, cycle in waiting if id(entry[0]) not in setting]
        _add_anchors(scratch, first_ee, moving)
    # in file order, as if every loop were kept
    _add_anchors(nodes, first_ee, [entry for entry in frames if id(entry[0]) in setting])
    keep_drivers(nodes, first_ee, couplings)


def _add_anchors(
    nodes: list[Node], first_ee: int, frames: list[tuple[Loop, tuple[str, str]]]
) -> None:
    """An aid leaf at each anchor of ``frames`` (loop, its two leaf names) whose node no
    path to a leaf (from ``first_ee`` on) passes yet."""
    kept = kept_paths(nodes, first_ee)
    for lp, leaf_names in frames:
        for k, owner in enumerate(lp.nodes):
            if owner >= 0 and owner not in kept:
                nodes.append(Node(owner, lp.rotation[k], lp.xyz[k], None, leaf_names[k], aid=True))
                keep_path(nodes, owner, kept)


def _lead(nodes: list[Node], node: int) -> int:
    """The node whose position sets ``node``'s (a mimic joint's source; else itself)."""
    return _leader(nodes, node)[0] if nodes[node].joint is not None else node


def _cycle_joints(nodes: list[Node], ends: tuple[int, int]) -> set[int]:
    """The nodes with a joint on the cycle a loop between nodes ``ends`` closes (each end's
    path up to their last common ancestor; -1, the base, has none): the joints it sets."""
    paths = []
    for node in ends:
        path = set()
        while node >= 0:
            path.add(node)
            node = nodes[node].parent
        paths.append(path)
    return {n for n in paths[0] ^ paths[1] if nodes[n].joint is not None}


def _couplings(
    model: Any,
    source: str,
    name: _Names,
    nodes: list[Node],
    joint_nodes: dict[int, list[int]],
    bodies: dict[int, tuple[int, np.ndarray, np.ndarray]],
    sites: dict[int, tuple[int, np.ndarray, np.ndarray]],
) -> tuple[list[str], list[Loop], list[tuple[str, str]], list[str]]:
    """The model's active equality constraints (and tendon holds, :func:`_constraints`):
    linear ``joint`` couplings of two joints become mimic joints (``q1 = m · q2 +
    offset``); ``connect``, ``weld`` and polynomial ``joint`` couplings become loop
    closures (nodes before the layout); the phrases naming what is left out; the names of
    each loop's anchor leaves (in order; a coupling's empty): a site's own, a body's with
    the equality's (``left-foot:equality0``), since the anchor is a point of the body, not
    its frame, which a leaf of that name is; and the phrase naming each loop's constraint."""
    left: list[str] = []
    loops: list[Loop] = []
    leaves: list[tuple[str, str]] = []
    labels: list[str] = []
    for kind, label, constraint, on_sites, a, b, data in _constraints(model, name, left):
        if kind in (_EQ_CONNECT, _EQ_WELD):
            closure = _frame_closure(kind, on_sites, a, b, data, bodies, sites)
            if closure is None:  # outside the robot: a mocap body's frame, or another's
                roots = [int(model.body_rootid[_body_of(model, on_sites, i)]) for i in (a, b)]
                mocap = [printable(name("body", r)) for r in roots if model.body_mocapid[r] >= 0]
                why = f"to the mocap body '{mocap[0]}': a target, not a loop" if mocap else ""
                left.append(f"{label} ({why or 'on a body outside the robot'})")
            else:
                objects = tuple(name("site" if on_sites else "body", i) for i in (a, b))
                loops.append(Loop(*closure, name=constraint, anchors=objects))
                own = [f"{o}:{loops[-1].name}" for o in objects]
                leaves.append(objects if on_sites else (own[0], own[1]))
                labels.append(label)
            continue
        # Σ_held k (q - q0) + Σ_other k (q - q0) = Σ_k c_k (q_b - q_b0)^k (b -1: c_0)
        held, other, c = [(a, 1.0)], [], data[:5]
        if kind == _EQ_TENDON:
            with np.errstate(all="ignore"):  # an overflow is refused below, in one line
                coupling = _tendon_coupling(model, a, b, c)
            if coupling is None:
                left.append(f"{label} (not a linear coupling of the robot's joints)")
                continue
            held, other, b, c = coupling
        coupled = [*(j for j, _ in (*held, *other)), *([b] if b >= 0 else [])]
        if kind not in (_EQ_JOINT, _EQ_TENDON) or not all(j in joint_nodes for j in coupled):
            left.append(f"{label} (not a coupling of the robot's joints)")
            continue
        if any(len(joint_nodes[j]) > 1 for j in coupled):
            left.append(f"{label} (couples a ball joint)")
            continue
        ref = {j: float(model.qpos0[model.jnt_qposadr[j]]) for j in coupled}
        # in independent joints: a mimic joint (q = m q_s + o: couplings in a chain,
        # robosuite's Robotiq S fingers) in its source's position, a joint's parts summed,
        # the left side's constant moved to the right
        driver, m, o = _leader(nodes, joint_nodes[b][0]) if b >= 0 else (-1, 1.0, 0.0)
        side: dict[int, float] = {}
        addend: dict[int, float] = {}  # each left coefficient's largest part
        with np.errstate(all="ignore"):
            inner = np.polynomial.Polynomial([o - ref.get(b, 0.0), m])
            coef = np.polynomial.Polynomial(c if b >= 0 else c[:1])(inner).coef
            polynomial = np.zeros(5)
            polynomial[: coef.size] = coef[:5]
            for j, k in (*held, *other):
                leader, m, o = _leader(nodes, joint_nodes[j][0])
                side[leader] = side.get(leader, 0.0) + k * m
                addend[leader] = max(addend.get(leader, 0.0), abs(k * m))
                polynomial[0] -= k * (o - ref[j])
            if driver in side:  # the driver on the left too: into the polynomial
                polynomial[1] -= side.pop(driver)
        side = {n: k for n, k in side.items() if abs(k) > 1e-12 * addend[n]}  # cancelled: out
        if not side and driver >= 0 and polynomial[1] and not polynomial[2:].any():
            # 0 = p_0 + p_1 q_driver: the driver held (it set itself through a mimic joint)
            side, driver = {driver: -polynomial[1]}, -1
        if not side:
            reason = (
                "sets a joint by a polynomial of itself"
                if driver >= 0 and polynomial[1:].any()
                else "its joints cancel"
            )
            left.append(f"{label} ({reason}, through the joints they follow)")
            continue
        # the joint it sets: the last held one left (an equality joint's first, the last of
        # tendon 1), else the last one left; without a driver, the first other one drives
        own = [n for j, _ in held if (n := _leader(nodes, joint_nodes[j][0])[0]) in side]
        follower = own[-1] if own else list(side)[-1]
        scale = side.pop(follower)
        if driver < 0 and side:
            driver = next(iter(side))
            polynomial[1] -= side.pop(driver)
        with np.errstate(all="ignore"):
            polynomial, weights = polynomial / scale, -np.array(list(side.values())) / scale
        if not (np.isfinite(polynomial).all() and np.isfinite(weights).all()):
            raise InputError(
                f"{source}: {label} couples its joints by numbers that are not finite "
                "(its polycoef, or its tendons' coef); give finite ones"
            )
        if driver < 0:
            polynomial[1:] = 0.0
        elif not (polynomial[2:].any() or side or _read_as_free(follower, loops)):
            # linear, of two joints: URDF's mimic; the joints that followed it follow its
            # driver (a chain of them written source first: Stretch's telescope)
            driver_name = nodes[driver].joint.name  # type: ignore[union-attr]
            follower_name = nodes[follower].joint.name  # type: ignore[union-attr]
            m, o = float(polynomial[1]), float(polynomial[0])
            nodes[follower].joint.mimic = (driver_name, m, o)  # type: ignore[union-attr]
            for n in nodes:
                if n.joint is not None and n.joint.mimic and n.joint.mimic[0] == follower_name:
                    _, m_n, o_n = n.joint.mimic
                    n.joint.mimic = (driver_name, m_n * m, m_n * o + o_n)
            continue
        leaves.append(("", ""))
        labels.append(label)
        loops.append(
            Loop("joint", (follower, driver), polynomial=polynomial, name=constraint,
                 terms=tuple(side), weights=weights)
        )  # fmt: skip
    return left, loops, leaves, labels


class _Constraint(NamedTuple):
    """An equality of the model, or a tendon hold read as one (:func:`_constraints`): its
    ``mjtEq`` kind, the phrase that names it, its name, whether its objects are sites, the
    objects' ids (``b`` -1: none) and its ``eq_data``."""

    kind: int
    label: str
    name: str
    on_sites: bool
    a: int
    b: int
    data: np.ndarray


def _constraints(model: Any, name: _Names, left: list[str]) -> Iterator[_Constraint]:
    """Each active equality as MuJoCo stores it; then each limited fixed tendon that no
    equality holds at a length and whose range holds its joints (:func:`_a_hold`), as the
    equality that would hold it at its range's middle (``tendon1`` alone). Appends
    to ``left`` the phrases of what is left out: an inactive equality, and any other
    limited tendon's range (an inequality on a sum of joints, which the tree cannot hold;
    a spatial tendon's, an actuator's stroke)."""
    held: set[int] = set()  # tendons an active equality holds at a length (`tendon1` alone)
    for e in range(model.neq):
        kind, own = int(model.eq_type[e]), name("equality", e)
        label = f"equality {_EQ_KINDS.get(kind, str(kind))} '{printable(own)}'"
        if not model.eq_active0[e]:  # off in MuJoCo's simulation until switched on
            left.append(f'{label} (inactive: active="false")')
            continue
        a, b = int(model.eq_obj1id[e]), int(model.eq_obj2id[e])
        held |= {a} if kind == _EQ_TENDON and b < 0 else set()
        on_sites = int(model.eq_objtype[e]) == _SITE
        yield _Constraint(kind, label, own, on_sites, a, b, model.eq_data[e].astype(np.float64))
    driven = {  # tendons an actuator pulls: a range there is the actuator's stroke
        int(model.actuator_trnid[a, 0])
        for a in range(model.nu)
        if int(model.actuator_trntype[a]) == _BY_TENDON
    }
    for t in range(model.ntendon):
        if not model.tendon_limited[t] or t in held:
            continue
        own = name("tendon", t)
        low, high = (float(v) for v in model.tendon_range[t])
        joints = _fixed_tendon(model, t)
        if joints is None or t in driven or not _a_hold(model, joints, high - low):
            left.append(
                f"tendon '{printable(own)}' (its range, a limit on its length, is not held)"
            )
            continue
        # MuJoCo's `equality tendon` holds L - L0 = c_0, L0 the length at qpos0
        data = np.zeros(5)
        data[0] = 0.5 * (low + high) - float(model.tendon_length0[t])
        label = f"the range of tendon '{printable(own)}'"
        yield _Constraint(_EQ_TENDON, label, own, False, t, -1, data)


def _a_hold(model: Any, joints: list[tuple[int, float]], width: float) -> bool:
    """Whether a limited fixed tendon over ``joints`` (joint id, coef) with a range
    ``width`` wide holds them in a coupling (a gear train's slack) rather than limits them:
    over two joints or more, at most :data:`TENDON_HOLD_WIDTH` wide and at most
    :data:`TENDON_HOLD_SHARE` of the lengths its joints' ranges span (a robosuite
    gripper's ``[0, 1]`` over two fingers that span 0.14 limits them)."""
    span = sum(
        abs(k) * (float(np.ptp(model.jnt_range[j])) if model.jnt_limited[j] else math.inf)
        for j, k in joints
    )
    return len(joints) >= 2 and width <= min(TENDON_HOLD_WIDTH, TENDON_HOLD_SHARE * span)


def _body_of(model: Any, on_site: bool, i: int) -> int:
    """The body of an equality's object ``i`` (a site's body; -1: the world, 0)."""
    if i < 0:
        return 0
    return int(model.site_bodyid[i]) if on_site else i


def _leader(nodes: list[Node], node: int) -> tuple[int, float, float]:
    """``(leader, m, o)``: the node whose position sets ``node``'s, ``q = m q_leader + o``
    (itself, 1, 0 unless ``node`` is a mimic joint)."""
    mimic = nodes[node].joint.mimic  # type: ignore[union-attr]
    if not mimic:
        return node, 1.0, 0.0
    source, m, o = mimic
    return next(i for i, n in enumerate(nodes) if n.joint and n.joint.name == source), m, o


def _read_as_free(node: int, loops: list[Loop]) -> bool:
    """Whether a joint coupling of ``loops`` reads ``node`` as an independent joint (it
    cannot become a mimic joint itself: the coupling was solved for the joints as they
    were)."""
    return any(node in (*lp.nodes, *lp.terms) for lp in loops if lp.kind == "joint")


def _fixed_tendon(model: Any, tendon: int) -> list[tuple[int, float]] | None:
    """(joint id, coef) of each joint a tendon wraps; ``None`` unless it wraps joints alone
    (a fixed tendon: its length ``Σ coef_i q_i``)."""
    start, count = int(model.tendon_adr[tendon]), int(model.tendon_num[tendon])
    wraps = range(start, start + count)
    joints = [(int(model.wrap_objid[w]), float(model.wrap_prm[w])) for w in wraps
              if model.wrap_type[w] == _WRAP_JOINT]  # fmt: skip
    return joints if len(joints) == count else None


def _tendon_coupling(
    model: Any, first: int, second: int, c: np.ndarray
) -> tuple[list[tuple[int, float]], list[tuple[int, float]], int, np.ndarray] | None:
    """An ``equality tendon`` on fixed tendons as the joint equation it is, ``(held, other,
    b, c)``: ``Σ_held k (q - q0) + Σ_other k (q - q0) = Σ_k c_k (q_b - q_b0)^k`` over
    (joint id, coef) pairs (``b`` -1: ``c_0`` alone), for :func:`_couplings` to solve for
    one of its joints. MuJoCo holds ``L1 - L1_0 = c_0 + Σ_k≥1 c_k (L2 - L2_0)^k`` for
    tendon lengths ``L = Σ coef_i q_i``: tendon 1's joints are ``held``; a tendon 2 of one
    joint is ``b``, one of several (where the polynomial is linear) joins the left side as
    ``other``. ``None`` for any other (a spatial tendon, a polynomial of several joints, a
    zero coefficient)."""
    one = _fixed_tendon(model, first)
    two = _fixed_tendon(model, second) if second >= 0 else []
    if one is None or two is None or not all(k for _, k in one + two):
        return None
    if len(two) > 1 and c[2:].any():
        return None
    if len(two) == 1:
        driver, k2 = two[0]
        return one, [], driver, c * k2 ** np.arange(5)
    return one, [(j, -c[1] * k) for j, k in two], -1, c


def _frame_closure(
    kind: int,
    on_sites: bool,
    a: int,
    b: int,
    data: np.ndarray,
    bodies: dict[int, tuple[int, np.ndarray, np.ndarray]],
    sites: dict[int, tuple[int, np.ndarray, np.ndarray]],
) -> tuple[str, tuple[int, int], np.ndarray, np.ndarray] | None:
    """(kind, nodes, rotation (2, 3, 3), xyz (2, 3)) of a ``connect`` or ``weld``, as MuJoCo
    reads them: on bodies, connect's anchors ``data[0:3]`` in body 1 and ``data[3:6]`` in
    body 2 (the compiler's, from qpos0), weld's ``data[3:6]`` and ``relpose`` quaternion
    ``data[6:10]`` in body 1 and ``data[0:3]`` in body 2; on sites, the site frames.
    ``None`` when either object is not part of the robot."""
    table = sites if on_sites else bodies
    world = (-1, np.eye(3), np.zeros(3))  # body 0 (or an omitted body2): the world
    if a not in table or (b not in table and (on_sites or b > 0)):
        return None
    frames = [table[a], table.get(b, world)]
    if table is sites:
        local = [(np.eye(3), np.zeros(3)), (np.eye(3), np.zeros(3))]
    elif kind == _EQ_CONNECT:
        local = [(np.eye(3), data[0:3]), (np.eye(3), data[3:6])]
    else:
        local = [(quaternion_matrix(data[6:10]), data[3:6]), (np.eye(3), data[0:3])]
    with np.errstate(all="ignore"):  # an infinite anchor: the Loop refuses it in one line
        rotation = np.stack([f[1] @ r for f, (r, _) in zip(frames, local, strict=True)])
        xyz = np.stack([f[2] + f[1] @ t for f, (_, t) in zip(frames, local, strict=True)])
    return (
        "connect" if kind == _EQ_CONNECT else "weld",
        (frames[0][0], frames[1][0]),
        rotation,
        xyz,
    )


def _aimed_text(model: Any) -> list[str]:
    """The EE names of the model's custom text :data:`AIMED_TEXT` (one per line; none
    where it has no such text)."""
    import mujoco

    text = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXT, AIMED_TEXT)
    if text < 0:
        return []
    start, size = int(model.text_adr[text]), int(model.text_size[text])
    data = bytes(model.text_data[start : start + size]).decode("utf-8", "replace")
    return [line for line in data.rstrip("\x00").split("\n") if line]


def _end_effectors(
    model: Any,
    source: str,
    name: _Names,
    bodies: dict[int, tuple[int, np.ndarray, np.ndarray]],
    sites: dict[int, tuple[int, np.ndarray, np.ndarray]],
    chosen: Sequence[str],
    nodes: list[Node],
    by: str = "--ee",
) -> list[tuple[int, tuple[int, np.ndarray, np.ndarray], str]]:
    """(id, frame, name) of each EE: the bodies and sites named by ``chosen`` (named
    ``by``, for the messages), or the leaf bodies that a joint moves (several fixed to
    one node: the first; a leaf with geometry fixed to a node that moves further joints is
    part of that body, as in URDF)."""
    if chosen:
        frames = {name("body", b): f for b, f in bodies.items()}
        frames.update({name("site", s): f for s, f in sites.items()})
        out = []
        for label in dict.fromkeys(chosen):
            if label not in frames:
                known = ", ".join(printable(n) for n in list(frames)[:8])
                raise InputError(
                    f"{source}: {by} '{printable(label)}' is no body or site of the robot "
                    f"(some are: {known})"
                )
            if frames[label][0] < 0:
                raise InputError(
                    f"{source}: {by} '{printable(label)}' is part of the fixed base; "
                    "no joint moves it"
                )
            out.append((0, frames[label], label))
        return out
    has_child = {int(model.body_parentid[b]) for b in bodies}
    moves_more = {n.parent for n in nodes}
    leaves: dict[int, tuple[int, tuple[int, np.ndarray, np.ndarray], str]] = {}
    for b, f in bodies.items():
        if b in has_child or f[0] < 0 or f[0] in leaves:
            continue
        if f[0] in moves_more and model.body_geomnum[b] and not model.body_jntnum[b]:
            continue
        leaves[f[0]] = (b, f, name("body", b))
    if not leaves:
        raise InputError(f"{source}: no body that a joint moves is a leaf; name one with --ee")
    return list(leaves.values())


def _source_map(
    model: Any,
    name: _Names,
    where: dict[int, int],
    joint_nodes: dict[int, list[int]],
    bodies: dict[int, tuple[int, np.ndarray, np.ndarray]],
    sites: dict[int, tuple[int, np.ndarray, np.ndarray]],
    floating: int | None,
    left_out: list[str],
) -> SourceMap:
    """The :class:`SourceMap` of the laid-out tree (``where``: old node → new node)."""
    widths = {FREE: 7, BALL: 4, SLIDE: 1, HINGE: 1}
    joints = range(model.njnt)
    qpos0 = tuple(
        tuple(float(v) for v in model.qpos0[a : a + widths[int(model.jnt_type[j])]])
        for j, a in zip(joints, model.jnt_qposadr.tolist(), strict=True)
    )
    frames = [
        (kind, name(kind, i), f)
        for kind, table in (("body", bodies), ("site", sites))
        for i, f in table.items()
        if f[0] in where
    ]
    return SourceMap(
        joint_names=tuple(name("joint", j) for j in joints),
        joint_kinds=tuple(_KINDS[int(model.jnt_type[j])] for j in joints),
        joint_nodes=tuple(
            tuple(where[n] for n in joint_nodes.get(j, []) if n in where) for j in joints
        ),
        qpos0=qpos0,
        frame_names=tuple(f[1] for f in frames),
        frame_kinds=tuple(f[0] for f in frames),
        frame_node=np.asarray([where[f[2][0]] for f in frames], dtype=np.int64),
        frame_rotation=np.stack([f[2][1] for f in frames]).reshape(-1, 3, 3),
        frame_xyz=np.stack([f[2][2] for f in frames]).reshape(-1, 3),
        base=None if floating is None else name("body", floating),
        left_out=tuple(left_out),
        actuator_names=tuple(name("actuator", a) for a in range(model.nu)),
        actuator_joint=tuple(
            int(model.actuator_trnid[a, 0]) if int(model.actuator_trntype[a]) in _BY_JOINT else -1
            for a in range(model.nu)
        ),
        keyframes=tuple(tuple(float(v) for v in row) for row in model.key_qpos),
    )


# ---------------------------------------------------------------------- qpos
def _source(tree: KinematicTree) -> SourceMap:
    if tree.source is None:
        raise InputError(f"{printable(tree.name)} was not read from an MJCF file; it has no qpos")
    return tree.source


def node_positions(tree: KinematicTree, joint_positions: np.ndarray) -> np.ndarray:
    """(B, N) every node's position from the (B, DOF) joint positions (mimic joints follow
    their driver; EE leaves 0)."""
    q = np.asarray(joint_positions, dtype=np.float64)
    nodes = np.zeros((q.shape[0], tree.n_nodes))
    nodes[:, tree.joint_nodes] = q
    mimic = np.flatnonzero(tree.mimic_source >= 0)
    nodes[:, mimic] = (
        tree.mimic_multiplier[mimic] * nodes[:, tree.mimic_source[mimic]] + tree.mimic_offset[mimic]
    )
    return nodes


def qpos_from_joint_positions(
    tree: KinematicTree, joint_positions: np.ndarray, base_pose: np.ndarray | None = None
) -> np.ndarray:
    """MuJoCo's (B, nq) qpos of (B, DOF) joint positions: hinges and slides as they are,
    a ball's three Euler angles as its quaternion, mimic joints from their driver, the
    floating base at ``base_pose`` ((7,) or (B, 7): x y z qw qx qy qz; its rest pose if
    ``None``) and
    every joint the tree does not hold at its rest qpos."""
    source = _source(tree)
    nodes = node_positions(tree, np.atleast_2d(joint_positions))
    columns = []
    for kind, driven, rest in zip(
        source.joint_kinds, source.joint_nodes, source.qpos0, strict=True
    ):
        if kind == "free" and source.base is not None and base_pose is not None and not driven:
            columns.append(np.broadcast_to(np.asarray(base_pose, np.float64), (len(nodes), 7)))
        elif not driven:
            columns.append(np.broadcast_to(np.asarray(rest), (len(nodes), len(rest))))
        elif kind == "ball":
            columns.append(quaternion_from_euler(nodes[:, list(driven)]))
        elif kind == "free":  # a moving base: its slides, then its turns as a quaternion
            columns += [
                nodes[:, list(driven[:3])],
                quaternion_from_euler(nodes[:, list(driven[3:])]),
            ]
        else:
            columns.append(nodes[:, list(driven)])
    return np.concatenate(columns, axis=1) if columns else np.zeros((len(nodes), 0))


def joint_positions_from_qpos(tree: KinematicTree, qpos: np.ndarray) -> np.ndarray:
    """The (B, DOF) joint positions of MuJoCo's (B, nq) qpos (the inverse of
    :func:`qpos_from_joint_positions` on the joints the tree holds; mimic joints' qpos is
    ignored, as their driver sets them)."""
    source = _source(tree)
    qpos = np.atleast_2d(np.asarray(qpos, dtype=np.float64))
    if qpos.shape[1] != source.nq:
        raise InputError(f"expected qpos of {source.nq} numbers per row, got {qpos.shape[1]}")
    nodes = np.zeros((qpos.shape[0], tree.n_nodes))
    column = 0
    for kind, driven, rest in zip(
        source.joint_kinds, source.joint_nodes, source.qpos0, strict=True
    ):
        width = len(rest)
        if driven:
            values = qpos[:, column : column + width]
            if kind == "free":
                values = np.concatenate([values[:, :3], euler_from_quaternion(values[:, 3:])], 1)
            elif kind == "ball":
                values = euler_from_quaternion(values)
            nodes[:, list(driven)] = values
        column += width
    return nodes[:, tree.joint_nodes]


def qpos_record(tree: KinematicTree, joint_positions: np.ndarray) -> dict[str, Any]:
    """One pose as MuJoCo's joints by name: a number, or a ball's or free joint's list of
    qpos numbers (what ``ik --json`` answers for an MJCF robot)."""
    return qpos_by_name(tree, qpos_from_joint_positions(tree, joint_positions)[0])


def qpos_by_name(tree: KinematicTree, qpos: np.ndarray) -> dict[str, Any]:
    """MuJoCo's ``qpos`` (nq,) of an MJCF robot by joint name (:func:`qpos_record`)."""
    source = _source(tree)
    record: dict[str, Any] = {}
    column = 0
    for joint, rest in zip(source.joint_names, source.qpos0, strict=True):
        values = [float(v) for v in qpos[column : column + len(rest)]]
        record[joint] = values[0] if len(values) == 1 else values
        column += len(rest)
    return record


# ---------------------------------------------------------------------- export
def _numbers(values: np.ndarray) -> str:
    return " ".join(repr(float(v) + 0.0) for v in np.ravel(values))


def to_mjcf(
    tree: KinematicTree,
    capsule_radius: float = DEFAULT_CAPSULE_RADIUS,
    rest: np.ndarray | None = None,
    self_collisions: Sequence[tuple[int, int]] | None = None,
) -> str:
    r"""The MJCF text of ``tree``: one body per node (its fixed transform as ``pos`` and
    ``quat``, its joint a hinge or slide at the body's origin, ``range`` where limited), a
    capsule per outgoing link (a body without one: a sphere for its mass, which collides
    with nothing), EE leaves as bare bodies (an aimed one's with a site of its name: a tool
    frame), mimic joints as
    ``equality joint`` couplings; the other bodies are named by their links where MuJoCo
    can take those names. MuJoCo compiles it with the library's FK, joint positions equal
    to its qpos (a test). Link ``c``'s capsule (in its parent's body) is the geom
    ``link_c``. ``self_collisions``: the link pairs (by their end nodes) that collide with
    each other, as MuJoCo's explicit contact ``pair``\s, every other pair of the robot's
    own links never (:func:`~robot_embed.kinematics.collision.checked_links` gives the
    library's self-collision filter's); they still collide with the world around them.
    ``None``: MuJoCo's default contacts.

    A closed chain's loops are MuJoCo's: each ``connect`` or ``weld`` between two sites at
    its anchor frames (``worldbody``'s for the base), each coupling an ``equality joint``
    (with linear terms: an ``equality tendon`` on fixed tendons), its actuated joints
    motors, and ``rest`` (J,), its rest pose (:func:`~robot_embed.kinematics.loops.
    rest_positions`), the keyframe ``rest``: read back, it is the same closed chain (without
    ``rest``, its rest pose is assembled from every joint at 0). Names are made unique
    (numbered) where the tree's are not. MJCF has no word for the
    :attr:`~KinematicTree.auxiliary` leaves: they are bare bodies, a loop's anchor site
    takes the name of the one at it, and the custom text :data:`AIMED_TEXT` names the aimed
    EEs, which the file read back without ``end_effectors`` takes as them (the loops'
    anchors auxiliary leaves again, of the same names)."""
    from scipy.spatial.transform import Rotation

    quaternions = Rotation.from_matrix(tree.origin_rotation).as_quat(scalar_first=True)
    bodies = _body_names(tree)
    sites: dict[int, list[str]] = {i: [] for i in range(-1, tree.n_nodes)}
    aid = np.zeros(tree.n_nodes, bool) if tree.auxiliary is None else tree.auxiliary
    taken = {bodies[i] for i in tree.end_effectors if not aid[i]}  # the aimed EEs' sites
    anchors: list[list[str]] = []  # each frame loop's two site names
    for lp in tree.loops:
        if lp.kind != "joint":
            frames = Rotation.from_matrix(lp.rotation).as_quat(scalar_first=True)
            anchors.append(
                [
                    _free_name(_anchor_name(tree, aid, bodies, lp, side, len(anchors)), taken)
                    for side in (0, 1)
                ]
            )
            for side, node in enumerate(lp.nodes):
                sites[node].append(
                    f"<site name={quoteattr(anchors[-1][side])} pos="
                    f'"{_numbers(lp.xyz[side])}" quat="{_numbers(frames[side])}"/>'
                )
    children: dict[int, list[int]] = {i: [] for i in range(-1, tree.n_nodes)}
    for i in range(tree.n_nodes):
        children[int(tree.parents[i])].append(i)
    radius = repr(float(capsule_radius))

    used_joints: set[str] = set()
    joint_names = [
        _free_name(printable(n), used_joints) if tree.movable[i] else ""
        for i, n in enumerate(tree.joint_names)
    ]

    # listed pairs alone collide: geoms that collide with the world, never with each other
    filtered = "" if self_collisions is None else ' contype="0" conaffinity="1"'

    def geoms(i: int, indent: str) -> list[str]:
        lines = []
        for c in children[i]:
            if tree.has_link[c]:
                lines.append(
                    f'{indent}<geom name="link_{c}" type="capsule" size="{radius}" '
                    f'fromto="0 0 0 {_numbers(tree.origin_xyz[c])}"{filtered}/>'
                )
        return lines or [
            f'{indent}<geom type="sphere" size="{radius}" contype="0" conaffinity="0"/>'
        ]

    def body(i: int, depth: int) -> list[str]:
        indent = "  " * depth
        head = (
            f'{indent}<body name={quoteattr(bodies[i])} pos="{_numbers(tree.origin_xyz[i])}" '
            f'quat="{_numbers(quaternions[i])}">'
        )
        lines = [head]
        kind = int(tree.joint_types[i])
        if kind != NONE:
            limited = kind != CONTINUOUS and np.isfinite(tree.joint_lower[i])
            low, high = tree.joint_lower[i], tree.joint_upper[i]
            high = max(high, np.nextafter(low, np.inf))  # MuJoCo refuses a locked range
            limits = f' limited="true" range="{_numbers([low, high])}"' if limited else ""
            joint_type = "slide" if kind == PRISMATIC else "hinge"
            lines.append(
                f'{indent}  <joint name={quoteattr(joint_names[i])} type="{joint_type}" '
                f'axis="{_numbers(tree.axis[i])}"{limits}/>'
            )
        if tree.is_end_effector[i]:  # a bare frame: a tool point (a site), no geometry
            lines += [] if aid[i] else [f"{indent}  <site name={quoteattr(bodies[i])}/>"]
        else:
            lines += geoms(i, indent + "  ")
        lines += [f"{indent}  {site}" for site in sites[i]]
        for c in children[i]:
            lines += body(c, depth + 1)
        return [*lines, f"{indent}</body>"]

    lines = [
        f"<mujoco model={quoteattr(printable(tree.name))}>",
        '  <compiler angle="radian" autolimits="false"/>',
        '  <default><joint limited="false"/></default>',
        "  <worldbody>",
        *(f"    {site}" for site in sites[-1]),
        *body(0, 2),
        "  </worldbody>",
    ]
    equalities = [
        f"<joint joint1={quoteattr(joint_names[i])} "
        f"joint2={quoteattr(joint_names[tree.mimic_source[i]])} "
        f'polycoef="{_numbers([tree.mimic_offset[i], tree.mimic_multiplier[i], 0, 0, 0])}"/>'
        for i in np.flatnonzero(tree.mimic_source >= 0)
    ]
    tendons: list[str] = []
    used: set[str] = set()
    frame_anchors = iter(anchors)
    for k, lp in enumerate(tree.loops):
        named = f"name={quoteattr(_free_name(printable(lp.name), used))}"
        if lp.kind != "joint":
            one, two = (quoteattr(n) for n in next(frame_anchors))
            equalities.append(f"<{lp.kind} {named} site1={one} site2={two}/>")
            continue
        a, b = lp.nodes
        polycoef = f'polycoef="{_numbers(lp.polynomial)}"'
        if not lp.terms:  # q_a = p(q_b), every qpos0 0
            driver = f" joint2={quoteattr(joint_names[b])}" if b >= 0 else ""
            equalities.append(
                f"<joint {named} joint1={quoteattr(joint_names[a])}{driver} {polycoef}/>"
            )
            continue
        # q_a - Σ w_j q_j (the follower last: the reader's) = p(q_b)
        held = [(j, -w) for j, w in zip(lp.terms, lp.weights, strict=True)] + [(a, 1.0)]
        tendons.append(_fixed_tendon_xml(f"coupling{k}", held, joint_names))
        driver = ""
        if b >= 0:
            tendons.append(_fixed_tendon_xml(f"coupling{k}_driver", [(b, 1.0)], joint_names))
            driver = f' tendon2="coupling{k}_driver"'
        equalities.append(f'<tendon {named} tendon1="coupling{k}"{driver} {polycoef}/>')
    contacts = [f'<pair geom1="link_{a}" geom2="link_{b}"/>' for a, b in self_collisions or ()]
    for tag, items in (("contact", contacts), ("tendon", tendons), ("equality", equalities)):
        if items:
            lines += [f"  <{tag}>", *(f"    {item}" for item in items), f"  </{tag}>"]
    if tree.loops and tree.actuated is not None:
        motors = np.flatnonzero(tree.actuated_nodes)
        lines += ["  <actuator>"]
        lines += [f"    <motor joint={quoteattr(joint_names[i])}/>" for i in motors]
        lines += ["  </actuator>"]
    if tree.auxiliary is not None and tree.auxiliary.any():  # MJCF's word for them: ours
        aimed = "\n".join(bodies[tree.end_effectors[k]] for k in tree.aimed)
        lines += ["  <custom>", f"    <text name={quoteattr(AIMED_TEXT)} data={quoteattr(aimed)}/>"]
        lines += ["  </custom>"]
    if rest is not None:  # MuJoCo's qpos: every movable node's position, mimic ones too
        qpos = _numbers(node_positions(tree, np.asarray(rest)[None])[0][tree.movable])
        lines += ["  <keyframe>", f'    <key name="rest" qpos="{qpos}"/>', "  </keyframe>"]
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"


def _anchor_name(
    tree: KinematicTree, aid: np.ndarray, bodies: list[str], lp: Loop, side: int, k: int
) -> str:
    """The site name of frame loop ``k``'s anchor on ``side``: the auxiliary leaf's that
    sits at it (the reader names an anchor's leaf by its site: the same name read back),
    else ``loop{k}_{side}``."""
    node = lp.nodes[side]
    for c in np.flatnonzero(aid & (tree.parents == node)) if node >= 0 else ():
        if np.allclose(tree.origin_xyz[c], lp.xyz[side], rtol=0.0, atol=1e-12) and np.allclose(
            tree.origin_rotation[c], lp.rotation[side], rtol=0.0, atol=1e-12
        ):
            return bodies[c]
    return f"loop{k}_{side}"


def _free_name(wanted: str, used: set[str]) -> str:
    """``wanted``, or it numbered (``_1``, ``_2``, ...) where ``used`` holds it (MuJoCo's
    names are unique within their kind), now in ``used``."""
    name, k = wanted, 0
    while name in used:
        k += 1
        name = f"{wanted}_{k}"
    used.add(name)
    return name


def _body_names(tree: KinematicTree) -> list[str]:
    """Each node's body name in :func:`to_mjcf`: the aimed EEs' links' first (their sites
    are named so), then a link's last node (a body of several joints is a node each, the
    last its frame), then the auxiliary leaves' links (a mimic driver's leaf is named as
    its driver's link, which the driver keeps: read back, the leaf is named so again), the
    other nodes (and the unnamed) ``body_<i>``; each unique, and none MuJoCo's
    ``world``."""
    links = [printable(n) for n in tree.link_names]
    ees = [int(i) for i in tree.end_effectors]
    aimed = [ees[k] for k in tree.aimed]
    aid = sorted(set(ees) - set(aimed))
    last = {n: i for i, n in enumerate(links) if i not in aid}
    used = {"world"}
    out = [""] * tree.n_nodes
    for i in [*aimed, *np.flatnonzero(~tree.is_end_effector).tolist(), *aid]:
        named = (i in ees or last[links[i]] == i) and links[i] not in ("", "world")
        wanted = links[i] if named else f"body_{i}"
        out[i] = _free_name(wanted, used)
    return out


def _fixed_tendon_xml(name: str, joints: list[tuple[int, float]], names: list[str]) -> str:
    """A fixed tendon's MJCF: its length ``Σ coef · q`` over ``joints`` (node, coef), the
    nodes' joints named by ``names``."""
    wraps = "".join(
        f'<joint joint={quoteattr(names[j])} coef="{_numbers([w])}"/>' for j, w in joints
    )
    return f'<fixed name="{name}">{wraps}</fixed>'


def write_mjcf(
    tree: KinematicTree,
    path: str | Path,
    capsule_radius: float = DEFAULT_CAPSULE_RADIUS,
    rest: np.ndarray | None = None,
    self_collisions: Sequence[tuple[int, int]] | None = None,
) -> None:
    """Write ``tree``'s MJCF (:func:`to_mjcf`) atomically (temporary file + rename)."""
    from robot_embed.io import atomic_write_bytes

    text = to_mjcf(tree, capsule_radius, rest, self_collisions)
    atomic_write_bytes(Path(path), text.encode())
