"""Tree message passing (paper §III-A), one batched op per depth level.

Hand-written because it is the project's own method: PyTorch Geometric's
``MessagePassing`` updates every node at once, while a tree pass must visit the levels
in order (root to leaves, or leaves to root) so that a message can travel the whole
tree in one pass.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from itertools import pairwise

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.config.models import AGGREGATIONS, DIRECTIONS, SCHEDULES, UPDATES
from robot_embed.config.spec import check_choice
from robot_embed.errors import InputError
from robot_embed.models.fused_pass import fused_pass, pass_plan

_MODULE_BY_MODULE: ContextVar[bool] = ContextVar("module_by_module", default=False)


@contextmanager
def module_by_module() -> Iterator[None]:
    """Run every pass module by module inside the block: the reference that the fused
    pass is tested against, and the baseline of ``benchmarks/bench_train.py``."""
    token = _MODULE_BY_MODULE.set(True)
    try:
        yield
    finally:
        _MODULE_BY_MODULE.reset(token)


def mlp(sizes: list[int], final_activation: bool = False) -> nn.Sequential:
    """Linear layers with SiLU between them (non-saturating: embeddings must not collapse)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or final_activation:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


def columns(linear: nn.Linear, x: Tensor) -> Tensor:
    """``linear(x)`` feature-major: (N, F) rows → (H, N) columns (the states' layout)."""
    return torch.addmm(linear.bias[:, None], linear.weight, x.t())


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

    Node states travel feature-major, (H, N) with the columns in level order
    (:meth:`TreeBatch.to_levels`): level ``d`` is a block of columns that reads the block
    above (or below) without touching the rest of the batch; along serial chains both
    directions are slices (:attr:`Level.chain`). With the MLP update and a sum or mean
    (or no) aggregation the pass is one autograd node (:mod:`~robot_embed.models.fused_pass`);
    the GRU and max variants go module by module.

    Shapes:
        h: (H, N) node states, columns in the level order of a :class:`TreeBatch` → the same.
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
        level, above = batch.flat.layout.levels[d], batch.flat.layout.levels[d - 1]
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

    @property
    def fused(self) -> bool:
        """Whether the pass runs as one autograd node (:func:`fused_pass`)."""
        return (
            self.update_kind == "mlp"
            and (self.direction == "down" or self.aggregation in ("sum", "mean"))
            and not _MODULE_BY_MODULE.get()
        )

    def forward(self, h: Tensor, batch: TreeBatch) -> Tensor:
        """One pass over feature-major node states (H, N) in level order."""
        layout = batch.flat.layout
        if self.fused:
            plan = pass_plan(layout, self.direction, self.aggregation == "mean")
            return fused_pass(h, plan, self.message, self.update)
        # Row-major inside (a transposed view, no copy): the module path's own layout.
        return torch.cat(self._by_level(list(h.t().split(layout.sizes)), batch)).t()

    def _by_level(self, levels: list[Tensor], batch: TreeBatch) -> list[Tensor]:
        """The pass module by module over one (K_d, H) tensor per level."""
        out = list(levels)
        if self.direction == "down":
            for d in range(1, len(out)):
                senders = batch.flat.layout.levels[d].parents_of(out[d - 1], 0)
                out[d] = self._update(out[d], self.message(senders))
            return out
        for d in range(len(out) - 1, 0, -1):
            m, above = self.message(out[d]), out[d - 1]
            if batch.flat.layout.levels[d].chain and self.child_gru is None:
                # One child each, on the first rows: any symmetric reduction is the identity.
                k = m.shape[0]
                out[d - 1] = torch.cat([self._update(above[:k], m), above[k:]])
            else:
                updated = self._update(above, self._aggregate(m, batch, d))
                out[d - 1] = torch.where(
                    batch.flat.layout.levels[d - 1].n_children > 0, updated, above
                )
        return out


class LoopExchange(nn.Module):
    r"""Messages along a closed chain's loop edges, both ways, after a round trip.

    The tree passes carry information along the spanning tree; the two ends of a loop
    closure (the bodies a ``connect`` or ``weld`` joins, the joints a coupling ties) are far
    apart in it but coincide in space. Each end receives from the other:
    :math:`h_a \leftarrow h_a + U([h_a, M(h_b)])`, summed over its loop edges. A tree has
    no loop edges: the step is the identity, so one model serves trees and closed chains.

    Shapes: h (H, N) node states in level order → the same.
    """

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.message = mlp([hidden, hidden, hidden])
        self.update = mlp([2 * hidden, hidden, hidden])

    def forward(self, h: Tensor, batch: TreeBatch) -> Tensor:
        edges = batch.flat.loop_edges
        if edges.numel() == 0:
            return h
        column = batch.flat.layout.position[edges]  # (E, 2) level-order columns
        senders = torch.cat([column[:, 1], column[:, 0]])
        receivers = torch.cat([column[:, 0], column[:, 1]])
        rows = h.t()
        messages = self.message(rows.index_select(0, senders))
        total = torch.zeros_like(rows).index_add(0, receivers, messages)
        touched = torch.zeros(rows.shape[0], dtype=torch.bool, device=h.device)
        touched[receivers] = True
        updated = rows + self.update(torch.cat([rows, total], -1))
        return torch.where(touched[:, None], updated, rows).t()


def schedule_steps(schedule: str, rounds: int) -> list[str]:
    """The directions of a schedule: ``down`` once, or ``down-up`` × ``rounds``."""
    check_choice("schedule", schedule, SCHEDULES)
    if schedule == "down":
        return ["down"]
    if rounds < 1:
        raise InputError(f"expected --rounds >= 1 (got {rounds})")
    return ["down", "up"] * rounds


class TreeSchedule(nn.Module):
    """A sequence of :class:`TreeMessagePassing` steps, each with its own weights; with
    ``loop_edges``, a :class:`LoopExchange` after each upward pass (each round trip), so a
    closed chain's graph is walked a fixed number of rounds with the tree order as the
    schedule inside each."""

    def __init__(
        self,
        hidden: int,
        schedule: str,
        rounds: int,
        aggregation: str,
        update: str = "mlp",
        loop_edges: bool = False,
    ) -> None:
        super().__init__()
        steps: list[nn.Module] = []
        for direction in schedule_steps(schedule, rounds):
            steps.append(TreeMessagePassing(hidden, direction, aggregation, update))
            if loop_edges and direction == "up":
                steps.append(LoopExchange(hidden))
        self.steps = nn.ModuleList(steps)

    def forward(self, h: Tensor, batch: TreeBatch) -> Tensor:
        for step in self.steps:
            h = step(h, batch)
        return h
