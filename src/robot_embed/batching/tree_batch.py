"""`TreeBatch`: B trees of mixed sizes and shapes flattened to N nodes.

Every structure of a dataset is flattened once into a :class:`StructureTable`; a batch of
samples gathers its structures' rows with a handful of vectorised ops (no Python loop
over samples or nodes). The table also precomputes, per depth level, what the upward
pass needs: the parents that receive messages and each child's slot among them.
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


@dataclass
class TreeBatch:
    """B trees, N nodes, batch-first and flat.

    Shapes:
        x: (N, F) node features; parent: (N,) global index, -1 at roots;
        graph: (N,) tree of each node; root: (B,) global index of each root;
        local: (N,) pre-order index inside its tree; depth: (N,);
        levels: node indices by depth, ``levels[0]`` are the roots;
        up_receivers[d]: (R_d,) parents of the nodes in ``levels[d]`` (sorted, unique);
        up_slot[d]: (|levels[d]|,) each node's receiver in ``up_receivers[d]``;
        up_rank[d]: (|levels[d]|,) each node's rank among its siblings;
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
        for key in ("levels", "up_receivers", "up_slot", "up_rank"):
            moved[key] = [t.to(device) for t in getattr(self, key)]
        return TreeBatch(**moved)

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
        order = torch.argsort(depth, stable=True)
        counts = torch.bincount(depth).tolist()
        levels = list(order.split(counts))
        up_receivers, up_slot, up_rank = [torch.empty(0, dtype=torch.long)], [], []
        up_slot.append(torch.empty(0, dtype=torch.long))
        up_rank.append(torch.empty(0, dtype=torch.long))
        for nodes in levels[1:]:
            receivers, slot, per_slot = torch.unique_consecutive(
                parent[nodes], return_inverse=True, return_counts=True
            )
            first = torch.cumsum(per_slot, 0) - per_slot
            up_receivers.append(receivers)
            up_slot.append(slot)
            up_rank.append(torch.arange(nodes.shape[0]) - first[slot])
        batch = TreeBatch(
            x=torch.empty(0),
            parent=parent,
            graph=graph,
            root=starts,
            local=local,
            depth=depth,
            levels=levels,
            up_receivers=up_receivers,
            up_slot=up_slot,
            up_rank=up_rank,
            is_end_effector=self.is_end_effector[source],
            link_length=self.link_length[source].to(dtype),
            link_angle=self.link_angle[source].to(dtype),
            joint_column=self.joint_column[source],
            structure=structure,
            primary_ee=starts + self.primary_ee[structure],
            max_nodes=self.max_nodes,
        )
        return batch.with_x(node_features(batch, target, joint_angles, dtype))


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
