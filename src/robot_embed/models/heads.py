"""The pieces of the spatial multi-task heads: joint transforms from learned parameters,
rotations in 6-D, frames relative to a parent, EE targets as node inputs, winner-take-all
picks.

:class:`~robot_embed.models.multitask.MultiTaskModel` composes them; they are kept apart
because the learned FK's formula (:func:`joint_transforms`) and the 6-D rotations are used
by inference (``runs``) and tests as well.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.kinematics.fk import Frames, batch_first, compose
from robot_embed.kinematics.table import FlatTrees

#: Per EE target: position (3), the first two columns of its rotation (6), has_rotation (1).
TARGET_FEATURES = 10
IDENTITY6 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
#: Per node FK parameters: the joint's fixed rotation (6-D), axis (3) and offset (3).
JOINT_PARAMETERS = 12
#: Weight of IK's pose-embedding term beside its angle and EE terms.
LATENT_WEIGHT = 0.1
#: Relaxed winner-take-all (Rupprecht et al. 2017): the share of the IK loss spread over
#: every hypothesis, so that none is left untrained; the winner takes the rest.
RELAXATION = 0.05
#: Weight of the cross-entropy that teaches the hypothesis scores which one wins.
SCORE_WEIGHT = 0.1


def skew(v: Tensor) -> Tensor:
    """(..., 3) → (..., 3, 3) the matrix of the cross product with ``v``."""
    zero = torch.zeros_like(v[..., 0])
    x, y, z = v.unbind(-1)
    rows = [zero, -z, y, z, zero, -x, -y, x, zero]
    return torch.stack(rows, -1).view(*v.shape[:-1], 3, 3)


def joint_transforms(parameters: Tensor, pose_x: Tensor) -> tuple[Tensor, Tensor]:
    """Each node's transform in its parent's frame from its joint parameters (N, 12: fixed
    rotation as 6-D, axis, offset) and pose features (N, 3: sin, cos, stroke): rotation
    (N, 3, 3), translation (N, 3).

    The one formula of every joint type (Rodrigues): R = R0 (I + sin q K + (1 - cos q) K^2)
    with K the axis's cross-product matrix, t = offset + stroke R0 axis; fixed nodes have
    sin 0, cos 1 and stroke 0, prismatic ones sin 0 and cos 1, revolute ones stroke 0.
    """
    r0 = rotation_from_6d(parameters[:, :6] + parameters.new_tensor(IDENTITY6))
    axis = nn.functional.normalize(parameters[:, 6:9], dim=-1, eps=1e-6)
    k = skew(axis)
    sin, cos, stroke = pose_x[:, 0, None, None], pose_x[:, 1, None, None], pose_x[:, 2, None]
    turn = torch.eye(3, dtype=k.dtype, device=k.device) + sin * k + (1.0 - cos) * (k @ k)
    slide = (r0 @ axis[..., None])[..., 0] * stroke
    return r0 @ turn, parameters[:, 9:12] + slide


def compose_links(
    rotation: Tensor, translation: Tensor, flat: FlatTrees
) -> tuple[Frames, Tensor, Tensor]:
    """Every node's frame from its transform in its parent's (rotation (N, 3, 3),
    translation (N, 3)), composed along the trees of ``flat`` as FK does; with the
    transforms."""
    frames = batch_first(*compose(rotation.permute(1, 2, 0), translation.T, flat.layout))
    return frames, rotation, translation


def rotation_from_6d(values: Tensor) -> Tensor:
    """(..., 6) two columns → (..., 3, 3) rotations by Gram–Schmidt (Zhou et al. 2019)."""
    a, b = values[..., :3], values[..., 3:]
    x = nn.functional.normalize(a, dim=-1)
    y = nn.functional.normalize(b - (x * b).sum(-1, keepdim=True) * x, dim=-1)
    return torch.stack([x, y, torch.linalg.cross(x, y)], -1)


def columns6(rotation: Tensor) -> Tensor:
    """(..., 3, 3) → (..., 6): the first two columns."""
    return rotation[..., :2].transpose(-1, -2).reshape(*rotation.shape[:-2], 6)


def relative_frames(frames: Frames, parent: Tensor) -> tuple[Tensor, Tensor]:
    """Each node's frame in its parent's (the base frame for roots): rotation (N, 3, 3),
    translation (N, 3), from base-frame ``frames`` and ``parent`` (N,) (-1 at roots)."""
    has = (parent >= 0)[:, None]
    index = parent.clamp(min=0)
    eye = torch.eye(3, dtype=frames.rotation.dtype, device=frames.rotation.device)
    parent_r = torch.where(has[..., None], frames.rotation[index], eye)
    parent_p = torch.where(has, frames.position[index], torch.zeros_like(frames.position))
    inverse = parent_r.transpose(-1, -2)
    return inverse @ frames.rotation, (inverse @ (frames.position - parent_p)[..., None])[..., 0]


def pose_mae(position: Tensor, rotation: Tensor, true_p: Tensor, true_r: Tensor) -> Tensor:
    """Mean absolute error of positions (metres) plus of the rotations' first two columns."""
    return (position - true_p).abs().mean() + (columns6(rotation) - columns6(true_r)).abs().mean()


def winners(difference: Tensor, batch: TreeBatch, joints: Tensor) -> Tensor:
    """(B,) each tree's hypothesis nearest its true pose, by the summed joint errors
    ``difference`` (H, N) over the ``joints`` (N,) mask."""
    if difference.shape[0] == 1:
        return difference.new_zeros(batch.flat.num_graphs, dtype=torch.long)
    per_tree = difference.new_zeros((difference.shape[0], batch.flat.num_graphs))
    per_tree.index_add_(1, batch.flat.graph[joints], difference[:, joints])
    return per_tree.argmin(0)


class EETargets:
    """Every EE of a batch with its target, flat: rows follow ``flat.ee`` (trees in order,
    EEs in pre-order). Shapes: position (E, 3); rotation (E, 3, 3); has_rotation (E,)."""

    def __init__(self, position: Tensor, rotation: Tensor, has_rotation: Tensor) -> None:
        self.position, self.rotation, self.has_rotation = position, rotation, has_rotation

    def to(self, device: torch.device | str) -> EETargets:
        return EETargets(
            self.position.to(device), self.rotation.to(device), self.has_rotation.to(device)
        )

    def features(self) -> Tensor:
        """(E, 10) the targets as node inputs (a hidden orientation is zeros)."""
        flag = self.has_rotation.to(self.position.dtype)[:, None]
        return torch.cat([self.position, columns6(self.rotation) * flag, flag], -1)
