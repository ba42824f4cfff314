"""Robots as kinematic trees: the data model, robot families and URDF."""

from robot_embed.robots.families import sample_family, sample_reachers
from robot_embed.robots.tree import (
    JOINT_TYPES,
    KinematicTree,
    describe,
    planar_tree,
    reacher,
)
from robot_embed.robots.urdf import parse_urdf, read_urdf, to_urdf, write_urdf

__all__ = [
    "JOINT_TYPES",
    "KinematicTree",
    "describe",
    "parse_urdf",
    "planar_tree",
    "reacher",
    "read_urdf",
    "sample_family",
    "sample_reachers",
    "to_urdf",
    "write_urdf",
]
