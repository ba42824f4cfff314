"""URDF import of real robots and export of any kinematic tree.

Import (:func:`parse_urdf`, :func:`read_urdf`):

- the root link is the fixed base; fixed joints are merged by composing their
  transforms, so the tree holds movable joints (revolute, continuous, prismatic) and EE
  leaves only; a base with several movable children becomes a ``none`` root node;
- end effectors are the leaf links after merging, or the links named by
  ``end_effectors``; links that no joint moves are part of the base, and a leaf with a
  shape fixed to a link whose joint moves further joints (a quadruped's shoulder cover)
  is part of that body; a bare frame there (the Panda's grasp target) stays an EE;
  branches that lead to no end effector are pruned;
- axes are normalised (real files carry ``0 -1 6e-17``); a fixed joint's axis is ignored;
- mimic joints are modelled as driven by their master (``q = m · q_master + offset``), as
  Pinocchio and the real mechanisms do: refusing them would turn away the Franka Panda;
- inertials, visuals, collisions, meshes and ``package://`` paths are not read.

It refuses, in one line naming the element, what it cannot represent: floating, planar
and spherical joints, closed loops, duplicate names, links not connected to the base, a
NUL byte, DTDs and entities (defusedxml, DTDs forbidden: no external entity or entity
expansion ever runs), and files over :data:`MAX_URDF_BYTES` (never read past the cap, so
``/dev/zero`` or a pipe cannot exhaust memory).

Export (:func:`to_urdf`): node ``i`` ↔ URDF joint ``i`` ↔ PyBullet link ``i``; movable nodes
move ``body_i``, EE leaves are fixed joints to ``ee_link_i``, and each body carries one
capsule per outgoing link (the self-collision geometry).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from pathlib import Path
from xml.etree.ElementTree import Element
from xml.sax.saxutils import quoteattr

import numpy as np

from robot_embed.errors import InputError
from robot_embed.io import atomic_write_bytes
from robot_embed.robots.assembly import Node, build_tree, keep_drivers, preorder
from robot_embed.robots.real import pybullet_data_path
from robot_embed.robots.tree import (
    CONTINUOUS,
    JOINT_TYPES,
    MAX_OFFSET,
    PRISMATIC,
    REVOLUTE,
    UNLIMITED,
    KinematicTree,
    printable,
)
from robot_embed.robots.xml import read_capped, xml_root

#: URDF files larger than this are refused; at most this many bytes + 1 are ever read.
MAX_URDF_BYTES = 4 << 20
MAX_NODES = 4096
DEFAULT_CAPSULE_RADIUS = 0.01

_log = logging.getLogger(__name__)
_said: set[str] = set()


def _note(message: str) -> None:
    """A reading of the file that the user should know of: one warning line, once per
    process (a file is read more than once by ``generate``)."""
    if message not in _said:
        _said.add(message)
        _log.warning(message)


_MOVABLE = {"revolute": REVOLUTE, "continuous": CONTINUOUS, "prismatic": PRISMATIC}
_SEPARATORS = re.compile(r"[\s,]+")


# ---------------------------------------------------------------------- rotations
def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF's convention: R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(r: np.ndarray) -> tuple[float, float, float]:
    """The inverse of :func:`rpy_to_matrix` (pitch in [-π/2, π/2]); exact zeros stay 0.0."""
    pitch = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    if math.hypot(r[0, 0], r[1, 0]) < 1e-12:  # gimbal lock: put the whole turn in roll
        return math.atan2(-r[1, 2], r[1, 1]) + 0.0, pitch + 0.0, 0.0
    return math.atan2(r[2, 1], r[2, 2]) + 0.0, pitch + 0.0, math.atan2(r[1, 0], r[0, 0]) + 0.0


# ---------------------------------------------------------------------- export
def _f(value: float) -> str:
    """Shortest repr that round-trips a float exactly (-0.0 written as 0.0)."""
    return repr(float(value) + 0.0)


def _axis(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else _f(value)


def to_urdf(
    tree: KinematicTree, capsule_radius: float = DEFAULT_CAPSULE_RADIUS, portable: bool = False
) -> str:
    """The URDF text of ``tree`` (PyBullet loads it with ``useFixedBase=True``).

    Each link's collision is a capsule: PyBullet's ``<capsule>`` (exact in its collision
    queries: the self-collision tests compare with it), or with ``portable`` the standard
    spelling of the same solid, a cylinder along the link and a sphere at each end, which
    urdfdom (Pinocchio) and MuJoCo's URDF compiler read too (``<capsule>`` is not URDF)."""
    r = _f(capsule_radius)
    children: dict[int, list[int]] = {i: [] for i in range(-1, tree.n_nodes)}
    for i in range(tree.n_nodes):
        children[int(tree.parents[i])].append(i)

    def body(i: int) -> str:
        return f"ee_link_{i}" if tree.is_end_effector[i] else f"body_{i}"

    def joint(i: int) -> str:
        return f"ee_{i}" if tree.is_end_effector[i] else f"joint_{i}"

    inertial = (
        '    <inertial><mass value="0.1"/>'
        '<inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>'
    )

    def capsules(i: int) -> list[str]:
        """One capsule per outgoing link of node ``i`` (-1: the base)."""
        geoms = []
        for c in children[i]:
            offset = tree.origin_xyz[c]
            length = tree.link_lengths[c]
            if not tree.has_link[c]:
                continue
            yaw = math.atan2(offset[1], offset[0])
            pitch = math.atan2(math.hypot(offset[0], offset[1]), offset[2])  # z onto the link
            center = " ".join(_f(0.5 * v) for v in offset)
            origin = f'      <origin xyz="{center}" rpy="0.0 {_f(pitch)} {_f(yaw)}"/>\n'
            shape = "cylinder" if portable else "capsule"
            geoms.append(
                f"    <collision>\n{origin}"
                f'      <geometry><{shape} radius="{r}" length="{_f(length)}"/></geometry>\n'
                "    </collision>"
            )
            if portable:
                end = " ".join(_f(v) for v in offset)
                geoms.append(
                    f'    <collision><origin xyz="{end}"/>'
                    f'<geometry><sphere radius="{r}"/></geometry></collision>'
                )
        if portable and geoms:  # the links' common start
            geoms.append(f'    <collision><geometry><sphere radius="{r}"/></geometry></collision>')
        return geoms

    base = capsules(-1)
    lines = [
        '<?xml version="1.0"?>',
        f"<robot name={quoteattr(tree.name)}>",
        *(['  <link name="base">', *base, "  </link>"] if base else ['  <link name="base"/>']),
    ]
    for i in range(tree.n_nodes):
        lines += [f'  <link name="{body(i)}">', inertial, *capsules(i), "  </link>"]
    for i in range(tree.n_nodes):
        parent = "base" if i == 0 else body(int(tree.parents[i]))
        x, y, z = tree.origin_xyz[i]
        roll, pitch, yaw = matrix_to_rpy(tree.origin_rotation[i])
        origin = (
            f'    <origin xyz="{_f(x)} {_f(y)} {_f(z)}" rpy="{_f(roll)} {_f(pitch)} {_f(yaw)}"/>'
        )
        kind = JOINT_TYPES[tree.joint_types[i]]
        head = [
            f'  <joint name="{joint(i)}" type="{"fixed" if kind == "none" else kind}">',
            origin,
            f'    <parent link="{parent}"/>',
            f'    <child link="{body(i)}"/>',
        ]
        if kind == "none":
            lines += [*head, "  </joint>"]
            continue
        bounds = (
            ""
            if kind == "continuous"
            else f'lower="{_f(tree.joint_lower[i])}" upper="{_f(tree.joint_upper[i])}" '
        )
        extra = [f'    <limit {bounds}effort="10.0" velocity="10.0"/>']
        source = int(tree.mimic_source[i])
        if source >= 0:
            extra.append(
                f'    <mimic joint="{joint(source)}" multiplier="{_f(tree.mimic_multiplier[i])}" '
                f'offset="{_f(tree.mimic_offset[i])}"/>'
            )
        axis = " ".join(_axis(v) for v in tree.axis[i])
        lines += [*head, f'    <axis xyz="{axis}"/>', *extra, "  </joint>"]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def write_urdf(tree: KinematicTree, path: str | Path, capsule_radius: float) -> None:
    """Write ``tree``'s URDF atomically (temporary file + rename)."""
    atomic_write_bytes(Path(path), to_urdf(tree, capsule_radius).encode())


