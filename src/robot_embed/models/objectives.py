"""The training objectives. Each returns ``(loss, dict of float metrics)``.

- ED: reconstruct every node's features from the embedding (paper Fig. 2a).
- FB: hide one random node per tree; the same encoder embeds the whole and the blanked
  tree, and an MLP predicts the hidden features (paper Fig. 2b).
- MTL: w_FK · MAE(FK) + w_IK · MAE(IK) (paper §III-C); the IK term on the angles (paper),
  on the EE through differentiable FK, or both.
"""

from __future__ import annotations

import torch
from torch import Tensor

from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.configs import FEATURES, IK_LOSSES
from robot_embed.kinematics.fk import wrap_angle
from robot_embed.kinematics.table import flat_forward_kinematics

__all__ = ["IK_LOSSES", "ed_objective", "fb_objective", "mtl_objective", "pick_blanks"]


def reconstruction_nodes(batch: TreeBatch, target: str) -> Tensor:
    """(N,) bool: nodes whose features are learned (the paper's structures: every node but
    the root, whose link length is 0 by definition; spatial structures: every node, a root
    has an offset; poses: the joints, leaves have no angle)."""
    if target == "structure":
        return batch.flat.parent >= 0
    if target == "structure_spatial":
        return torch.ones_like(batch.flat.parent, dtype=torch.bool)
    return batch.flat.joint_column >= 0


def _per_feature(error: Tensor, target: str, prefix: str) -> dict[str, float]:
    """(n, F) absolute errors → {prefix_feature: mean}."""
    means = error.mean(dim=0).tolist() if error.numel() else [0.0] * error.shape[-1]
    return {f"{prefix}{name}": value for name, value in zip(FEATURES[target], means, strict=True)}


def ed_objective(
    encoder: torch.nn.Module, decoder: torch.nn.Module, batch: TreeBatch, target: str
) -> tuple[Tensor, dict[str, float]]:
    z = encoder(batch)  # (B, D)
    reconstruction = decoder(z, batch)  # (N, F)
    used = reconstruction_nodes(batch, target)
    error = (reconstruction - batch.x).abs()[used]
    loss = error.mean()
    return loss, {"loss": loss.item(), **_per_feature(error.detach(), target, "mae_")}


def pick_blanks(batch: TreeBatch, target: str, generator: torch.Generator) -> Tensor:
    """(B,) global index of one random candidate node per tree."""
    candidates = torch.nonzero(reconstruction_nodes(batch, target)).squeeze(-1)
    counts = torch.bincount(batch.flat.graph[candidates], minlength=batch.flat.num_graphs)
    first = torch.cumsum(counts, 0) - counts
    u = torch.rand(batch.flat.num_graphs, generator=generator).to(counts.device)
    return candidates[first + (u * counts).long().clamp(max=counts - 1)]


def fb_objective(
    encoder: torch.nn.Module,
    head: torch.nn.Module,
    batch: TreeBatch,
    target: str,
    blanks: Tensor,
) -> tuple[Tensor, dict[str, float]]:
    blank = torch.zeros(batch.flat.num_nodes, dtype=torch.bool, device=batch.x.device)
    blank[blanks] = True
    whole, blanked = encoder(batch), encoder(batch, blank)  # (B, D) each
    prediction = head(torch.cat([whole, blanked], dim=-1))  # (B, F)
    error = (prediction - batch.x[blanks]).abs()
    loss = error.mean()
    return loss, {"loss": loss.item(), **_per_feature(error.detach(), target, "mae_")}


def features_to_angles(features: Tensor, target: str, batch: TreeBatch | None = None) -> Tensor:
    """Decoded pose features (..., N, F) → joint positions (..., N): radians (the turn of
    revolute and continuous joints), metres (the stroke of prismatic ones, spatial
    features). Leading axes are hypotheses of the same nodes."""
    if target == "pose":
        return torch.atan2(features[..., 0], features[..., 1])
    if target == "pose_spatial":
        if batch is None:
            raise ValueError("spatial pose features need their batch to tell turns from slides")
        turn = torch.atan2(features[..., 0], features[..., 1])
        return torch.where(batch.flat.slides, features[..., 2], turn)
    return features[..., 0]


def batch_end_effector(batch: TreeBatch, node_angles: Tensor) -> Tensor:
    """FK of the primary EE of every tree in the plane: node angles (N,) → (B, 2),
    differentiable."""
    q = torch.where(batch.flat.joint_column >= 0, node_angles, torch.zeros_like(node_angles))
    position = flat_forward_kinematics(batch.flat, q).position  # (N, 3)
    return position[batch.primary_ee, :2]


def mtl_objective(
    fk_prediction: Tensor,
    ik_features: Tensor,
    pose_batch: TreeBatch,
    true_angles: Tensor,
    ee: Tensor,
    target: str,
    weights: tuple[float, float],
    ik_loss: str,
) -> tuple[Tensor, dict[str, float]]:
    """Shapes: fk_prediction (B, 2); ik_features (N, F); true_angles (N,); ee (B, 2)."""
    fk = (fk_prediction - ee).abs().mean()
    joints = pose_batch.flat.joint_column >= 0
    predicted = features_to_angles(ik_features, target, pose_batch)
    ik_angles = wrap_angle(predicted - true_angles)[joints].abs().mean()
    with torch.set_grad_enabled(torch.is_grad_enabled() and ik_loss != "angles"):
        ik_ee = (batch_end_effector(pose_batch, predicted) - ee).abs().mean()  # else a metric
    ik = {"angles": ik_angles, "ee": ik_ee, "both": ik_angles + ik_ee}[ik_loss]
    w_fk, w_ik = weights
    loss = w_fk * fk + w_ik * ik
    return loss, {
        "loss": loss.item(),
        "fk_mae_m": fk.item(),
        "ik_angle_mae_rad": ik_angles.item(),
        "ik_ee_mae_m": ik_ee.item(),
    }
