"""Run configs on disk: ``RUN/config.json``, read back and checked."""

from __future__ import annotations

import json
from pathlib import Path

from robot_embed.configs import RUN_FORMAT, RunConfig
from robot_embed.errors import InputError

__all__ = ["RunConfig", "read_run_config"]


def read_run_config(run: str | Path) -> RunConfig:
    """The config of run directory ``run``, or a clear :class:`InputError`."""
    path = Path(run) / "config.json"
    if not path.is_file():
        raise InputError(
            f"{run} is not a robot-embed run (no config.json); "
            "make one with `robot-embed pretrain` or `robot-embed train`"
        )
    try:
        payload = json.loads(path.read_text())
        if payload.get("format") != RUN_FORMAT or "robot_embed_run" not in payload:
            raise KeyError("format")
        return RunConfig.from_json(payload)
    except (json.JSONDecodeError, UnicodeDecodeError, OSError, KeyError, TypeError, AttributeError):
        raise InputError(
            f"{path} is not a run config this robot-embed can read (damaged, or from another "
            "version); train the run again into a new --out"
        ) from None