# ---------------------------------------------------------------------- import
def _floats(
    element: Element | None, attribute: str, default: str, where: str, count: int
) -> list[float]:
    """``count`` finite numbers of an attribute, read as PyBullet reads them: separated by
    blanks or commas, a stray trailing dot (``-1.57.``) tolerated, extra values ignored."""
    text = default if element is None else element.get(attribute, default)
    if "$(" in text or "${" in text:
        raise InputError(
            f"{where}: unexpanded xacro expression in {attribute}='{printable(text)}'; "
            "run xacro on the file first"
        )
    values = []
    for token in _SEPARATORS.split(text.strip()):
        try:
            values.append(float(token[:-1] if token.endswith(".") and token != "." else token))
        except ValueError:
            raise InputError(
                f"{where}: expected numbers in {attribute}='{printable(text)}'"
            ) from None
    if len(values) < count:
        raise InputError(f"{where}: expected {count} numbers in {attribute}='{printable(text)}'")
    values = values[:count]
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{where}: expected finite numbers in {attribute}='{printable(text)}'")
    return values


class _Joint:
    """One parsed URDF joint (movable or fixed), its origin as (R, t)."""

    def __init__(self, element: Element, source: str) -> None:
        self.name = element.get("name") or ""
        where = f"{source}: joint '{printable(self.name)}'"
        if not self.name:
            raise InputError(f"{source}: every <joint> needs a name")
        kind = element.get("type")
        if kind not in (*_MOVABLE, "fixed"):
            raise InputError(
                f"{where}: unsupported joint type '{printable(str(kind))}' "
                "(expected revolute, continuous, prismatic or fixed)"
            )
        self.kind = kind
        parent_el, child_el = element.find("parent"), element.find("child")
        self.parent = None if parent_el is None else parent_el.get("link")
        self.child = None if child_el is None else child_el.get("link")
        if not self.parent or not self.child:
            raise InputError(f"{where}: needs <parent link=...> and <child link=...>")
        origin = element.find("origin")
        xyz = _floats(origin, "xyz", "0 0 0", where, 3)
        if max(abs(v) for v in xyz) > MAX_OFFSET:
            raise InputError(f"{where}: origin offset beyond {MAX_OFFSET:g} m; not a robot")
        self.t = np.asarray(xyz)
        self.r = rpy_to_matrix(*_floats(origin, "rpy", "0 0 0", where, 3))
        self.axis = np.zeros(3)
        self.limits = (0.0, 0.0)
        self.mimic: tuple[str, float, float] | None = None
        if kind == "fixed":
            return  # a fixed joint's axis and limits mean nothing (files carry "0 0 0")
        axis = np.asarray(_floats(element.find("axis"), "xyz", "1 0 0", where, 3))
        norm = float(np.linalg.norm(axis))
        if norm < 1e-9:
            raise InputError(f"{where}: a {kind} joint needs a nonzero <axis xyz>")
        self.axis = axis / norm
        limit = element.find("limit")
        if kind == "continuous":
            self.limits = (-UNLIMITED, UNLIMITED)
        elif limit is None:
            raise InputError(f"{where}: a {kind} joint needs <limit lower=... upper=...>")
        else:
            lower = _floats(limit, "lower", "0", where, 1)[0]
            upper = _floats(limit, "upper", "0", where, 1)[0]
            if lower > upper:  # PyBullet's (and Bullet's) spelling of "no limit"
                read = "a continuous joint" if kind == "revolute" else "an unbounded stroke"
                _note(
                    f"{where}: <limit lower={lower:g} upper={upper:g}> has lower > upper, "
                    f"read as no limit (as PyBullet does): {read}; if that is a typo, swap them"
                )
                if kind == "revolute":
                    self.kind, lower, upper = "continuous", -UNLIMITED, UNLIMITED
                else:
                    lower, upper = -math.inf, math.inf
            self.limits = (lower, upper)
        mimic = element.find("mimic")
        if mimic is not None:
            master = mimic.get("joint")
            if not master:
                raise InputError(f"{where}: <mimic> needs joint=...")
            multiplier = _floats(mimic, "multiplier", "1", where, 1)[0]
            offset = _floats(mimic, "offset", "0", where, 1)[0]
            self.mimic = (master, multiplier, offset)


