"""Self-collision of kinematic trees: links as 3-D capsules, checked between non-adjacent links.

Link ``i`` (for each node ``i`` whose incoming offset is a link,
:attr:`~robot_embed.robots.tree.KinematicTree.has_link`: not zero, not the offset to a
floating platform) is the segment from its
parent's position to its own (the root's from the base origin), swept by a ball of radius
``r``. Two links collide when their segments come closer than ``2r``. Links that share a
node are adjacent and never checked, as in PyBullet's default self-collision filter; a
node reached through zero-length offsets (coincident joint frames, as in spherical wrists)
counts as the node it coincides with, so links meeting there are adjacent too. Planar trees
are the special case z = 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from robot_embed.robots.tree import KinematicTree

#: Random poses per robot that decide which pairs are "always in collision".
_ALWAYS_SAMPLES = 64


@dataclass
class CollisionPairs:
    """The link pairs to check for robots of one topology (their zero-length offsets may
    differ, so each robot has its own subset).

    Each link runs from its parent's position (the base origin for the root) to its own.
    Shapes: first_start, first_end, second_start, second_end (P,): rows of
    ``[base origin, node positions...]`` that each pair's two links run between;
    valid (R, P) bool: the pair is two non-adjacent links of robot r;
    always (R,) the fraction of robot r's pairs dropped as "always in collision".
    """

    first_start: Tensor
    first_end: Tensor
    second_start: Tensor
    second_end: Tensor
    valid: Tensor
    always: Tensor

    @classmethod
    def from_trees(cls, trees: Sequence[KinematicTree], radius: float = 0.0) -> CollisionPairs:
        """The pairs of robots of one topology; with ``radius`` > 0, pairs that collide in at
        least 95% of random poses are dropped, as MoveIt's setup assistant disables pairs
        "always in collision" (decorative links of real robots touching their neighbours,
        like the A1's shoulder rotors; a flange folded back onto its own arm)."""
        pairs = cls._structural(trees)
        if radius <= 0 or pairs.valid.shape[1] == 0:
            return pairs
        from robot_embed.kinematics.loops import random_assembled
        from robot_embed.kinematics.table import TreeGroup

        group = TreeGroup.from_trees(trees)
        robot = torch.arange(len(trees)).repeat_interleave(_ALWAYS_SAMPLES)
        # a closed chain's assembled poses: the links its loops join always touch
        q, _ = random_assembled(group, robot, torch.Generator().manual_seed(0))
        distance = pairs.distances(group.positions(robot, q)).T  # (B, P)
        touching = (distance < 2 * radius).view(len(trees), _ALWAYS_SAMPLES, -1).double().mean(1)
        dropped = pairs.valid & (touching >= 0.95)
        pairs.always = dropped.sum(1) / pairs.valid.sum(1).clamp(min=1)
        pairs.valid &= ~dropped
        return pairs

    def distances(self, positions: Tensor, pairs: Tensor | None = None) -> Tensor:
        """(P, B) distances between the pairs' segments (or those of ``pairs`` (P',)) for
        node positions (B, N, 3)."""
        # Structure of arrays, (3, N + 1, B), row 0 the base origin: every op below is a
        # contiguous elementwise op over the batch.
        soa = positions.permute(2, 1, 0)
        padded = torch.cat([soa.new_zeros(3, 1, soa.shape[2]), soa], 1)
        rows = [self.first_start, self.first_end, self.second_start, self.second_end]
        if pairs is not None:
            rows = [r.index_select(0, pairs) for r in rows]
        return segment_distance(*(padded.index_select(1, r) for r in rows))

    @classmethod
    def _structural(cls, trees: Sequence[KinematicTree]) -> CollisionPairs:
        parents = trees[0].parents
        n = parents.shape[0]
        lengths = np.stack([t.link_lengths for t in trees])  # (R, N)
        rep = np.empty_like(lengths, dtype=np.int64)  # the node each coincides with; -1 base
        for i in range(n):
            up = np.full(len(trees), -1) if parents[i] < 0 else rep[:, parents[i]]
            rep[:, i] = np.where(lengths[:, i] == 0.0, up, i)
        start = np.where(parents < 0, -1, rep[:, np.maximum(parents, 0)])  # (R, N)
        first, second = np.triu_indices(n, k=1)
        share = (
            (start[:, first] == start[:, second])
            | (start[:, first] == second)
            | (start[:, second] == first)
        )
        links = np.stack([t.has_link for t in trees])  # (R, N)
        valid = links[:, first] & links[:, second] & ~share
        used = valid.any(0)
        first, second = first[used], second[used]
        row = parents + 1  # row 0 is the base origin
        return cls(
            first_start=torch.as_tensor(row[first]),
            first_end=torch.as_tensor(first + 1),
            second_start=torch.as_tensor(row[second]),
            second_end=torch.as_tensor(second + 1),
            valid=torch.as_tensor(valid[:, used]),
            always=torch.zeros(len(trees), dtype=torch.float64),
        )


def _dot(u: Tensor, v: Tensor) -> Tensor:
    return torch.addcmul(torch.addcmul(u[0] * v[0], u[1], v[1]), u[2], v[2])


def segment_distance(p1: Tensor, q1: Tensor, p2: Tensor, q2: Tensor) -> Tensor:
    """Distance between segments ``p1q1`` and ``p2q2`` (closest points, Ericson §5.1.9).

    Shapes: each (3, ...), components first; returns (...).
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, b = _dot(d1, d1), _dot(d2, d2), _dot(d1, d2)
    c, f = _dot(d1, r), _dot(d2, r)
    tiny = 1e-30
    denom = a * e - b * b
    s = torch.where(denom > tiny, ((b * f - c * e) / denom.clamp(min=tiny)).clamp(0, 1), 0.0)
    t = torch.where(e > tiny, (b * s + f) / e.clamp(min=tiny), 0.0)
    s_low = torch.where(a > tiny, (-c / a.clamp(min=tiny)).clamp(0, 1), 0.0)
    s_high = torch.where(a > tiny, ((b - c) / a.clamp(min=tiny)).clamp(0, 1), 0.0)
    s = torch.where(t < 0, s_low, torch.where(t > 1, s_high, s))
    t = t.clamp(0, 1)
    gap = torch.addcmul(r, d1, s) - d2 * t  # (p1 + s d1) − (p2 + t d2)
    return _dot(gap, gap).sqrt()


def min_link_distance(positions: Tensor, pairs: CollisionPairs, robot: Tensor) -> Tensor:
    """Smallest distance between non-adjacent link segments (inf if there are none).

    Shapes: positions (B, N, 3) (or (B, N, 2) for planar trees); robot (B,) rows of
    ``pairs.valid`` → (B,).
    """
    if positions.shape[-1] == 2:
        positions = torch.cat([positions, torch.zeros_like(positions[..., :1])], -1)
    if pairs.valid.shape[1] == 0:
        return positions.new_full(positions.shape[:1], float("inf"))
    if robot.numel() and bool((robot == robot[0]).all()):  # one robot: its own pairs only
        own = torch.nonzero(pairs.valid[int(robot[0])]).squeeze(-1)
        if own.numel() == 0:
            return positions.new_full(positions.shape[:1], float("inf"))
        return pairs.distances(positions, own).amin(0)
    distance = pairs.distances(positions)  # (P, B)
    distance = torch.where(pairs.valid.index_select(0, robot).T, distance, torch.inf)
    return distance.amin(0)


def self_collides(positions: Tensor, pairs: CollisionPairs, robot: Tensor, radius: float) -> Tensor:
    """(B,) bool: some pair of non-adjacent capsules of ``radius`` overlaps (never with
    ``radius`` 0)."""
    if radius <= 0:
        return torch.zeros(positions.shape[0], dtype=torch.bool)
    return min_link_distance(positions, pairs, robot) < 2.0 * radius


def checked_links(trees: Sequence[KinematicTree], radius: float) -> list[list[tuple[int, int]]]:
    """Each tree's link pairs that the self-collision filter checks (links by their end
    nodes; pairs always in collision dropped for ``radius`` > 0, as
    :meth:`CollisionPairs.from_trees`, robots of one group at a time), those held by a
    body of :func:`~robot_embed.robots.mjcf.to_mjcf` (every link but the root's): its
    ``self_collisions``, so MuJoCo collides the robot's links as the data's filter does."""
    from robot_embed.kinematics.table import group_trees

    out: list[list[tuple[int, int]]] = [[] for _ in trees]
    for members in group_trees(trees):
        pairs = CollisionPairs.from_trees([trees[k] for k in members], radius)
        first = (pairs.first_end - 1).tolist()
        second = (pairs.second_end - 1).tolist()
        for k, valid in zip(members, pairs.valid.tolist(), strict=True):
            parents = trees[k].parents
            out[k] = [
                (a, b)
                for a, b, checked in zip(first, second, valid, strict=True)
                if checked and parents[a] >= 0 <= parents[b]
            ]
    return out
