"""The experiments: `robot-embed reproduce`, one driver for every pipeline.

Each pipeline — the paper's planar experiments (:mod:`~robot_embed.reproduce.paper`), the
spatial ones on real robots (:mod:`~robot_embed.reproduce.spatial`) and the closed chains
(:mod:`~robot_embed.reproduce.closed`) — is a module that satisfies
:class:`~robot_embed.reproduce.pipeline.Pipeline`: its stages and report. Its presets
(:mod:`~robot_embed.reproduce.presets`) are torch-free, so the CLI builds its options from
them without importing the pipelines; :func:`reproduce` (from
:mod:`~robot_embed.reproduce.pipeline`) is imported on first use for the same reason.
"""

from __future__ import annotations

from typing import Any

from robot_embed.reproduce.presets import PRESETS, Preset

__all__ = ["PRESETS", "Preset", "reproduce"]


def __getattr__(name: str) -> Any:
    if name == "reproduce":  # the driver imports torch: not on `import robot_embed.reproduce`
        from robot_embed.reproduce.pipeline import reproduce

        return reproduce
    raise AttributeError(name)
