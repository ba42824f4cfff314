"""Robots as kinematic trees: the data model, the reacher family and URDF."""

from robot_embed.robots.tree import KinematicTree, reacher, sample_reachers
from robot_embed.robots.urdf import parse_urdf, read_urdf, to_urdf, write_urdf

__all__ = [
    "KinematicTree",
    "parse_urdf",
    "reacher",
    "read_urdf",
    "sample_reachers",
    "to_urdf",
    "write_urdf",
]
