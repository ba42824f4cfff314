"""Models: tree message passing, encoders and decoders, pretraining and multi-task heads."""

from robot_embed.models.encoders import (
    EncoderConfig,
    MLPDecoder,
    MLPEncoder,
    TreeDecoder,
    TreeEncoder,
    build_decoder,
    build_encoder,
)
from robot_embed.models.message_passing import TreeMessagePassing, TreeSchedule
from robot_embed.models.multitask import (
    MultiTaskModel,
    PaperMultiTask,
    SlotMultiTask,
    TreeMultiTask,
    multitask_model,
)
from robot_embed.models.pretraining import ReconstructionModel

__all__ = [
    "EncoderConfig",
    "MLPDecoder",
    "MLPEncoder",
    "MultiTaskModel",
    "PaperMultiTask",
    "ReconstructionModel",
    "SlotMultiTask",
    "TreeDecoder",
    "TreeEncoder",
    "TreeMessagePassing",
    "TreeMultiTask",
    "TreeSchedule",
    "build_decoder",
    "build_encoder",
    "multitask_model",
]
