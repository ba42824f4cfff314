"""The dataset on disk: generation and loading."""

from robot_embed.config.data import GenerateConfig
from robot_embed.data.dataset import RobotDataset, load_dataset
from robot_embed.data.generate import generate_dataset

__all__ = ["GenerateConfig", "RobotDataset", "generate_dataset", "load_dataset"]
