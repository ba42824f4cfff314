"""One way in for every robot file: :func:`read_robot` picks the reader (URDF or MJCF)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from robot_embed.errors import InputError
from robot_embed.robots.mjcf import read_mjcf
from robot_embed.robots.tree import KinematicTree
from robot_embed.robots.urdf import read_urdf, read_urdf_bytes, shipped_path

#: Suffixes that name their format; any other file is told by its root element.
_SUFFIXES = {".urdf": "urdf", ".mjcf": "mjcf"}
_ROOT = re.compile(rb"<\s*(mujoco|robot)[\s/>]")
_SKIPPED = re.compile(rb"<\?.*?\?>|<!--.*?-->", re.S)


def robot_format(path: str | Path) -> str:
    """``"urdf"`` or ``"mjcf"``: by the suffix (``.urdf``, ``.mjcf``), else by the file's
    root element (``<robot>`` or ``<mujoco>``; a URDF saved as ``.xml`` is a URDF).
    Unknown content, and what is not a regular file (a pipe is read once), is read as
    URDF, whose reader names what it found."""
    known = _SUFFIXES.get(Path(path).suffix.lower())
    if known is not None or not Path(path).is_file():  # a pipe or device is read once, as URDF
        return known or "urdf"
    head = _SKIPPED.sub(b"", read_urdf_bytes(path)[: 1 << 16])
    match = _ROOT.search(head)
    return "mjcf" if match is not None and match.group(1) == b"mujoco" else "urdf"


def read_robot(
    path: str | Path,
    ee: Sequence[str] = (),
    move_base: bool = False,
    actuated: Sequence[str] = (),
) -> KinematicTree:
    """The robot of a URDF or MJCF file (:func:`~robot_embed.robots.urdf.read_urdf`,
    :func:`~robot_embed.robots.mjcf.read_mjcf`); ``ee``: links, bodies or sites to use as
    end effectors instead of the leaves. A relative path that is not here may name a file
    of ``pybullet_data`` (:func:`~robot_embed.robots.urdf.shipped_path`). ``move_base``:
    an MJCF robot's floating base moves with its joints; ``actuated``: a closed chain's
    input joints (``read_mjcf``)."""
    path = shipped_path(path)
    if robot_format(path) == "mjcf":
        return read_mjcf(path, ee, move_base, actuated)
    if move_base:
        raise InputError(f"{path}: --move-base moves an MJCF robot's free joint; a URDF has none")
    if actuated:
        raise InputError(f"{path}: --actuated names a closed chain's inputs; a URDF has no loops")
    return read_urdf(path, ee)
