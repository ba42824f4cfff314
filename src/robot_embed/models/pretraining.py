"""Reconstruction pretraining of one encoder: encoder-decoder (ED) or fill-in-the-blank (FB)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.config.spec import check_choice
from robot_embed.config.training import TASKS
from robot_embed.models.encoders import (
    EncoderConfig,
    TreeEncoder,
    build_decoder,
    build_encoder,
)
from robot_embed.models.message_passing import mlp
from robot_embed.models.objectives import ed_objective, fb_objective


class ReconstructionModel(nn.Module):
    """An encoder with the head of its pretraining task.

    ``forward(batch, blanks)`` returns ``(loss, metrics)``; ``blanks`` (B,) are the hidden
    node of each tree for FB (see :func:`~robot_embed.models.objectives.pick_blanks`).
    """

    def __init__(self, config: EncoderConfig, task: str) -> None:
        super().__init__()
        check_choice("task", task, TASKS)
        self.config, self.task = config, task
        self.encoder = build_encoder(config)
        if task == "ed":
            self.decoder = build_decoder(config)
        else:
            if isinstance(self.encoder, TreeEncoder):
                self.encoder.mask_token.requires_grad_(True)
            width = config.hidden_dim
            self.blank_head = mlp([2 * config.embedding_dim, width, width, config.n_features])

    def forward(
        self, batch: TreeBatch, blanks: Tensor | None = None
    ) -> tuple[Tensor, dict[str, float]]:
        if self.task == "ed":
            return ed_objective(self.encoder, self.decoder, batch, self.config.feature_key)
        if blanks is None:
            raise ValueError("fill-in-the-blank needs the blanked node of every tree")
        return fb_objective(self.encoder, self.blank_head, batch, self.config.feature_key, blanks)

    @torch.no_grad()
    def embed(self, batch: TreeBatch) -> Tensor:
        return self.encoder(batch)
