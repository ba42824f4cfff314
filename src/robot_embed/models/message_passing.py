"""Tree message passing (paper §III-A), one batched op per depth level.

Hand-written because it is the project's own method: PyTorch Geometric's
``MessagePassing`` updates every node at once, while a tree pass must visit the levels
in order (root to leaves, or leaves to root) so that a message can travel the whole
tree in one pass.
"""

from __future__ import annotations

from itertools import pairwise

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.configs import AGGREGATIONS, DIRECTIONS, SCHEDULES, UPDATES, check_choice
from robot_embed.errors import InputError


def mlp(sizes: list[int], final_activation: bool = False) -> nn.Sequential:
    """Linear layers with SiLU between them (non-saturating: embeddings must not collapse)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or final_activation:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class TreeMessagePassing(nn.Module):
    r"""One pass of messages over every tree of a batch, in one direction.

    For a receiver r and its senders S (paper equations (1)–(3)):

    .. math::
        m_s = M_{dir}(h_s, e_{sr}), \qquad
        m = A_{dir}(\{m_s : s \in S\}), \qquad
        h_r \leftarrow U_{dir}(h_r, m)

    Edge features are folded into the child's node features, so ``M`` reads ``h_s``.

    - ``down``: levels 1..D in order; each node receives from its parent, so ``A`` is the
      identity. A message from the root reaches every leaf in one pass.
    - ``up``: levels D..1 in order; each parent receives from its children, reduced by
      ``sum``, ``mean``, ``max`` (scatter-reduce) or ``gru`` (a GRU over the children in
      sibling order).

    ``U`` is a residual MLP on ``[h_r, m]`` (``update="mlp"``) or a GRU cell.

    Node states travel split by level (:meth:`TreeBatch.split_levels`), so that a level
    reads the one above (or below) without touching the rest of the batch; along serial
    chains both directions are slices (:attr:`TreeBatch.level_chain`).

    Shapes:
        levels: one (K_d, H) tensor per depth level of a :class:`TreeBatch` → the same.
    """

    def __init__(
        self, hidden: int, direction: str, aggregation: str = "mean", update: str = "mlp"
    ) -> None:
        super().__init__()
        check_choice("direction", direction, DIRECTIONS)
        check_choice("aggregation", aggregation, AGGREGATIONS)
        check_choice("update", update, UPDATES)
        self.direction, self.aggregation, self.update_kind = direction, aggregation, update
        self.message = mlp([hidden, hidden, hidden])
        self.update = (
            mlp([2 * hidden, hidden, hidden]) if update == "mlp" else nn.GRUCell(hidden, hidden)
        )
        self.child_gru = (
            nn.GRU(hidden, hidden, batch_first=True)
            if direction == "up" and aggregation == "gru"
            else None
        )

    def extra_repr(self) -> str:
        return f"direction={self.direction}, aggregation={self.aggregation}"

    def _update(self, h: Tensor, m: Tensor) -> Tensor:
        if self.update_kind == "mlp":
            return h + self.update(torch.cat([h, m], dim=-1))
        return self.update(m, h)

    def _aggregate(self, messages: Tensor, batch: TreeBatch, d: int) -> Tensor:
        """Reduce the (K_d, H) messages of level ``d`` into (K_{d-1}, H), zero where a
        node of level ``d - 1`` has no children."""
        level, above = batch.levels[d], batch.levels[d - 1]
        empty = messages.new_zeros((above.size, messages.shape[-1]))
        if self.child_gru is not None:
            receivers, slot, rank = level.receivers, level.slot, level.rank
            sequence = messages.new_zeros(
                (receivers.shape[0], int(rank.max()) + 1, messages.shape[-1])
            )
            sequence[slot, rank] = messages
            outputs, _ = self.child_gru(sequence)  # (R, width, H)
            last = torch.bincount(slot, minlength=receivers.shape[0]) - 1
            return empty.index_copy(0, receivers, outputs[torch.arange(receivers.shape[0]), last])
        rows = level.parent_row
        if self.aggregation == "max":
            index = rows[:, None].expand_as(messages)
            return empty.scatter_reduce(0, index, messages, reduce="amax", include_self=False)
        total = empty.index_add(0, rows, messages)
        if self.aggregation == "sum":
            return total
        return total / above.n_children.clamp(min=1)

    def forward(self, levels: list[Tensor], batch: TreeBatch) -> list[Tensor]:
        """One pass over node states split by level (:meth:`TreeBatch.split_levels`)."""
        out = list(levels)
        if self.direction == "down":
            for d in range(1, len(out)):
                senders = batch.levels[d].parents_of(out[d - 1], 0)
                out[d] = self._update(out[d], self.message(senders))
            return out
        for d in range(len(out) - 1, 0, -1):
            m, above = self.message(out[d]), out[d - 1]
            if batch.levels[d].chain and self.child_gru is None:
                # One child each, on the first rows: any symmetric reduction is the identity.
                k = m.shape[0]
                out[d - 1] = torch.cat([self._update(above[:k], m), above[k:]])
            else:
                updated = self._update(above, self._aggregate(m, batch, d))
                out[d - 1] = torch.where(batch.levels[d - 1].n_children > 0, updated, above)
        return out


def schedule_steps(schedule: str, rounds: int) -> list[str]:
    """The directions of a schedule: ``down`` once, or ``down-up`` × ``rounds``."""
    check_choice("schedule", schedule, SCHEDULES)
    if schedule == "down":
        return ["down"]
    if rounds < 1:
        raise InputError(f"expected --rounds >= 1 (got {rounds})")
    return ["down", "up"] * rounds


class TreeSchedule(nn.Module):
    """A sequence of :class:`TreeMessagePassing` steps, each with its own weights."""

    def __init__(
        self, hidden: int, schedule: str, rounds: int, aggregation: str, update: str = "mlp"
    ) -> None:
        super().__init__()
        self.steps = nn.ModuleList(
            TreeMessagePassing(hidden, direction, aggregation, update)
            for direction in schedule_steps(schedule, rounds)
        )

    def forward(self, levels: list[Tensor], batch: TreeBatch) -> list[Tensor]:
        for step in self.steps:
            levels = step(levels, batch)
        return levels
