"""Batched forward and inverse kinematics, workspaces and self-collision."""

from robot_embed.kinematics.collision import min_link_distance, self_collides
from robot_embed.kinematics.fk import TreeGroup, forward_kinematics, wrap_angle
from robot_embed.kinematics.ik import IKResult, IKSettings, solve_ik, workspace_radii

__all__ = [
    "IKResult",
    "IKSettings",
    "TreeGroup",
    "forward_kinematics",
    "min_link_distance",
    "self_collides",
    "solve_ik",
    "workspace_radii",
    "wrap_angle",
]
