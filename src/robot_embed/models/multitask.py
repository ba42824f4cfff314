"""Multi-task learning of forward and inverse kinematics on shared embeddings (paper §III-C).

FK: MLP([z_structure, z_pose]) → EE. IK: MLP([z_structure, EE]) → ẑ_pose → pose decoder →
joint angles. Both encoders (and the pose decoder) may start from pretraining runs.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.models.encoders import EncoderConfig, build_decoder, build_encoder
from robot_embed.models.message_passing import mlp
from robot_embed.models.objectives import features_to_angles, mtl_objective


class MultiTaskModel(nn.Module):
    """Structure and pose encoders with FK and IK heads.

    ``forward`` returns ``(loss, metrics)``. The structure embedding is computed once per
    distinct structure of a batch (``structure_batch``) and gathered by ``inverse``.

    Shapes:
        structure_batch: U trees; inverse (B,) into them; pose_batch: B trees;
        true_angles (N,) node angles of pose_batch; ee (B, 2).
    """

    def __init__(
        self,
        structure: EncoderConfig,
        pose: EncoderConfig,
        weights: tuple[float, float],
        ik_loss: str,
    ) -> None:
        super().__init__()
        self.structure_config, self.pose_config = structure, pose
        self.weights, self.ik_loss = weights, ik_loss
        d_s, d_p = structure.embedding_dim, pose.embedding_dim
        width = max(structure.hidden_dim, pose.hidden_dim)
        self.structure_encoder = build_encoder(structure)
        self.pose_encoder = build_encoder(pose)
        self.fk_head = mlp([d_s + d_p, width, width, 2])
        self.ik_head = mlp([d_s + 2, width, width, d_p])
        self.pose_decoder = build_decoder(pose)

    def embed_structures(self, structure_batch: TreeBatch, inverse: Tensor) -> Tensor:
        return self.structure_encoder(structure_batch)[inverse]  # (B, D_s)

    def predict_ee(self, z_structure: Tensor, pose_batch: TreeBatch) -> Tensor:
        z_pose = self.pose_encoder(pose_batch)
        return self.fk_head(torch.cat([z_structure, z_pose], dim=-1))  # (B, 2)

    def predict_pose_features(
        self, z_structure: Tensor, ee: Tensor, pose_batch: TreeBatch
    ) -> Tensor:
        z_pose = self.ik_head(torch.cat([z_structure, ee], dim=-1))  # (B, D_p)
        return self.pose_decoder(z_pose, pose_batch)  # (N, F)

    def predict_angles(self, z_structure: Tensor, ee: Tensor, pose_batch: TreeBatch) -> Tensor:
        """(N,) node angles that put each tree's EE at ``ee``."""
        features = self.predict_pose_features(z_structure, ee, pose_batch)
        return features_to_angles(features, self.pose_config.feature_key, pose_batch)

    def forward(
        self,
        structure_batch: TreeBatch,
        inverse: Tensor,
        pose_batch: TreeBatch,
        true_angles: Tensor,
        ee: Tensor,
    ) -> tuple[Tensor, dict[str, float]]:
        z_structure = self.embed_structures(structure_batch, inverse)
        return mtl_objective(
            self.predict_ee(z_structure, pose_batch),
            self.predict_pose_features(z_structure, ee, pose_batch),
            pose_batch,
            true_angles,
            ee,
            self.pose_config.feature_key,
            self.weights,
            self.ik_loss,
        )
