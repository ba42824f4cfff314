"""Every component's configuration: defaults, choices and bounds, torch-free.

One module per component (``config.data`` for dataset generation, ``config.models`` for
the encoders, ``config.training`` for runs, ``config.ik`` for the exact IK,
``config.design`` for design search, ``config.evaluation`` for scores and figures,
``config.robots`` for the families) on the :class:`~robot_embed.config.spec.Spec`
machinery of ``config.spec``. Nothing here imports torch: ``robot-embed --help`` stays
fast. The presets of ``reproduce`` live in :mod:`robot_embed.reproduce.presets`, the
options that are no component's settings in :mod:`robot_embed.cli.config`.
"""

from robot_embed.config.data import GenerateConfig
from robot_embed.config.design import DesignConfig
from robot_embed.config.evaluation import EvaluateConfig, FigureConfig
from robot_embed.config.ik import IKConfig
from robot_embed.config.models import EncoderConfig
from robot_embed.config.spec import Spec
from robot_embed.config.training import RunConfig

__all__ = [
    "DesignConfig",
    "EncoderConfig",
    "EvaluateConfig",
    "FigureConfig",
    "GenerateConfig",
    "IKConfig",
    "RunConfig",
    "Spec",
]