def _named(elements: list[Element], kind: str, source: str) -> list[str]:
    names = [element.get("name") or "" for element in elements]
    if any(not name for name in names):
        raise InputError(f"{source}: every <{kind}> needs a name")
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise InputError(f"{source}: two <{kind}> elements are named '{printable(name)}'")
        seen.add(name)
    return names


def _load_xml(data: bytes, source: str) -> Element:
    if len(data) > MAX_URDF_BYTES:
        raise InputError(f"{source}: file is larger than {MAX_URDF_BYTES} bytes; refusing it")
    return xml_root(data, source, "URDF")


def parse_urdf(
    text: str | bytes, source: str = "URDF", end_effectors: Sequence[str] = ()
) -> KinematicTree:
    """Parse URDF text into a :class:`KinematicTree` (see the module docstring).

    ``end_effectors``: link names to use as EEs instead of the leaf links.

    Raises:
        InputError: malformed or hostile XML, or a robot this library cannot represent.
    """
    root, links, joints, base = _parse(text, source)
    shaped = {
        str(e.get("name"))
        for e in root.findall("link")
        if e.find("visual") is not None or e.find("collision") is not None
    }
    return _assemble(
        root.get("name") or "robot", base, links, joints, source, end_effectors, shaped
    )


def _parse(text: str | bytes, source: str) -> tuple[Element, list[str], list[_Joint], str]:
    """The checked file: its root element, link names, joints and base link."""
    data = text.encode() if isinstance(text, str) else bytes(text)
    root = _load_xml(data, source)
    if root.tag != "robot":
        raise InputError(f"{source}: expected a <robot> root element, got <{printable(root.tag)}>")
    links = _named(root.findall("link"), "link", source)
    joint_elements = root.findall("joint")
    _named(joint_elements, "joint", source)
    joints = [_Joint(element, source) for element in joint_elements]
    link_set = set(links)
    parent_joint: dict[str, _Joint] = {}
    for joint in joints:
        for end in (joint.parent, joint.child):
            if end not in link_set:
                raise InputError(
                    f"{source}: joint '{printable(joint.name)}' refers to link "
                    f"'{printable(str(end))}', which is not defined"
                )
        if joint.child in parent_joint:
            raise InputError(
                f"{source}: link '{printable(str(joint.child))}' has two parent joints "
                "(a closed loop); only trees are supported"
            )
        parent_joint[str(joint.child)] = joint
    roots = [link for link in links if link not in parent_joint]
    if len(roots) != 1:
        shown = ", ".join(repr(printable(r)) for r in roots[:5])
        raise InputError(f"{source}: expected one root link, found {len(roots)}: {shown}")
    return root, links, joints, roots[0]


