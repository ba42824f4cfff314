"""The robot families: their names and the defaults of their sizes (torch-free)."""

from __future__ import annotations

from typing import Any

from robot_embed.config.spec import check_choice
from robot_embed.errors import InputError

#: Robot families of `generate`: the paper's planar reacher, spatial serial arms,
#: branching hands and legged bodies, ``spatial`` (all three of those together), and the
#: user's own URDF files.
FAMILIES = ("reacher", "arm", "hand", "legged", "spatial", "linkage", "urdf")
#: The closed-chain families of ``--family linkage`` (:mod:`robot_embed.robots.linkages`).
LINKAGES = ("four_bar", "five_bar", "delta", "stewart", "biped_leg", "parallel_gripper")

#: Family defaults of the fields that are ``None`` until resolved.
FAMILY_DEFAULTS: dict[str, dict[str, Any]] = {
    "reacher": {"joints": (2, 3, 4), "link_length": (0.1, 0.4), "joint_limit_deg": 170.0},
    "arm": {"joints": (3, 4, 5, 6, 7)},
    "hand": {"chains": (2, 3, 4)},
    "legged": {"chains": (2, 3, 4)},
    "spatial": {"joints": (3, 4, 5, 6, 7), "chains": (2, 3, 4)},
    "linkage": {"linkages": LINKAGES},
}


def parse_linkages(text: str) -> tuple[str, ...]:
    """'four_bar,delta' → ('four_bar', 'delta'), each one of :data:`LINKAGES`."""
    names = tuple(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
    for name in names:
        check_choice("linkage", name, LINKAGES)
    if not names:
        raise InputError(f"expected linkages from {', '.join(LINKAGES)}")
    return names
