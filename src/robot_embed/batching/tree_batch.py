"""`TreeBatch`: B trees of mixed sizes and shapes flattened to N nodes, with node features.

Every structure of a dataset is flattened once into a :class:`StructureTable` (a
:class:`~robot_embed.kinematics.table.RobotTable`); a batch of samples gathers its
structures' rows with a handful of vectorised ops (no Python loop over samples or nodes).
The batch lays its nodes out level by level for message passing
(:class:`~robot_embed.kinematics.levels.LevelLayout`): trees ordered by height, each level
ordered by its parents' rows in the level above, so a serial chain's level ``d`` sits
exactly on the first rows of level ``d - 1`` and passing messages along chains needs
slices, not gathers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from robot_embed.config.models import FEATURES
from robot_embed.config.spec import check_choice
from robot_embed.errors import InputError
from robot_embed.kinematics.loops import passive_nodes
from robot_embed.kinematics.table import FlatTrees, RobotTable
from robot_embed.robots.tree import JOINT_TYPES, KinematicTree


class _PermuteRows(torch.autograd.Function):
    """``x[index]`` for a permutation ``index``, whose gradient is ``grad[inverse]``:
    a gather both ways (autograd would scatter-add the gradient of a general gather)."""

    @staticmethod
    def forward(x: Tensor, index: Tensor, inverse: Tensor) -> Tensor:
        return x.index_select(0, index)

    @staticmethod
    def setup_context(
        ctx: torch.autograd.function.FunctionCtx, inputs: tuple, output: Tensor
    ) -> None:
        ctx.inverse_pair = inputs[1:]

    @staticmethod
    def backward(ctx: torch.autograd.function.FunctionCtx, grad: Tensor) -> tuple:
        index, inverse = ctx.inverse_pair
        return _PermuteRows.apply(grad, inverse, index), None, None


@dataclass
class TreeBatch:
    """B trees, N nodes, batch-first and flat: node features ``x`` (N, F) over the trees of
    ``flat`` (:class:`FlatTrees`: parents, levels, joints and geometry of every node).

    ``primary_ee`` (B,) is the global index of each tree's first EE; ``max_nodes`` the
    width of :meth:`to_padded` (the largest robot of the table).
    """

    x: Tensor
    flat: FlatTrees
    primary_ee: Tensor
    max_nodes: int

    def with_x(self, x: Tensor) -> TreeBatch:
        """The same trees with other node features."""
        return replace(self, x=x)

    def to(self, device: torch.device | str) -> TreeBatch:
        return TreeBatch(
            self.x.to(device), self.flat.to(device), self.primary_ee.to(device), self.max_nodes
        )

    def to_levels(self, h: Tensor) -> Tensor:
        """(N, ...) rows in node order → level order: level ``d`` is the block of rows
        ``layout.starts[d]`` onward (level 0, the roots, the first B rows)."""
        layout = self.flat.layout
        return _PermuteRows.apply(h, layout.order, layout.position)

    def from_levels(self, h: Tensor) -> Tensor:
        """The inverse of :meth:`to_levels`."""
        layout = self.flat.layout
        return _PermuteRows.apply(h, layout.position, layout.order)

    def merge_roots(self, roots: Tensor) -> Tensor:
        """(B, ...) rows of level 0 (level order) → (B, ...) in tree order."""
        layout = self.flat.layout
        flat = self.flat
        return _PermuteRows.apply(
            roots, layout.position[flat.root], flat.graph[layout.levels[0].nodes]
        )

    def to_padded(self, values: Tensor, width: int | None = None) -> Tensor:
        """(N, F) → (B, width, F), zeros where a tree has fewer nodes (width: max_nodes)."""
        flat = self.flat
        out = values.new_zeros((flat.num_graphs, width or self.max_nodes, values.shape[-1]))
        out[flat.graph, flat.local] = values
        return out

    def from_padded(self, padded: Tensor) -> Tensor:
        """(B, max_nodes, F) → (N, F)."""
        return padded[self.flat.graph, self.flat.local]

    def rows_in(self, trees: TreeBatch, tree: Tensor) -> Tensor:
        """(N,) each node's row among the nodes of ``trees``, where this batch's tree b is
        ``trees``' tree ``tree[b]`` (the same robot: poses of robots embedded once)."""
        flat = self.flat
        return trees.flat.root[tree][flat.graph] + flat.local


