"""Batched forward and inverse kinematics, workspaces and self-collision."""

from robot_embed.kinematics.fk import Frames, TreeGroup, forward_kinematics, wrap_angle
from robot_embed.kinematics.table import FlatTrees, RobotTable, flat_forward_kinematics

__all__ = [
    "FlatTrees",
    "Frames",
    "RobotTable",
    "TreeGroup",
    "flat_forward_kinematics",
    "forward_kinematics",
    "wrap_angle",
]
