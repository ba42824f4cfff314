"""Training: run configs, checkpoints and the one loop for every objective."""

from robot_embed.training.config import RunConfig, read_run_config
from robot_embed.training.loop import train

__all__ = ["RunConfig", "read_run_config", "train"]
