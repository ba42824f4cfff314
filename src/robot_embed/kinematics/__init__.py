"""Batched forward and inverse kinematics, workspaces and self-collision."""

from robot_embed.config.ik import IKConfig
from robot_embed.kinematics.fk import Frames, wrap_angle
from robot_embed.kinematics.ik import solve_ik, solve_robots
from robot_embed.kinematics.ik_setup import IKTargets
from robot_embed.kinematics.table import (
    FlatTrees,
    RobotTable,
    TreeGroup,
    flat_forward_kinematics,
    forward_kinematics,
    frame_poses,
    tree_groups,
)

__all__ = [
    "FlatTrees",
    "Frames",
    "IKConfig",
    "IKTargets",
    "RobotTable",
    "TreeGroup",
    "flat_forward_kinematics",
    "forward_kinematics",
    "frame_poses",
    "solve_ik",
    "solve_robots",
    "tree_groups",
    "wrap_angle",
]
