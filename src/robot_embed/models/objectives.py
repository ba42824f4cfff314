"""The training objectives. Each returns ``(loss, dict of float metrics)``.

- ED: reconstruct every node's features from the embedding (paper Fig. 2a).
- FB: hide one random node per tree; the same encoder embeds the whole and the blanked
  tree, and an MLP predicts the hidden features (paper Fig. 2b).
- MTL (:func:`robot_embed.models.multitask.multitask_objective`, beside its model):
  w_FK · MAE(FK) + w_IK · MAE(IK) (paper §III-C).
"""

from __future__ import annotations

import torch
from torch import Tensor

from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.config.models import FEATURES
from robot_embed.config.training import IK_LOSSES

__all__ = ["IK_LOSSES", "ed_objective", "fb_objective", "pick_blanks"]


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
