"""Trees laid out level by level: the schedule that FK and message passing both walk.

Nodes of one depth form a *level*; a level is ordered so that it reads its parents from
the level above with one gather, and along serial chains with none: when each node of
level ``d`` has its parent on row ``k`` of level ``d - 1`` and the rows are ``0..K-1``
(``chain``), the parents are a slice. One record per level (:class:`Level`) replaces
parallel per-level lists.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from itertools import accumulate
from typing import Any

import torch
from torch import Tensor

_EMPTY = torch.empty(0, dtype=torch.long)


@dataclass
class Level:
    """One depth of a :class:`LevelLayout`.

    Shapes (K nodes in this level):
        nodes: (K,) node indices, in level order; start: first node if ``nodes`` is a
            contiguous range (then a slice reads it), else -1;
        parent_row: (K,) row of each node's parent in the level above (empty at depth 0);
        chain: ``parent_row`` is ``arange(K)``: the parents are the first K rows above;
        n_children: (K, 1) children of each node in the level below;
        receivers: (R,) rows of the level above that have children here (sorted, unique);
        slot: (K,) each node's receiver in ``receivers``; rank: (K,) rank among siblings.
    """

    nodes: Tensor
    start: int
    parent_row: Tensor
    chain: bool
    n_children: Tensor
    receivers: Tensor
    slot: Tensor
    rank: Tensor

    @property
    def size(self) -> int:
        return int(self.nodes.shape[0])

    def to(self, device: torch.device | str) -> Level:
        return replace(
            self, **{f.name: getattr(self, f.name).to(device) for f in fields(self) if _is_t(f)}
        )

    @cached_property
    def siblings(self) -> Tensor:
        """(K, 1) the children of each node's parent, the node included."""
        return torch.bincount(self.slot)[self.slot][:, None]

    def take(self, values: Tensor, dim: int) -> Tensor:
        """Rows of this level from node-ordered ``values`` along ``dim``."""
        if self.start >= 0:
            return values.narrow(dim, self.start, self.size)
        return values.index_select(dim, self.nodes)

    def parents_of(self, above: Tensor, dim: int) -> Tensor:
        """Each node's parent row from the level above (``above`` in level order)."""
        if self.chain:
            return above.narrow(dim, 0, self.size)
        return above.index_select(dim, self.parent_row)


def _is_t(f: object) -> bool:
    return f.name not in ("start", "chain")  # type: ignore[attr-defined]


@dataclass
class LevelLayout:
    """Every level of a set of trees, and where each node sits in ``cat(levels)``.

    Shapes: position (N,); ``identity``: ``cat(levels)`` is already node order.
    ``memo`` keeps what users of the layout derive from it once per batch (message
    passing's hops).
    """

    levels: list[Level]
    position: Tensor
    identity: bool
    memo: dict[Any, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def depth(self) -> int:
        return len(self.levels)

    @property
    def sizes(self) -> list[int]:
        return [level.size for level in self.levels]

    @cached_property
    def starts(self) -> list[int]:
        """The first row of each level in ``cat(levels)``."""
        return [0, *accumulate(self.sizes)][:-1]

    @cached_property
    def order(self) -> Tensor:
        """(N,) the node at each row of ``cat(levels)``."""
        return torch.cat([_EMPTY] + [level.nodes for level in self.levels])

    def to(self, device: torch.device | str) -> LevelLayout:
        return LevelLayout(
            [level.to(device) for level in self.levels], self.position.to(device), self.identity
        )

    def in_level_order(self) -> LevelLayout:
        """The layout of the same trees with each node numbered by its row in
        ``cat(levels)``: every level a contiguous range and ``cat(levels)`` the node order,
        so that a composition in this numbering reads and writes each level as a slice (no
        gathers; :attr:`position` maps node to row). Built on the CPU, as every layout is,
        and moved to this one's device."""
        if self.identity:
            return self
        sizes = self.sizes
        depth = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
        parent = [torch.full((sizes[0],), -1, dtype=torch.long)]
        parent += [
            self.starts[d - 1] + lv.parent_row.cpu() for d, lv in enumerate(self.levels) if d
        ]
        layout = level_layout(torch.cat(parent), depth, torch.arange(int(depth.numel())))
        return layout.to(self.position.device)

    def to_nodes(self, per_level: list[Tensor], dim: int) -> Tensor:
        """Level-ordered tensors (one per level along ``dim``) → one tensor in node order."""
        out = torch.cat(per_level, dim)
        return out if self.identity else out.index_select(dim, self.position)


def level_layout(parent: Tensor, depth: Tensor, key: Tensor) -> LevelLayout:
    """The layout of nodes with ``parent`` (N,) (-1 at roots) and ``depth`` (N,), each level
    ordered by ``key`` (N,).

    ``key`` must order each level by its parents' rows in the level above (pre-order index
    within a tree does: the children of an earlier node of a level come first).
    """
    n = int(parent.shape[0])
    if n == 0:
        return LevelLayout([], _EMPTY, True)
    height = int(depth.max()) + 1
    order = torch.argsort(depth * (int(key.max()) + 1) + key)
    sizes = torch.bincount(depth, minlength=height).tolist()
    nodes_by_level = list(order.split(sizes))
    position = torch.empty(n, dtype=torch.long)
    position[order] = torch.arange(n)
    starts = [0, *torch.tensor(sizes).cumsum(0).tolist()]
    rows = [_EMPTY] + [
        position[parent[nodes_by_level[d]]] - starts[d - 1] for d in range(1, height)
    ]
    levels = []
    for d, nodes in enumerate(nodes_by_level):
        below = rows[d + 1] if d + 1 < height else _EMPTY
        size = len(nodes)
        count = torch.arange(size)
        chain = d > 0 and bool(torch.equal(rows[d], count))
        if chain:  # one child each, in its parent's row: every receiver is its own slot
            receivers, slot, rank = rows[d], rows[d], torch.zeros_like(rows[d])
        else:
            receivers, slot, counts = torch.unique_consecutive(
                rows[d], return_inverse=True, return_counts=True
            )
            rank = torch.arange(rows[d].shape[0]) - (torch.cumsum(counts, 0) - counts)[slot]
        first = int(nodes[0])
        levels.append(
            Level(
                nodes=nodes,
                start=first if bool(torch.equal(nodes, count + first)) else -1,
                parent_row=rows[d],
                chain=chain,
                n_children=torch.bincount(below, minlength=size)[:, None],
                receivers=receivers,
                slot=slot,
                rank=rank,
            )
        )
    return LevelLayout(levels, position, bool(torch.equal(order, torch.arange(n))))
