"""Batched, differentiable forward kinematics of kinematic trees, in torch.

Hand-written because it is the project's own core: PyBullet computes one robot at a time,
and pytorch_kinematics and Pinocchio hold one robot per model, while datasets and models
here need thousands of different robots in one batch.

SE(3) FK composes one rigid transform per depth level (pytorch_kinematics' ``chain.py``
and Pinocchio's model/data split are the models): each node's local transform
``X_i · J_i(q_i)`` is computed for all nodes at once, then level ``d`` reads its parents'
frames from level ``d - 1``::

    R_i = R_parent(i) · R0_i · Rot(a_i, θ_i)          θ_i = q_i for revolute joints
    p_i = p_parent(i) + R_parent(i) · (t0_i + R0_i · a_i · s_i)    s_i = q_i for prismatic

Planar trees (every axis z, offsets in the plane) take a fast path of two prefix sums
over the tree, measured faster (``benchmarks/bench_kinematics.py``) and bit-identical to
the planar pipeline's data::

    heading_i = heading_parent(i) + yaw_i + q_i
    p_i       = p_parent(i) + l_i · (cos φ_i, sin φ_i),   φ_i = heading_parent(i) + β_i

Every function works on a node axis (the last for scalars, then -2 for vectors and -3 for
matrices), so the same code serves a dense batch of one topology (``(B, N)``) and a flat
batch of mixed trees (``(N_total,)``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor

from robot_embed.kinematics.levels import LevelLayout


@dataclass
class Frames:
    """Poses of every node. Shapes: rotation (..., N, 3, 3); position (..., N, 3) metres."""

    rotation: Tensor
    position: Tensor

    def __getitem__(self, nodes: Tensor | int | slice) -> Frames:
        """The frames of some nodes (indexing the node axis)."""
        return Frames(self.rotation[..., nodes, :, :], self.position[..., nodes, :])


def matrix_to_quaternion(rotation: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) → unit quaternions (..., 4) as (w, x, y, z), w >= 0.

    Shepperd's method: each row uses the largest of 1 + trace and the diagonal terms, so
    it is accurate at every angle.
    """
    r = rotation
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    candidates = torch.stack(
        [
            torch.stack(
                [
                    1 + m00 + m11 + m22,
                    r[..., 2, 1] - r[..., 1, 2],
                    r[..., 0, 2] - r[..., 2, 0],
                    r[..., 1, 0] - r[..., 0, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    r[..., 2, 1] - r[..., 1, 2],
                    1 + m00 - m11 - m22,
                    r[..., 0, 1] + r[..., 1, 0],
                    r[..., 0, 2] + r[..., 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    r[..., 0, 2] - r[..., 2, 0],
                    r[..., 0, 1] + r[..., 1, 0],
                    1 - m00 + m11 - m22,
                    r[..., 1, 2] + r[..., 2, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    r[..., 1, 0] - r[..., 0, 1],
                    r[..., 0, 2] + r[..., 2, 0],
                    r[..., 1, 2] + r[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        -2,
    )  # (..., 4, 4): row k is 4 q_k q
    best = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    ).argmax(-1)
    q = torch.take_along_dim(candidates, best[..., None, None].expand(*best.shape, 1, 4), -2)[
        ..., 0, :
    ]
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(quaternion: Tensor) -> Tensor:
    """Unit quaternions (..., 4) as (w, x, y, z) → rotation matrices (..., 3, 3)."""
    w, x, y, z = (quaternion / torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)).unbind(
        -1
    )
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        -1,
    ).unflatten(-1, (3, 3))  # fmt: skip


def wrap_angle(q: Tensor) -> Tensor:
    """Wrap radians to (-π, π]."""
    return torch.pi - torch.remainder(torch.pi - q, 2 * torch.pi)


# ---------------------------------------------------------------------- SE(3)
# Internally frames are "structure of arrays": rotations (3, 3, N, ...) and positions
# (3, N, ...) with the node axis third and second and the batch last, so that composing
# 3×3 transforms is a few elementwise ops over the batch (batched 3×3 matmuls and 4×4
# homogeneous products are several times slower in torch on the CPU).


@dataclass
class JointConstants:
    """The fixed parts of every node's local transform ``X_i · J_i(q)``.

    With Rodrigues, ``R0 · Rot(a, θ) = C + cos θ · (R0 − C) + sin θ · R0 [a]×`` where
    ``C = R0 a aᵀ``, and ``t = t0 + s · R0 a`` for a prismatic stroke ``s``.

    Shapes (N nodes, trailing robot axis R, possibly 1 to broadcast):
        fixed, cosine, sine: (3, 3, N, R); offset, direction: (3, N, R);
        axis: (3, N, R); rotates, slides: (N, R) float masks.
    """

    fixed: Tensor
    cosine: Tensor
    sine: Tensor
    offset: Tensor
    direction: Tensor
    axis: Tensor
    rotates: Tensor
    slides: Tensor

    @classmethod
    def from_arrays(
        cls,
        origin_rotation: Tensor,
        origin_xyz: Tensor,
        axis: Tensor,
        rotates: Tensor,
        slides: Tensor,
    ) -> JointConstants:
        """From batch-first arrays (R, N, 3, 3), (R, N, 3), (R, N, 3), (R, N), (R, N), or
        the same without the leading R (one flat set of nodes)."""
        x, y, z = axis.unbind(-1)
        zero = torch.zeros_like(x)
        skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).unflatten(-1, (3, 3))
        direction = (origin_rotation @ axis[..., None])[..., 0]
        fixed = direction[..., :, None] * axis[..., None, :]  # R0 a aᵀ

        def matrices(t: Tensor) -> Tensor:
            return (
                torch.movedim(t, (-2, -1), (0, 1)).movedim(2, -1)
                if t.ndim == 4
                else (torch.movedim(t, (-2, -1), (0, 1)))
            )

        def vectors(t: Tensor) -> Tensor:
            return (
                torch.movedim(t, -1, 0).movedim(1, -1) if t.ndim == 3 else torch.movedim(t, -1, 0)
            )

        def scalars(t: Tensor) -> Tensor:
            return t.T if t.ndim == 2 else t

        return cls(
            fixed=matrices(fixed).contiguous(),
            cosine=matrices(origin_rotation - fixed).contiguous(),
            sine=matrices(origin_rotation @ skew).contiguous(),
            offset=vectors(origin_xyz).contiguous(),
            direction=vectors(direction).contiguous(),
            axis=vectors(axis).contiguous(),
            rotates=scalars(rotates).contiguous(),
            slides=scalars(slides).contiguous(),
        )

    def take(self, robot: Tensor) -> JointConstants:
        """The constants of robots ``robot`` (B,) along the trailing axis."""
        return JointConstants(
            *(getattr(self, f.name).index_select(-1, robot) for f in fields(self))
        )

    def take_nodes(self, nodes: Tensor) -> JointConstants:
        """The constants of ``nodes`` (K,), in that order (the node axis, before the
        trailing one)."""
        return JointConstants(
            *(getattr(self, f.name).index_select(-2, nodes) for f in fields(self))
        )

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> JointConstants:
        return JointConstants(
            *(getattr(self, f.name).to(device=device, dtype=dtype) for f in fields(self))
        )

    def unflatten(self, n_nodes: int, n_robots: int) -> JointConstants:
        """A node-major trailing axis of ``n_nodes · n_robots`` as (node, robot) axes."""
        return JointConstants(
            *(getattr(self, f.name).unflatten(-1, (n_nodes, n_robots)) for f in fields(self))
        )

    def keep(self, rows: Tensor) -> JointConstants:
        """Rows of the trailing axis, unless it broadcasts (size 1)."""
        if self.rotates.shape[-1] == 1:
            return self
        return self.take(rows)

    def local(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """Local transforms for node positions ``q`` (N, B): ((3, 3, N, B), (3, N, B))."""
        turn = q * self.rotates
        rotation = torch.addcmul(self.fixed, self.cosine, torch.cos(turn))
        rotation = rotation.addcmul_(self.sine, torch.sin(turn))
        position = torch.addcmul(self.offset, self.direction, q * self.slides)
        return rotation, position


def compose(rotation: Tensor, position: Tensor, layout: LevelLayout) -> tuple[Tensor, Tensor]:
    """World frames from local transforms, one composition per depth level.

    Shapes: rotation (3, 3, N, ...), position (3, N, ...) → the same, in node order.
    Where the nodes are numbered level by level (``layout.identity``) and nothing needs a
    gradient, each level is composed into its slice of the output (no gathers, no final
    copy: ``out=`` does not differentiate).
    """
    in_place = layout.identity and not (rotation.requires_grad or position.requires_grad)
    r_out = torch.empty_like(rotation) if in_place else None
    p_out = torch.empty_like(position) if in_place else None
    rotations: list[Tensor] = []
    positions: list[Tensor] = []
    for d, level in enumerate(layout.levels):
        r_local, p_local = level.take(rotation, 2), level.take(position, 1)
        r_slot = None if r_out is None else level.take(r_out, 2)
        p_slot = None if p_out is None else level.take(p_out, 1)
        if d == 0:
            rotations.append(r_local if r_slot is None else r_slot.copy_(r_local))
            positions.append(p_local if p_slot is None else p_slot.copy_(p_local))
            continue
        r_up, p_up = level.parents_of(rotations[-1], 2), level.parents_of(positions[-1], 1)
        r = torch.mul(r_up[:, 0, None], r_local[None, 0], out=r_slot)
        r = r.addcmul_(r_up[:, 1, None], r_local[None, 1]).addcmul_(
            r_up[:, 2, None], r_local[None, 2]
        )
        p = torch.addcmul(p_up, r_up[:, 0], p_local[0], out=p_slot)
        p = p.addcmul_(r_up[:, 1], p_local[1]).addcmul_(r_up[:, 2], p_local[2])
        rotations.append(r)
        positions.append(p)
    if r_out is not None and p_out is not None:
        return r_out, p_out
    return layout.to_nodes(rotations, 2), layout.to_nodes(positions, 1)


def batch_first(rotation: Tensor, position: Tensor) -> Frames:
    """Structure-of-arrays frames ((3, 3, N, B), (3, N, B)) or ((3, 3, N), (3, N)) as
    batch-first :class:`Frames` (views, no copy)."""
    if rotation.ndim == 4:
        return Frames(rotation.permute(3, 2, 0, 1), position.permute(2, 1, 0))
    return Frames(rotation.permute(2, 0, 1), position.permute(1, 0))


# ---------------------------------------------------------------------- planar
def tree_prefix_sum(values: Tensor, parents: Tensor, layout: LevelLayout, chain: bool) -> Tensor:
    """``out[..., i] = values[..., i] + out[..., parents[i]]`` (roots: ``values``).

    Shapes: values (..., N); parents (N,) with -1 at roots.
    """
    if chain:  # a serial chain in order: the same sums, in the same order, in one kernel
        return values.cumsum(-1)
    out = values.clone()
    for level in layout.levels[1:]:
        nodes = level.nodes
        out[..., nodes] = out.index_select(-1, nodes) + out.index_select(-1, parents[nodes])
    return out


def planar_frames(
    q: Tensor,
    link_lengths: Tensor,
    frame_yaw: Tensor,
    link_direction: Tensor,
    parents: Tensor,
    layout: LevelLayout,
    chain: bool,
) -> tuple[Tensor, Tensor, Tensor]:
    """Joint-frame headings and node positions of planar trees.

    Shapes: q, link_lengths, frame_yaw, link_direction (..., N), broadcastable; leaves have
    q = 0. Returns heading, x, y (..., N): radians, and metres from the base.
    """
    heading = tree_prefix_sum(q + frame_yaw, parents, layout, chain)
    # Root: any value will do, its link length is 0. (index_select: far faster than [...])
    phi = heading.index_select(-1, parents.clamp(min=0)) + link_direction
    x = tree_prefix_sum(link_lengths * torch.cos(phi), parents, layout, chain)
    y = tree_prefix_sum(link_lengths * torch.sin(phi), parents, layout, chain)
    return heading, x, y


def planar_to_frames(heading: Tensor, x: Tensor, y: Tensor) -> Frames:
    c, s = torch.cos(heading), torch.sin(heading)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    rotation = torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).unflatten(-1, (3, 3))
    return Frames(rotation, torch.stack([x, y, zero], -1))


# ---------------------------------------------------------------------- robots as tensors
def joints_to_nodes(
    q: Tensor,
    joint_nodes: Tensor,
    n_nodes: int,
    mimic: tuple[Tensor, Tensor, Tensor, Tensor] | None = None,
    dim: int = -1,
) -> Tensor:
    """Joint positions → node positions along axis ``dim``: each joint's value at its
    node, 0 at nodes without a joint, and ``mimic = (nodes, sources, multiplier, offset)``
    driving ``nodes`` by ``multiplier · q[sources] + offset``.

    The one map from joints to nodes, for every layout: a dense group's (B, J) → (B, N)
    (``dim=-1``), the LM solver's (J, B) → (N, B) (``dim=0``), a flat batch's
    (J_total,) → (N_total,). Differentiable in ``q``.
    """
    shape = list(q.shape)
    shape[dim] = n_nodes
    nodes = q.new_zeros(shape).index_copy(dim, joint_nodes, q)
    if mimic is not None and mimic[0].numel():
        mimic_nodes, sources, multiplier, offset = mimic
        driven = nodes.index_select(dim, sources) * multiplier + offset
        nodes = nodes.index_copy(dim, mimic_nodes, driven)
    return nodes
