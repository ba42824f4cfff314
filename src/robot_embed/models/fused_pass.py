"""One tree pass with MLP message and update as a single autograd node (the training path).

Written by hand because the pass is the project's own and, at the paper's width (8), its
cost is the number of kernels and the bytes they move, not their arithmetic. Module by
module, autograd records ~10 nodes per level and replays ~25 kernels per level backward;
every ``Linear`` adds its bias across rows 8 wide, PyTorch's slowest case on the CPU; and
the per-level ``cat`` / ``where`` copy whole levels. Here states are *feature-major*,
(H, N) with the nodes' columns in level order: a level is a block of columns, a bias runs
along them, and outputs are written in place into their block. The result equals the
module-by-module pass of :class:`~robot_embed.models.message_passing.TreeMessagePassing`
up to float rounding (tests compare both, states and weight gradients, and gradcheck
this backward).

The pass, per receiver ``r`` with senders ``S`` (``m`` summed, or averaged, over the
senders; one sender each going down, and along chains going up):

    a1 = W1 h_s + b1,  m = W2 silu(a1) + b2,  a3 = U1h h_r + U1m m + c1,
    h_r ← h_r + U2 silu(a3) + c2
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from robot_embed.kinematics.levels import LevelLayout

_silu = torch._C._nn.silu
_silu_backward_into = torch.ops.aten.silu_backward.grad_input

#: Columns: a (start, size) range, read by a slice, or column indices.
Columns = tuple[int, int] | Tensor


@dataclass(frozen=True)
class Hop:
    """Messages across one pair of levels.

    ``edges`` are the child columns (a range: one level); ``senders`` and ``receivers``
    their parents' and the receivers' columns. Going up from a level that is not a chain,
    ``slot`` (K,) is each edge's row among the receivers and ``share`` (K,) 1 / siblings
    (mean) or 1 (sum).
    """

    edges: tuple[int, int]
    senders: Columns
    receivers: Columns
    slot: Tensor | None = None
    share: Tensor | None = None

    @property
    def count(self) -> int:
        """How many receivers (the hop's first columns in the per-edge buffers)."""
        r = self.receivers
        return r[1] if isinstance(r, tuple) else int(r.shape[0])


@dataclass(frozen=True)
class PassPlan:
    """The hops of one pass in the order it takes them (levels 1..D, reversed going
    ``upward``); ``first`` is the first column past level 0: the edges' columns run from
    there to the end, one level of ``sizes`` per hop."""

    hops: list[Hop]
    first: int
    sizes: list[int]
    upward: bool

    def blocks(self, x: Tensor) -> list[Tensor]:
        """Each hop's block of the per-edge buffer ``x`` (H, E), in hop order."""
        views = list(x.split(self.sizes, 1))
        return views[::-1] if self.upward else views


def pass_plan(layout: LevelLayout, direction: str, mean: bool) -> PassPlan:
    """The plan of a pass over ``layout``: levels 1..D (down) or D..1 (up); derived once
    per layout and kept in its memo."""
    key = ("pass", direction, mean)
    if key not in layout.memo:
        layout.memo[key] = _plan(layout, direction, mean)
    return layout.memo[key]


def _plan(layout: LevelLayout, direction: str, mean: bool) -> PassPlan:
    starts, levels = layout.starts, layout.levels
    hops: list[Hop] = []
    for d, level in enumerate(levels[1:], start=1):
        above, here = starts[d - 1], (starts[d], level.size)
        if direction == "down":
            parents = (above, level.size) if level.chain else level.parent_row + above
            hops.append(Hop(here, parents, here))
        elif level.chain:  # one child each, on the first rows above: the identity
            hops.append(Hop(here, here, (above, level.size)))
        else:
            share = 1.0 / level.siblings[:, 0] if mean else torch.ones_like(level.slot)
            hops.append(Hop(here, here, level.receivers + above, level.slot, share.float()))
    first = starts[1] if len(starts) > 1 else sum(layout.sizes)
    upward = direction == "up"
    return PassPlan(hops[::-1] if upward else hops, first, layout.sizes[1:], upward)


def _cols(x: Tensor, columns: Columns) -> Tensor:
    if isinstance(columns, tuple):
        return x.narrow(1, *columns)
    return x.index_select(1, columns)


class FusedTreePass(torch.autograd.Function):
    """``apply(hT, plan, W1, b1, W2, b2, U1, c1, U2, c2)``: (H, N) → (H, N), feature-major.

    What backward needs is kept per edge, (H, E) for the E child columns (all but level
    0): a hop's block of columns holds its ``a1`` and ``silu(a1)`` and, in its first R
    columns (one per receiver; zero beyond), ``m``, ``a3`` and ``silu(a3)``. No other
    full-width temporary is made (on this 2-core machine one costs as much as a level):
    the weight gradients that need receivers' or senders' states add up hop by hop, the
    others are one product over the edge buffers.
    """

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        ht: Tensor,
        plan: PassPlan,
        w1: Tensor,
        b1: Tensor,
        w2: Tensor,
        b2: Tensor,
        u1: Tensor,
        c1: Tensor,
        u2: Tensor,
        c2: Tensor,
    ) -> Tensor:
        width, first = ht.shape[0], plan.first
        u1h, u1m = u1[:, :width], u1[:, width:]
        b1, b2, c1, c2 = b1[:, None], b2[:, None], c1[:, None], c2[:, None]
        out = ht.clone()
        size = (width, ht.shape[1] - first)
        a1s, g1s, ms, a3s, g3s = (ht.new_empty(size) for _ in range(5))
        for hop, a1, g1, m, a3, g3 in zip(
            plan.hops, *(plan.blocks(x) for x in (a1s, g1s, ms, a3s, g3s)), strict=True
        ):
            torch.addmm(b1, w1, _cols(out, hop.senders), out=a1)
            _silu(a1, out=g1)
            h_r = _cols(ht, hop.receivers)
            if hop.slot is None:
                torch.addmm(b2, w2, g1, out=m)
            else:
                assert hop.share is not None
                m.zero_()  # beyond the receivers too: backward reads it
                raw = torch.addmm(b2, w2, g1) * hop.share.to(ht.dtype)
                m, a3, g3 = (
                    m[:, : hop.count].index_add_(1, hop.slot, raw),
                    a3[:, : hop.count],
                    g3[:, : hop.count],
                )
            torch.addmm(c1, u1h, h_r, out=a3).addmm_(u1m, m)
            _silu(a3, out=g3)
            if isinstance(hop.receivers, tuple):
                torch.addmm(h_r, u2, g3, out=out.narrow(1, *hop.receivers)).add_(c2)
            else:
                out.index_copy_(1, hop.receivers, torch.addmm(h_r, u2, g3).add_(c2))
        ctx.plan = plan
        ctx.save_for_backward(ht, out, a1s, g1s, ms, a3s, g3s, w1, w2, u1, u2)
        return out

    @staticmethod
    def backward(ctx: torch.autograd.function.FunctionCtx, grad: Tensor) -> tuple:
        ht, out, a1s, g1s, ms, a3s, g3s, w1, w2, u1, u2 = ctx.saved_tensors
        plan: PassPlan = ctx.plan
        width = ht.shape[0]
        u1h, u1m = u1[:, :width], u1[:, width:]
        # d out, completed level by level as the recursion unwinds; it becomes d h in place
        # (a receiver's columns are read once, before they take its own term).
        g = grad.clone(memory_format=torch.contiguous_format)
        da1s, dms, da3s = (torch.empty_like(a1s) for _ in range(3))
        dw1, du1h, du2 = (torch.zeros_like(w) for w in (w1, u1h, u2))
        dc2 = g.new_zeros(width)
        ones = g.new_ones(max(plan.sizes, default=0))
        views = (a1s, g1s, a3s, g3s, da1s, dms, da3s)
        for hop, a1, _, a3, g3, da1, dm, da3 in reversed(
            list(zip(plan.hops, *(plan.blocks(x) for x in views), strict=True))
        ):
            if hop.slot is not None:
                da3[:, hop.count :].zero_()  # beyond the receivers: read by the products below
                a3, g3, da3, dm_r = (x[:, : hop.count] for x in (a3, g3, da3, dm))
            else:
                dm_r = dm
            g_r = _cols(g, hop.receivers)
            du2.addmm_(g_r, g3.t())
            dc2.addmv_(g_r, ones[: g_r.shape[1]])
            _silu_backward_into(u2.t() @ g_r, a3, grad_input=da3)
            du1h.addmm_(da3, _cols(ht, hop.receivers).t())
            torch.mm(u1m.t(), da3, out=dm_r)
            if isinstance(hop.receivers, tuple):
                g_r.addmm_(u1h.t(), da3)
            else:
                assert hop.share is not None and hop.slot is not None
                g.index_add_(1, hop.receivers, u1h.t() @ da3)
                dm.copy_(dm_r.index_select(1, hop.slot) * hop.share.to(ht.dtype))
            _silu_backward_into(w2.t() @ dm, a1, grad_input=da1)
            dw1.addmm_(da1, _cols(out, hop.senders).t())
            if isinstance(hop.senders, tuple):
                g.narrow(1, *hop.senders).addmm_(w1.t(), da1)
            else:
                g.index_add_(1, hop.senders, w1.t() @ da1)
        return (
            g,
            None,
            dw1,
            da1s.sum(1),
            dms @ g1s.t(),
            dms.sum(1),
            torch.cat([du1h, da3s @ ms.t()], 1),
            da3s.sum(1),
            du2,
            dc2,
        )


def fused_pass(
    ht: Tensor, plan: PassPlan, message: torch.nn.Sequential, update: torch.nn.Sequential
) -> Tensor:
    """The pass of ``plan`` (:func:`pass_plan`) over feature-major states (H, N), with
    the ``message`` and ``update`` MLPs of :func:`~robot_embed.models.message_passing.mlp`."""
    m1, m2, u1, u2 = message[0], message[2], update[0], update[2]
    return FusedTreePass.apply(
        ht.contiguous(),
        plan,
        m1.weight,
        m1.bias,
        m2.weight,
        m2.bias,
        u1.weight,
        u1.bias,
        u2.weight,
        u2.bias,
    )
