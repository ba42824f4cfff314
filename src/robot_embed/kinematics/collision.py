"""Self-collision of planar trees: links as capsules, checked between non-adjacent links.

Link ``i`` (for each non-root node ``i``) is the segment from its parent's position to its
own, swept by a disc of radius ``r``. Two links collide when their segments come closer
than ``2r``. Links that share a node (parent-child or siblings) are adjacent and never
checked, as in PyBullet's default self-collision filter.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def nonadjacent_link_pairs(parents: np.ndarray) -> np.ndarray:
    """(P, 2) node indices of link pairs that share no node."""
    n = parents.shape[0]
    pairs = [
        (i, j)
        for i in range(1, n)
        for j in range(i + 1, n)
        if parents[i] != parents[j] and parents[j] != i and parents[i] != j
    ]
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def _cross(ax: Tensor, ay: Tensor, bx: Tensor, by: Tensor) -> Tensor:
    return ax * by - ay * bx


def _point_segment_distance(
    px: Tensor, py: Tensor, ax: Tensor, ay: Tensor, bx: Tensor, by: Tensor
) -> Tensor:
    dx, dy = bx - ax, by - ay
    length2 = (dx * dx + dy * dy).clamp(min=1e-30)
    t = (((px - ax) * dx + (py - ay) * dy) / length2).clamp(0.0, 1.0)
    return torch.hypot(px - (ax + t * dx), py - (ay + t * dy))


def segment_distance(a0: Tensor, a1: Tensor, b0: Tensor, b1: Tensor) -> Tensor:
    """Distance between 2-D segments ``a0a1`` and ``b0b1``.

    Shapes: each (..., 2); returns (...,).
    """
    ax0, ay0, ax1, ay1 = a0[..., 0], a0[..., 1], a1[..., 0], a1[..., 1]
    bx0, by0, bx1, by1 = b0[..., 0], b0[..., 1], b1[..., 0], b1[..., 1]
    o1 = _cross(ax1 - ax0, ay1 - ay0, bx0 - ax0, by0 - ay0)
    o2 = _cross(ax1 - ax0, ay1 - ay0, bx1 - ax0, by1 - ay0)
    o3 = _cross(bx1 - bx0, by1 - by0, ax0 - bx0, ay0 - by0)
    o4 = _cross(bx1 - bx0, by1 - by0, ax1 - bx0, ay1 - by0)
    crossing = (o1 * o2 < 0) & (o3 * o4 < 0)
    distance = torch.minimum(
        torch.minimum(
            _point_segment_distance(ax0, ay0, bx0, by0, bx1, by1),
            _point_segment_distance(ax1, ay1, bx0, by0, bx1, by1),
        ),
        torch.minimum(
            _point_segment_distance(bx0, by0, ax0, ay0, ax1, ay1),
            _point_segment_distance(bx1, by1, ax0, ay0, ax1, ay1),
        ),
    )
    return torch.where(crossing, torch.zeros_like(distance), distance)


def min_link_distance(positions: Tensor, parents: np.ndarray) -> Tensor:
    """Smallest distance between non-adjacent link segments (inf if there are none).

    Shapes: positions (B, N, 2) → (B,).
    """
    pairs = nonadjacent_link_pairs(parents)
    if pairs.shape[0] == 0:
        return positions.new_full(positions.shape[:1], float("inf"))
    first, second = torch.tensor(pairs[:, 0]), torch.tensor(pairs[:, 1])
    par = torch.tensor(parents)
    distance = segment_distance(
        positions[:, par[first]],
        positions[:, first],
        positions[:, par[second]],
        positions[:, second],
    )  # (B, P)
    return distance.min(dim=-1).values


def self_collides(positions: Tensor, parents: np.ndarray, radius: float) -> Tensor:
    """(B,) bool: some pair of non-adjacent capsules of ``radius`` overlaps."""
    return min_link_distance(positions, parents) < 2.0 * radius