class StructureTable:
    """All structures flattened once; :meth:`batch` gathers a :class:`TreeBatch`.

    ``max_nodes`` (the largest robot) is the default width of :meth:`TreeBatch.to_padded`.
    """

    def __init__(self, trees: Sequence[KinematicTree]) -> None:
        passive = [passive_nodes(t) for t in trees]  # what the pose features leave out
        self.robots = RobotTable(
            trees, torch.from_numpy(np.concatenate(passive)) if passive else None
        )
        self.max_nodes = self.robots.max_nodes
        self.primary_ee = torch.as_tensor([t.primary_end_effector for t in trees])

    def __len__(self) -> int:
        return len(self.robots)

    def batch(
        self,
        structure: Tensor,
        target: str = "structure",
        joint_angles: Tensor | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> TreeBatch:
        """Gather the trees of ``structure`` (B,) with the node features of ``target``.

        ``target`` is ``structure`` ([link length, is_EE]), ``pose`` ([sin q, cos q]) or
        ``pose_raw`` ([q]); the pose targets need ``joint_angles`` (B, J).
        """
        check_choice("target", target, tuple(FEATURES))
        structure = structure.long()
        flat = self.robots.gather(structure)
        batch = TreeBatch(
            x=torch.empty(0),
            flat=flat,
            primary_ee=flat.root + self.primary_ee[structure],
            max_nodes=self.max_nodes,
        )
        return batch.with_x(node_features(batch, target, joint_angles, dtype))


def spatial_structure_features(flat: FlatTrees, dtype: torch.dtype) -> Tensor:
    """(N, 19) spatial structure features (``FEATURES["structure_spatial"]``): joint type
    one-hot, unit axis, the fixed offset (metres) and its rotation as its first two columns
    (a continuous 6-D representation), limits scaled to about [-1, 1] (revolute / π,
    continuous ±1, prismatic metres clamped to ±1), and the EE flag."""
    one_hot = torch.nn.functional.one_hot(flat.joint_type, len(JOINT_TYPES)).to(dtype)
    rotation6 = flat.origin_rotation[:, :, :2].transpose(1, 2).reshape(-1, 6)
    scale = torch.where(flat.rotates, torch.pi, 1.0).to(torch.float64)
    limits = torch.stack([flat.lower, flat.upper], -1) / scale[:, None]
    limits = torch.where(
        flat.wraps[:, None], torch.tensor([-1.0, 1.0], dtype=torch.float64), limits
    )
    parts = [one_hot, flat.axis, flat.origin_xyz, rotation6, limits.clamp(-1.0, 1.0)]
    return torch.cat([p.to(dtype) for p in parts] + [flat.is_end_effector.to(dtype)[:, None]], -1)


def spatial_pose_features(q: Tensor, rotates: Tensor, slides: Tensor) -> Tensor:
    """Node positions (N,) → (N, 3) spatial pose features (``FEATURES["pose_spatial"]``):
    a turning joint's sin and cos, a sliding one's stroke (0, 1, 0 where neither)."""
    turn = torch.where(rotates, q, torch.zeros_like(q))
    stroke = torch.where(slides, q, torch.zeros_like(q))
    return torch.stack([torch.sin(turn), torch.cos(turn), stroke], -1)


def node_features(
    batch: TreeBatch, target: str, joint_angles: Tensor | None, dtype: torch.dtype
) -> Tensor:
    """(N, F) features of ``target`` (a key of ``FEATURES``) for the trees of ``batch``."""
    flat = batch.flat
    if target == "structure":
        return torch.stack([flat.link_length.to(dtype), flat.is_end_effector.to(dtype)], -1)
    if target == "structure_spatial":
        return spatial_structure_features(flat, dtype)
    if joint_angles is None:
        raise InputError(f"target {target!r} needs joint angles")
    q = batch.flat.node_positions(joint_angles.to(dtype))
    if bool(flat.passive.any()):  # a closed chain's pose is its inputs: the loops set the rest
        q = torch.where(flat.passive, torch.zeros_like(q), q)
    if target == "pose":
        return torch.stack([torch.sin(q), torch.cos(q)], -1)
    if target == "pose_spatial":
        return spatial_pose_features(q, flat.rotates, flat.slides)
    return q[:, None]
