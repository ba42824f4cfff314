"""URDF export and safe import of planar kinematic trees.

Layout of an exported robot (node ``i`` of the tree ↔ URDF joint ``i`` ↔ PyBullet link ``i``):

- ``base`` is the fixed world link; joint ``joint_0`` (the root) turns ``body_0`` about z.
- Node ``i`` with parent ``p`` is a joint whose origin sits in ``body_p``'s frame at
  ``link_lengths[i] · (cos α, sin α)`` with yaw ``α = link_angles[i]``; a revolute joint
  for a joint node, a fixed joint for an EE leaf (``ee_i`` → ``ee_link_i``).
- ``body_p`` carries one capsule per outgoing link (the self-collision geometry).

Import refuses what the library cannot represent (non-planar axes, prismatic or floating
joints, closed loops, several roots) with a message that names the element. XML is parsed
by defusedxml with DTDs forbidden, so neither external entities nor entity expansion run.
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.etree.ElementTree import Element, ParseError
from xml.sax.saxutils import quoteattr

import defusedxml.ElementTree as SafeET
import numpy as np
from defusedxml import DefusedXmlException

from robot_embed.errors import InputError
from robot_embed.io import atomic_write_bytes
from robot_embed.robots.tree import UNLIMITED, KinematicTree

#: URDF files larger than this are refused before parsing.
MAX_URDF_BYTES = 1 << 20
DEFAULT_CAPSULE_RADIUS = 0.01


def _f(value: float) -> str:
    """Shortest repr that round-trips a float exactly."""
    return repr(float(value))


def to_urdf(tree: KinematicTree, capsule_radius: float = DEFAULT_CAPSULE_RADIUS) -> str:
    """The URDF text of ``tree`` (PyBullet loads it with ``useFixedBase=True``)."""
    r, half_pi = _f(capsule_radius), _f(math.pi / 2)  # capsules lie along z: pitch them onto x
    lines = [
        '<?xml version="1.0"?>',
        f"<robot name={quoteattr(tree.name)}>",
        '  <link name="base"/>',
    ]
    children: dict[int, list[int]] = {i: [] for i in range(tree.n_nodes)}
    for i in range(1, tree.n_nodes):
        children[int(tree.parents[i])].append(i)

    def body(i: int) -> str:
        return f"ee_link_{i}" if tree.is_end_effector[i] else f"body_{i}"

    for i in range(tree.n_nodes):
        geoms = []
        for c in children[i]:
            length, alpha = tree.link_lengths[c], tree.link_angles[c]
            cx, cy = 0.5 * length * math.cos(alpha), 0.5 * length * math.sin(alpha)
            geoms.append(
                "    <collision>\n"
                f'      <origin xyz="{_f(cx)} {_f(cy)} 0.0" rpy="0.0 {half_pi} {_f(alpha)}"/>\n'
                f'      <geometry><capsule radius="{r}" length="{_f(length)}"/></geometry>\n'
                "    </collision>"
            )
        inertial = (
            '    <inertial><mass value="0.1"/>'
            '<inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>'
        )
        lines += [f'  <link name="{body(i)}">', inertial, *geoms, "  </link>"]
    for i in range(tree.n_nodes):
        parent = "base" if i == 0 else body(int(tree.parents[i]))
        length, alpha = tree.link_lengths[i], tree.link_angles[i]
        x = length if alpha == 0.0 else length * math.cos(alpha)
        y = 0.0 if alpha == 0.0 else length * math.sin(alpha)
        origin = f'    <origin xyz="{_f(x)} {_f(y)} 0.0" rpy="0.0 0.0 {_f(alpha)}"/>'
        if tree.is_end_effector[i]:
            lines += [
                f'  <joint name="{tree.joint_name(i)}" type="fixed">',
                origin,
                f'    <parent link="{parent}"/>',
                f'    <child link="{body(i)}"/>',
                "  </joint>",
            ]
            continue
        lower, upper = tree.joint_lower[i], tree.joint_upper[i]
        unlimited = lower <= -UNLIMITED and upper >= UNLIMITED
        kind = "continuous" if unlimited else "revolute"
        bounds = "" if unlimited else f'lower="{_f(lower)}" upper="{_f(upper)}" '
        limit = f'    <limit {bounds}effort="10.0" velocity="10.0"/>'
        lines += [
            f'  <joint name="{tree.joint_name(i)}" type="{kind}">',
            origin,
            f'    <parent link="{parent}"/>',
            f'    <child link="{body(i)}"/>',
            '    <axis xyz="0 0 1"/>',
            limit,
            "  </joint>",
        ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def _floats(element: Element | None, attribute: str, default: str, where: str) -> list[float]:
    text = default if element is None else element.get(attribute, default)
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        raise InputError(f"{where}: expected numbers in {attribute}={text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{where}: expected finite numbers in {attribute}={text!r}")
    return values


def parse_urdf(text: str | bytes, source: str = "URDF") -> KinematicTree:
    """Parse URDF text into a :class:`KinematicTree` (nodes re-ordered into pre-order).

    Raises:
        InputError: malformed XML, DTDs or entities, unsupported joints, loops, or a
            structure that is not one planar tree.
    """
    if len(text) > MAX_URDF_BYTES:
        raise InputError(f"{source}: file is larger than {MAX_URDF_BYTES} bytes; refusing it")
    try:
        root = SafeET.fromstring(text, forbid_dtd=True, forbid_entities=True)
    except DefusedXmlException:
        raise InputError(
            f"{source}: DTDs and entities are not allowed in a URDF; remove the <!DOCTYPE>"
        ) from None
    except ParseError as error:
        raise InputError(f"{source}: malformed XML ({error})") from None
    if root.tag != "robot":
        raise InputError(f"{source}: expected a <robot> root element, got <{root.tag}>")
    links = [link.get("name") for link in root.findall("link")]
    if any(name is None for name in links):
        raise InputError(f"{source}: every <link> needs a name")
    link_set = set(links)
    joints: dict[str, dict] = {}  # by child link
    for joint in root.findall("joint"):
        name = joint.get("name", "?")
        where = f"{source}: joint {name!r}"
        kind = joint.get("type")
        if kind not in {"revolute", "continuous", "fixed"}:
            raise InputError(
                f"{where}: unsupported joint type {kind!r} (expected revolute, continuous or fixed)"
            )
        parent_el, child_el = joint.find("parent"), joint.find("child")
        parent = None if parent_el is None else parent_el.get("link")
        child = None if child_el is None else child_el.get("link")
        if parent is None or child is None:
            raise InputError(f"{where}: needs <parent link=...> and <child link=...>")
        for end in (parent, child):
            if end not in link_set:
                raise InputError(f"{where}: refers to link {end!r}, which is not defined")
        if child in joints:
            raise InputError(
                f"{where}: link {child!r} has two parent joints (closed loop); "
                "only trees are supported"
            )
        origin = joint.find("origin")
        xyz = _floats(origin, "xyz", "0 0 0", where)
        rpy = _floats(origin, "rpy", "0 0 0", where)
        if len(xyz) != 3 or len(rpy) != 3:
            raise InputError(f"{where}: origin needs three values in xyz and rpy")
        if xyz[2] != 0.0 or rpy[0] != 0.0 or rpy[1] != 0.0:
            raise InputError(
                f"{where}: only planar robots are supported (origin z, roll and pitch must be 0)"
            )
        if kind != "fixed":
            axis = _floats(joint.find("axis"), "xyz", "1 0 0", where)
            if axis != [0.0, 0.0, 1.0]:
                raise InputError(f"{where}: only joints about z are supported (axis 0 0 1)")
        lower, upper = -UNLIMITED, UNLIMITED
        if kind == "revolute":
            limit = joint.find("limit")
            if limit is None:
                raise InputError(f"{where}: a revolute joint needs <limit lower upper>")
            lower = _floats(limit, "lower", "0", where)[0]
            upper = _floats(limit, "upper", "0", where)[0]
            lower, upper = max(lower, -UNLIMITED), min(upper, UNLIMITED)
        joints[child] = {
            "name": name,
            "kind": kind,
            "parent": parent,
            "xyz": xyz,
            "yaw": rpy[2],
            "limits": (lower, upper),
        }
    return _assemble(root.get("name", "robot"), link_set, joints, source)


def _assemble(name: str, links: set[str], joints: dict[str, dict], source: str) -> KinematicTree:
    """Order the joints into a pre-order tree of nodes (joints and EE leaves)."""
    roots = sorted(link for link in links if link not in joints)
    if len(roots) != 1:
        raise InputError(f"{source}: expected one root link, found {len(roots)}: {roots}")
    by_parent: dict[str, list[str]] = {}
    for child, joint in joints.items():
        by_parent.setdefault(joint["parent"], []).append(child)
    base_children = by_parent.get(roots[0], [])
    if len(base_children) != 1 or joints[base_children[0]]["kind"] == "fixed":
        raise InputError(f"{source}: expected one movable root joint on the base link {roots[0]!r}")
    parents: list[int] = []
    lengths: list[float] = []
    angles: list[float] = []
    lower: list[float] = []
    upper: list[float] = []
    stack: list[tuple[str, int]] = [(base_children[0], -1)]
    while stack:
        child, parent_node = stack.pop()
        joint = joints[child]
        node = len(parents)
        kids = by_parent.get(child, [])
        x, y, _ = joint["xyz"]
        yaw = joint["yaw"]
        length = x if yaw == 0.0 and y == 0.0 else math.hypot(x, y)
        if node == 0 and length != 0.0:
            raise InputError(f"{source}: the root joint must sit at the base origin")
        is_leaf = not kids
        if is_leaf and joint["kind"] != "fixed":
            raise InputError(
                f"{source}: joint {joint['name']!r} moves a link with no children; "
                "end the branch with a fixed joint to an end-effector link"
            )
        if not is_leaf and joint["kind"] == "fixed":
            raise InputError(
                f"{source}: fixed joint {joint['name']!r} has children; merge fixed joints "
                "into their parent before import"
            )
        parents.append(parent_node)
        lengths.append(length)
        angles.append(yaw)
        lo, hi = (0.0, 0.0) if is_leaf else joint["limits"]
        lower.append(lo)
        upper.append(hi)
        # Reverse so that the first child in the file is visited first (pre-order).
        stack.extend((kid, node) for kid in reversed(kids))
    return KinematicTree(
        parents=np.asarray(parents),
        link_lengths=np.asarray(lengths),
        joint_lower=np.asarray(lower),
        joint_upper=np.asarray(upper),
        link_angles=np.asarray(angles),
        name=name,
    )


def read_urdf(path: str | Path) -> KinematicTree:
    """Read and parse a URDF file (see :func:`parse_urdf`)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_URDF_BYTES:
            raise InputError(f"{path}: file is larger than {MAX_URDF_BYTES} bytes; refusing it")
        data = path.read_bytes()
    except OSError as error:
        raise InputError(f"{path}: cannot read the URDF ({error.strerror})") from None
    return parse_urdf(data, source=str(path))


def write_urdf(tree: KinematicTree, path: str | Path, capsule_radius: float) -> None:
    """Write ``tree``'s URDF atomically (temporary file + rename)."""
    atomic_write_bytes(Path(path), to_urdf(tree, capsule_radius).encode())
