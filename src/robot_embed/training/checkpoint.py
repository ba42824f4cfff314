"""Checkpoints: weights in safetensors, state in JSON, optimizer and RNG in a weights-only file.

A checkpoint is a directory ``RUN/checkpoint`` written whole under a temporary name and
swapped in, so a crash leaves either the old or the new one, never a mix. Nothing is
unpickled: ``optimizer.pt`` holds only tensors and plain containers and is read with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from robot_embed.errors import InputError
from robot_embed.io import atomic_write_json


def _directory(run: Path) -> Path | None:
    for name in ("checkpoint", "checkpoint.old"):  # .old survives a crash mid-swap
        if (run / name / "state.json").is_file():
            return run / name
    return None


def has_checkpoint(run: Path) -> bool:
    return _directory(run) is not None


def save_checkpoint(
    run: Path, model: nn.Module, optimizer: torch.optim.Optimizer | None, state: dict
) -> None:
    """Write weights, optimizer + RNG state and ``state`` (JSON) atomically."""
    tmp = Path(tempfile.mkdtemp(prefix=".checkpoint.", dir=run))
    try:
        weights = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(weights, str(tmp / "model.safetensors"))
        extra = {"torch_rng": torch.get_rng_state()}
        if optimizer is not None:
            extra["optimizer"] = optimizer.state_dict()
        torch.save(extra, tmp / "optimizer.pt")
        atomic_write_json(tmp / "state.json", state)
        current, old = run / "checkpoint", run / "checkpoint.old"
        shutil.rmtree(old, ignore_errors=True)
        if current.exists():
            os.replace(current, old)
        os.replace(tmp, current)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def load_weights(run: Path, model: nn.Module) -> dict:
    """Load the checkpoint's weights into ``model``; returns its state."""
    directory = _directory(run)
    if directory is None:
        raise InputError(f"{run} has no checkpoint; train it first (or pass another --run)")
    try:
        weights = load_file(str(directory / "model.safetensors"))
    except (SafetensorError, OSError) as error:
        raise InputError(f"{directory}/model.safetensors cannot be read ({error})") from None
    expected = model.state_dict()
    missing = sorted(set(expected) - set(weights))
    unexpected = sorted(set(weights) - set(expected))
    wrong = sorted(k for k in set(expected) & set(weights) if expected[k].shape != weights[k].shape)
    if missing or unexpected or wrong:
        detail = (missing or unexpected or wrong)[0]
        raise InputError(
            f"{run}: the checkpoint does not match the model in its config.json "
            f"(first mismatch: {detail}); it was made by another model or another version"
        )
    model.load_state_dict(weights)
    return json.loads((directory / "state.json").read_text())


def load_training_state(run: Path, optimizer: torch.optim.Optimizer) -> None:
    """Restore the optimizer and the global RNG from the checkpoint."""
    directory = _directory(run)
    assert directory is not None
    extra = torch.load(directory / "optimizer.pt", weights_only=True)
    optimizer.load_state_dict(extra["optimizer"])
    torch.set_rng_state(extra["torch_rng"])
