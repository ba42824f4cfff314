"""Robots as kinematic trees: the data model, robot families, URDF and MJCF."""

from robot_embed.robots.families import sample_family, sample_reachers
from robot_embed.robots.files import read_robot, robot_format
from robot_embed.robots.mjcf import (
    joint_positions_from_qpos,
    parse_mjcf,
    qpos_from_joint_positions,
    read_mjcf,
    to_mjcf,
    write_mjcf,
)
from robot_embed.robots.tree import (
    JOINT_TYPES,
    KinematicTree,
    SourceMap,
    describe,
    planar_tree,
    reacher,
)
from robot_embed.robots.urdf import parse_urdf, read_urdf, to_urdf, write_urdf

__all__ = [
    "JOINT_TYPES",
    "KinematicTree",
    "SourceMap",
    "describe",
    "joint_positions_from_qpos",
    "parse_mjcf",
    "parse_urdf",
    "planar_tree",
    "qpos_from_joint_positions",
    "reacher",
    "read_mjcf",
    "read_robot",
    "read_urdf",
    "robot_format",
    "sample_family",
    "sample_reachers",
    "to_mjcf",
    "to_urdf",
    "write_mjcf",
    "write_urdf",
]