def link_frames(
    path: str | Path,
) -> tuple[Element, dict[str, tuple[str | None, np.ndarray, np.ndarray]]]:
    """Where each link of a URDF file sits: the name of the joint that moves it (``None``:
    the base) and the link's frame in that joint's frame (R, t); with the file's root
    element, whose ``<visual>`` elements a viewer draws there."""
    root, _, joints, base = _parse(read_urdf_bytes(path), str(path))
    nodes, frame = _frames(base, joints, str(path))
    return root, {
        link: (None if owner < 0 else nodes[owner].joint.name, r, t)  # type: ignore[union-attr]
        for link, (owner, r, t) in frame.items()
    }


def _frames(
    base: str, joints: list[_Joint], source: str
) -> tuple[list[Node], dict[str, tuple[int, np.ndarray, np.ndarray]]]:
    """The movable joints as nodes (file order, parents as indices) and where each link
    sits: (its owner node, -1 for the base; its frame in the owner's frame). Fixed joints
    are merged into the link frames."""
    by_parent: dict[str, list[_Joint]] = {}
    for joint in joints:
        by_parent.setdefault(str(joint.parent), []).append(joint)
    nodes: list[Node] = []
    frame: dict[str, tuple[int, np.ndarray, np.ndarray]] = {base: (-1, np.eye(3), np.zeros(3))}
    stack = [base]
    while stack:  # iterative: a hostile file may chain thousands of joints
        link = stack.pop()
        owner, r, t = frame[link]
        for joint in by_parent.get(link, []):
            r_j, t_j = r @ joint.r, r @ joint.t + t
            child = str(joint.child)
            if joint.kind == "fixed":
                frame[child] = (owner, r_j, t_j)
            else:
                nodes.append(Node(owner, r_j, t_j, joint, child))
                if len(nodes) > MAX_NODES:
                    raise InputError(f"{source}: more than {MAX_NODES} joints; not supported")
                frame[child] = (len(nodes) - 1, np.eye(3), np.zeros(3))
        stack.extend(str(j.child) for j in reversed(by_parent.get(link, [])))
    return nodes, frame


