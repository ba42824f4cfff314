"""`TreeBatch`: B trees of mixed sizes and shapes flattened to N nodes.

Every structure of a dataset is flattened once into a :class:`StructureTable`; a batch of
samples gathers its structures' rows with a handful of vectorised ops (no Python loop
over samples or nodes). The batch also lays its nodes out level by level for message
passing: trees ordered by height, each level ordered by its parents' rows in the level
above. A serial chain's level ``d`` then sits exactly on the first rows of level ``d - 1``,
so passing messages along chains needs slices, not gathers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from robot_embed.errors import InputError
from robot_embed.robots.tree import KinematicTree

#: Node features of each target, in column order.
FEATURES = {
    "structure": ("link_length", "is_end_effector"),
    "pose": ("sin_angle", "cos_angle"),
    "pose_raw": ("angle",),
}


_LEVEL_LISTS = ("levels", "level_parent", "level_children", "up_receivers", "up_slot", "up_rank")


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
    """B trees, N nodes, batch-first and flat.

    Shapes:
        x: (N, F) node features; parent: (N,) global index, -1 at roots;
        graph: (N,) tree of each node; root: (B,) global index of each root;
        local: (N,) pre-order index inside its tree; depth: (N,);
        levels: node indices by depth, ``levels[0]`` the roots; level ``d`` in *level
            order*: trees by descending height, then by the parent's row in level ``d - 1``,
            then sibling order;
        position: (N,) row of each node in ``torch.cat(levels)``;
        level_parent[d]: (K_d,) row in level ``d - 1`` of each node's parent;
        level_chain[d]: whether ``level_parent[d]`` is ``arange(K_d)`` (chains: always);
        level_children[d]: (K_d, 1) number of children of each node of level ``d``;
        up_receivers[d]: (R_d,) rows of level ``d - 1`` with children (sorted, unique);
        up_slot[d]: (K_d,) each node's receiver in ``up_receivers[d]``;
        up_rank[d]: (K_d,) each node's rank among its siblings;
        is_end_effector, link_length, link_angle: (N,); joint_column: (N,), -1 at leaves;
        structure: (B,) structure index of each tree;
        primary_ee: (B,) global index of each tree's primary end effector.
    """

    x: Tensor
    parent: Tensor
    graph: Tensor
    root: Tensor
    local: Tensor
    depth: Tensor
    levels: list[Tensor]
    position: Tensor
    level_parent: list[Tensor]
    level_chain: list[bool]
    level_children: list[Tensor]
    up_receivers: list[Tensor]
    up_slot: list[Tensor]
    up_rank: list[Tensor]
    is_end_effector: Tensor
    link_length: Tensor
    link_angle: Tensor
    joint_column: Tensor
    structure: Tensor
    primary_ee: Tensor
    max_nodes: int

    @property
    def num_graphs(self) -> int:
        return int(self.root.shape[0])

    @property
    def num_nodes(self) -> int:
        return int(self.parent.shape[0])

    def with_x(self, x: Tensor) -> TreeBatch:
        """The same trees with other node features."""
        return replace(self, x=x)

    def to(self, device: torch.device | str) -> TreeBatch:
        moved = {
            key: (value.to(device) if isinstance(value, Tensor) else value)
            for key, value in self.__dict__.items()
        }
        for key in _LEVEL_LISTS:
            moved[key] = [t.to(device) for t in getattr(self, key)]
        return TreeBatch(**moved)

    @property
    def level_sizes(self) -> list[int]:
        return [int(nodes.shape[0]) for nodes in self.levels]

    def split_levels(self, h: Tensor) -> list[Tensor]:
        """(N, ...) rows in node order → one (K_d, ...) tensor per level, in level order."""
        order = torch.cat(self.levels)
        return list(_PermuteRows.apply(h, order, self.position).split(self.level_sizes))

    def merge_levels(self, levels: list[Tensor]) -> Tensor:
        """The inverse of :meth:`split_levels`."""
        return _PermuteRows.apply(torch.cat(levels), self.position, torch.cat(self.levels))

    def merge_roots(self, roots: Tensor) -> Tensor:
        """(B, ...) rows of level 0 (level order) → (B, ...) in tree order."""
        return _PermuteRows.apply(roots, self.position[self.root], self.graph[self.levels[0]])

    def to_padded(self, values: Tensor, width: int | None = None) -> Tensor:
        """(N, F) → (B, width, F), zeros where a tree has fewer nodes (width: max_nodes)."""
        out = values.new_zeros((self.num_graphs, width or self.max_nodes, values.shape[-1]))
        out[self.graph, self.local] = values
        return out

    def from_padded(self, padded: Tensor) -> Tensor:
        """(B, max_nodes, F) → (N, F)."""
        return padded[self.graph, self.local]

    def node_angles(self, joint_angles: Tensor) -> Tensor:
        """Joint angles (B, J) → per-node angles (N,), 0 at the leaves."""
        column = self.joint_column.clamp(min=0)
        angles = joint_angles[self.graph, column]
        return torch.where(self.joint_column >= 0, angles, torch.zeros_like(angles))

    def joint_angles(self, node_angles: Tensor, width: int) -> Tensor:
        """Per-node angles (N,) → joint angles (B, width), zero-padded."""
        out = node_angles.new_zeros((self.num_graphs, width))
        joints = self.joint_column >= 0
        out[self.graph[joints], self.joint_column[joints]] = node_angles[joints]
        return out


class StructureTable:
    """All structures flattened once; :meth:`batch` gathers a :class:`TreeBatch`.

    ``max_nodes`` (the largest robot) is the default width of :meth:`TreeBatch.to_padded`.
    """

    def __init__(self, trees: Sequence[KinematicTree]) -> None:
        if not trees:
            raise InputError("expected at least one robot")
        sizes = np.asarray([t.n_nodes for t in trees], dtype=np.int64)
        self.max_nodes = int(sizes.max())
        self.n_nodes = torch.from_numpy(sizes)
        self.offset = torch.from_numpy(np.concatenate([[0], np.cumsum(sizes)[:-1]]))
        self.parent = torch.from_numpy(np.concatenate([t.parents for t in trees]))
        self.depth = torch.from_numpy(np.concatenate([t.depth for t in trees]))
        self.is_end_effector = torch.from_numpy(np.concatenate([t.is_end_effector for t in trees]))
        self.link_length = torch.from_numpy(np.concatenate([t.link_lengths for t in trees]))
        self.link_angle = torch.from_numpy(np.concatenate([t.link_angles for t in trees]))
        columns = []
        for t in trees:
            column = np.full(t.n_nodes, -1, dtype=np.int64)
            column[t.joint_nodes] = np.arange(t.n_joints)
            columns.append(column)
        self.joint_column = torch.from_numpy(np.concatenate(columns))
        self.n_joints = torch.as_tensor([t.n_joints for t in trees])
        self.primary_ee = torch.as_tensor([t.primary_end_effector for t in trees])
        self.height = torch.as_tensor([int(t.depth.max()) for t in trees])

    def __len__(self) -> int:
        return int(self.n_nodes.shape[0])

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
        if target not in FEATURES:
            raise InputError(f"unknown target {target!r}; expected one of {', '.join(FEATURES)}")
        structure = structure.long()
        sizes = self.n_nodes[structure]
        total = int(sizes.sum())
        starts = torch.cumsum(sizes, 0) - sizes  # (B,) first node of each tree in the batch
        graph = torch.repeat_interleave(torch.arange(structure.shape[0]), sizes, output_size=total)
        local = torch.arange(total) - starts[graph]
        source = self.offset[structure][graph] + local  # rows of the table
        local_parent = self.parent[source]
        parent = torch.where(local_parent >= 0, local_parent + starts[graph], local_parent)
        depth = self.depth[source]
        layout = _level_layout(parent, depth, graph, local, self.height[structure])
        batch = TreeBatch(
            x=torch.empty(0),
            parent=parent,
            graph=graph,
            root=starts,
            local=local,
            depth=depth,
            **layout,
            is_end_effector=self.is_end_effector[source],
            link_length=self.link_length[source].to(dtype),
            link_angle=self.link_angle[source].to(dtype),
            joint_column=self.joint_column[source],
            structure=structure,
            primary_ee=starts + self.primary_ee[structure],
            max_nodes=self.max_nodes,
        )
        return batch.with_x(node_features(batch, target, joint_angles, dtype))


def _level_layout(
    parent: Tensor, depth: Tensor, graph: Tensor, local: Tensor, height: Tensor
) -> dict:
    """The level-order fields of a :class:`TreeBatch` (see its docstring).

    One sort by (depth, tree rank by height, pre-order index) gives every level in order:
    in pre-order, the children of an earlier node of a level come before those of a later
    one, so each level is already sorted by its parents' rows in the level above.
    """
    n, trees, empty = parent.shape[0], height.shape[0], torch.empty(0, dtype=torch.long)
    rank = torch.empty(trees, dtype=torch.long)
    rank[torch.argsort(height, descending=True, stable=True)] = torch.arange(trees)
    width = int(local.max()) + 1 if n else 1
    order = torch.argsort((depth * trees + rank[graph]) * width + local)
    sizes = torch.bincount(depth).tolist()
    levels = list(order.split(sizes))
    position = torch.empty(n, dtype=torch.long)
    position[order] = torch.arange(n)
    starts = [0, *torch.tensor(sizes).cumsum(0).tolist()]
    level_parent, up_receivers, up_slot, up_rank = [empty], [empty], [empty], [empty]
    for d in range(1, len(levels)):
        rows = position[parent[levels[d]]] - starts[d - 1]
        receivers, slot, per_slot = torch.unique_consecutive(
            rows, return_inverse=True, return_counts=True
        )
        level_parent.append(rows)
        up_receivers.append(receivers)
        up_slot.append(slot)
        up_rank.append(torch.arange(rows.shape[0]) - (torch.cumsum(per_slot, 0) - per_slot)[slot])
    level_children = [
        torch.bincount(rows, minlength=above.shape[0])[:, None]
        for above, rows in zip(levels, [*level_parent[1:], empty], strict=True)
    ]
    return {
        "levels": levels,
        "position": position,
        "level_parent": level_parent,
        "level_chain": [
            bool(torch.equal(rows, torch.arange(rows.shape[0]))) for rows in level_parent
        ],
        "level_children": level_children,
        "up_receivers": up_receivers,
        "up_slot": up_slot,
        "up_rank": up_rank,
    }


def node_features(
    batch: TreeBatch, target: str, joint_angles: Tensor | None, dtype: torch.dtype
) -> Tensor:
    """(N, F) features of ``target`` for the trees of ``batch``."""
    if target == "structure":
        return torch.stack([batch.link_length.to(dtype), batch.is_end_effector.to(dtype)], -1)
    if joint_angles is None:
        raise InputError(f"target {target!r} needs joint angles")
    q = batch.node_angles(joint_angles.to(dtype))
    if target == "pose":
        return torch.stack([torch.sin(q), torch.cos(q)], -1)
    return q[:, None]
