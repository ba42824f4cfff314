"""A run's model from its config: the one place a :class:`RunConfig` becomes a module
(training builds it to train, :func:`~robot_embed.runs.load_run` to load weights into)."""

from __future__ import annotations

import torch
from torch import nn

from robot_embed.config.training import RunConfig
from robot_embed.models.multitask import multitask_model
from robot_embed.models.pretraining import ReconstructionModel


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def build_model(config: RunConfig) -> nn.Module:
    """The model of ``config``, freshly initialised (seeded by the config's seed)."""
    torch.manual_seed(config.seed)
    if config.stage == "pretrain":
        return ReconstructionModel(config.encoder, config.task)
    assert config.structure is not None and config.pose is not None
    return multitask_model(
        config.structure,
        config.pose,
        (config.w_fk, config.w_ik),
        config.ik_loss,
        config.max_end_effectors,
        config.ik_hypotheses,
        config.passive_head,
        config.fk_features,
    )