def _assemble(
    name: str,
    base: str,
    links: list[str],
    joints: list[_Joint],
    source: str,
    end_effectors: Sequence[str],
    shaped: set[str],
) -> KinematicTree:
    """The tree of the parsed file: fixed joints merged, EEs chosen (``shaped``: the links
    with a visual or collision), pre-order."""
    nodes, frame = _frames(base, joints, source)
    unreached = [link for link in links if link not in frame]
    if unreached:
        raise InputError(
            f"{source}: link '{printable(unreached[0])}' is not connected to the base "
            f"'{printable(base)}' (a detached part or a loop)"
        )
    if not nodes:
        raise InputError(f"{source}: the robot has no movable joint")
    if end_effectors:
        chosen = list(dict.fromkeys(end_effectors))
        for link in chosen:
            if link not in frame:
                movable = [name for name, where in frame.items() if where[0] >= 0]
                known = ", ".join(printable(name) for name in movable[-8:])
                raise InputError(
                    f"{source}: --ee '{printable(link)}' is not a link of the robot (links a "
                    f"joint moves include: {known})"
                )
            if frame[link][0] < 0:
                raise InputError(
                    f"{source}: --ee '{printable(link)}' is part of the fixed base; "
                    "no joint moves it"
                )
    else:
        # Leaf links; but a leaf with a shape (visual or collision), fixed to a link whose
        # joint moves further joints, is part of that body (a quadruped's shoulder cover),
        # while a bare frame there is a tool point (the Panda's grasp target).
        has_child = {str(j.parent) for j in joints}
        moves_more = {n.parent for n in nodes}
        leaves = [
            link
            for link in links
            if link not in has_child
            and frame[link][0] >= 0
            and not (frame[link][0] in moves_more and link in shaped)
        ]
        # Several leaf frames fixed to one body (ROS-Industrial's `ee_link` and `tool0`)
        # are one end effector: the first in the file.
        by_body: dict[int, list[str]] = {}
        for link in leaves:
            by_body.setdefault(frame[link][0], []).append(link)
        chosen = [same[0] for same in by_body.values()]
        for same in (group for group in by_body.values() if len(group) > 1):
            others = ", ".join(f"'{printable(link)}'" for link in same[1:])
            _note(
                f"{source}: {others} fixed to the body of '{printable(same[0])}'; one end "
                f"effector there, '{printable(same[0])}' (--ee LINK picks another)"
            )
    nodes += [Node(frame[link][0], frame[link][1], frame[link][2], None, link) for link in chosen]
    first_ee = len(nodes) - len(chosen)
    keep_drivers(nodes, first_ee)
    laid, _ = preorder(nodes, first_ee, base)
    return build_tree(name, laid, source)


def shipped_path(path: str | Path) -> Path:
    """``path``, or where a relative path that is not here names a file of
    ``pybullet_data`` (``kuka_iiwa/model.urdf``, ``mjcf/humanoid.xml``): that file, said in
    one warning line."""
    path = Path(path)
    if not path.is_absolute() and not path.exists():
        shipped = pybullet_data_path() / path
        if shipped.is_file():
            _note(f"{path} is not in {Path.cwd()}; reading pybullet_data's {shipped}")
            return shipped
        named = sorted(pybullet_data_path().rglob(path.name)) if path.name else []
        if named:  # the file's name is there, under another folder
            shown = ", ".join(str(p.relative_to(pybullet_data_path())) for p in named[:3])
            raise InputError(f"{path}: no such file; pybullet_data has {shown} (pass that path)")
    return path


def read_urdf_bytes(path: str | Path) -> bytes:
    """At most :data:`MAX_URDF_BYTES` + 1 bytes of ``path`` (files, pipes and devices). A
    relative path that is not here but names a file of ``pybullet_data``
    (``kuka_iiwa/model.urdf``) reads that file, and says so."""
    return read_capped(shipped_path(path), MAX_URDF_BYTES, "URDF")


def read_urdf(path: str | Path, end_effectors: Sequence[str] = ()) -> KinematicTree:
    """Read and parse a URDF file (see :func:`parse_urdf`)."""
    return parse_urdf(read_urdf_bytes(path), source=str(path), end_effectors=end_effectors)
