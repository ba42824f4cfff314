"""Batched, differentiable forward kinematics of planar kinematic trees.

Hand-written because it is the project's own core: PyBullet computes one robot at a time
on the CPU and pytorch_kinematics has no planar-tree model with per-sample link lengths.

FK is two prefix sums over the tree (one batched op per depth level):

    heading_i = heading_parent(i) + link_angle_i + q_i          (joint frame of node i)
    p_i       = p_parent(i) + l_i · (cos φ_i, sin φ_i),   φ_i = heading_parent(i) + link_angle_i

Every function works on the last axis as the node axis, so the same code serves a dense
batch of one topology (``(B, N)`` tensors, shared ``parents``) and a flat batch of mixed
trees (``(N_total,)`` tensors, global ``parents``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from robot_embed.errors import InputError
from robot_embed.robots.tree import UNLIMITED, KinematicTree


def depth_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Node indices grouped by depth, root level first (``parents[i] < i`` assumed)."""
    depth = np.zeros(parents.shape[0], dtype=np.int64)
    for i in range(parents.shape[0]):
        depth[i] = 0 if parents[i] < 0 else depth[parents[i]] + 1
    return [np.flatnonzero(depth == d) for d in range(int(depth.max()) + 1)]


def tree_prefix_sum(
    values: Tensor, parents: Tensor, levels: Sequence[Tensor], chain: bool = False
) -> Tensor:
    """``out[..., i] = values[..., i] + out[..., parents[i]]`` (roots: ``values``).

    Shapes:
        values: (..., N); parents: (N,) with -1 at roots; levels: index tensors by depth.
    """
    if chain:  # a serial chain in order: the same sums, in the same order, in one kernel
        return values.cumsum(-1)
    out = values.clone()
    for nodes in levels[1:]:
        out[..., nodes] = out.index_select(-1, nodes) + out.index_select(-1, parents[nodes])
    return out


def forward_kinematics_frames(
    q: Tensor,
    link_lengths: Tensor,
    link_angles: Tensor,
    parents: Tensor,
    levels: Sequence[Tensor],
    chain: bool = False,
) -> tuple[Tensor, Tensor, Tensor]:
    """Joint-frame headings and node positions of planar trees.

    Shapes:
        q, link_lengths, link_angles: (..., N), broadcastable; leaves have q = 0.
        returns heading, x, y: (..., N); radians, and metres with the root at the origin.
    """
    heading = tree_prefix_sum(q + link_angles, parents, levels, chain)
    # Root: any value will do, its link length is 0. (index_select: far faster than [...])
    parent_heading = heading.index_select(-1, parents.clamp(min=0))
    phi = parent_heading + link_angles
    x = tree_prefix_sum(link_lengths * torch.cos(phi), parents, levels, chain)
    y = tree_prefix_sum(link_lengths * torch.sin(phi), parents, levels, chain)
    return heading, x, y


def wrap_angle(q: Tensor) -> Tensor:
    """Wrap radians to (-π, π]."""
    return torch.pi - torch.remainder(torch.pi - q, 2 * torch.pi)


@dataclass
class TreeGroup:
    """Trees of one topology as dense tensors: the unit that IK and FK batch over.

    Shapes (R robots, N nodes, J joints):
        link_lengths, link_angles, lower, upper: (R, N); parents: (N,);
        joint_nodes: (J,); ee_path_joints: (N,) bool, joints that move the primary EE.
    """

    trees: list[KinematicTree]
    parents: Tensor
    levels: list[Tensor]
    chain: bool
    link_lengths: Tensor
    link_angles: Tensor
    lower: Tensor
    upper: Tensor
    unlimited: Tensor
    joint_nodes: Tensor
    ee: int
    ee_path_joints: Tensor

    @classmethod
    def from_trees(
        cls, trees: Sequence[KinematicTree], dtype: torch.dtype = torch.float64
    ) -> TreeGroup:
        if not trees:
            raise InputError("expected at least one robot")
        first = trees[0]
        if any(t.topology_key != first.topology_key for t in trees):
            raise InputError("expected robots of one topology in a TreeGroup; group them first")

        def stack(key: str) -> Tensor:
            return torch.as_tensor(np.stack([getattr(t, key) for t in trees]), dtype=dtype)

        lower, upper = stack("joint_lower"), stack("joint_upper")
        path_mask = np.zeros(first.n_nodes, dtype=bool)
        path_mask[first.path_to_primary] = True
        path_mask &= ~first.is_end_effector
        return cls(
            trees=list(trees),
            parents=torch.tensor(first.parents),
            levels=[torch.as_tensor(level) for level in depth_levels(first.parents)],
            chain=first.is_chain,
            link_lengths=stack("link_lengths"),
            link_angles=stack("link_angles"),
            lower=lower,
            upper=upper,
            unlimited=(lower <= -UNLIMITED) & (upper >= UNLIMITED),
            joint_nodes=torch.tensor(first.joint_nodes),
            ee=first.primary_end_effector,
            ee_path_joints=torch.as_tensor(path_mask),
        )

    @property
    def n_nodes(self) -> int:
        return int(self.parents.shape[0])

    def node_angles(self, joint_angles: Tensor) -> Tensor:
        """(B, J) joint angles → (B, N) node angles, 0 at the leaves."""
        q = joint_angles.new_zeros((*joint_angles.shape[:-1], self.n_nodes))
        q[..., self.joint_nodes] = joint_angles
        return q

    def positions_xy(self, robot: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
        """Node positions for (robot index (B,), node angles (B, N))."""
        _, x, y = self.frames(robot, q)
        return x, y

    def frames(self, robot: Tensor, q: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Headings and positions for (robot index (B,), node angles (B, N))."""
        return forward_kinematics_frames(
            q,
            self.link_lengths.index_select(0, robot),
            self.link_angles.index_select(0, robot),
            self.parents,
            self.levels,
            self.chain,
        )

    def positions(self, robot: Tensor, joint_angles: Tensor) -> Tensor:
        """(B, N, 2) node positions for joint angles (B, J)."""
        x, y = self.positions_xy(robot, self.node_angles(joint_angles))
        return torch.stack([x, y], dim=-1)


def forward_kinematics(tree: KinematicTree, joint_angles: Tensor) -> Tensor:
    """Positions of every node of ``tree`` for a batch of joint angles.

    Shapes:
        joint_angles: (B, J) radians, joints in pre-order (``tree.joint_nodes``).
        returns: (B, N, 2) metres; ``[:, tree.primary_end_effector]`` is the EE.
    """
    if joint_angles.shape[-1] != tree.n_joints:
        raise InputError(
            f"expected {tree.n_joints} joint angles per pose, got {joint_angles.shape[-1]}"
        )
    group = TreeGroup.from_trees([tree], dtype=joint_angles.dtype)
    robot = torch.zeros(joint_angles.shape[0], dtype=torch.long)
    return group.positions(robot, joint_angles)
