"""What every pipeline's stages and reports share: resumable training of a planned run,
and the error medians of a report table."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from robot_embed.config.training import RunConfig
from robot_embed.evaluation.metrics import ERRORS
from robot_embed.training.loop import train


def train_planned(config: RunConfig, run: Path, **options: Any) -> None:
    """A pipeline's stage that trains ``config`` into ``run``, resuming from the checkpoint
    an interrupted invocation left there (``options``: :func:`~robot_embed.training.train`'s)."""
    train(config, run, resume=(run / "config.json").exists(), **options)


def error_medians(by_key: dict, *index: str) -> list[str]:
    """The medians of the six errors of an evaluation (``by_key[error][*index]``, e.g. a
    summary group and a robot), formatted for a report table; "n/a" where the entry has
    none (a robot none of whose poses the IK descent scored)."""
    return [
        millimetres(summary_entry(by_key, error, *index).get("median")) for error, _, _ in ERRORS
    ]


def summary_entry(by_key: dict, value: str, *index: str) -> dict:
    """The summary ``by_key[value][*index]`` of an evaluation, ``{}`` where it has none."""
    entry = by_key.get(value, {})
    for key in index:
        entry = entry.get(key, {})
    return entry


def millimetres(value: float | None) -> str:
    """A distance for a report table, "n/a" where there is none."""
    return "n/a" if value is None else f"{value:.1f}"
