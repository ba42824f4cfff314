"""Checkpoints: tensors in safetensors, everything else in JSON, every byte checksummed.

A checkpoint is a directory ``RUN/checkpoint``::

    model.safetensors       the weights
    optimizer.safetensors   the optimizer's tensors and the torch RNG state
    optimizer.json          the optimizer's param groups and non-tensor state
    state.json              step, loss weights, wall time, the sha256 of the three files
                            above, and a sha256 of itself (without that field)

It is written whole under a temporary name and swapped in, so a crash leaves either the
old or the new one, never a mix. Nothing is unpickled, and nothing is loaded before its
checksum matches: a damaged file is one :class:`InputError` naming it.
"""

from __future__ import annotations

import hashlib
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
from robot_embed.io import atomic_write_json, sha256_file

_FILES = ("model.safetensors", "optimizer.safetensors", "optimizer.json")
_FIX = "it is damaged; resume from an intact copy of the run or train it again"


def _directory(run: Path) -> Path | None:
    for name in ("checkpoint", "checkpoint.old"):  # .old survives a crash mid-swap
        if (run / name / "state.json").is_file():
            return run / name
    return None


def has_checkpoint(run: Path) -> bool:
    return _directory(run) is not None


def _self_digest(state: dict) -> str:
    body = {k: v for k, v in state.items() if k != "state_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _optimizer_parts(optimizer: torch.optim.Optimizer | None) -> tuple[dict, dict]:
    """(tensors, JSON) of the optimizer's state dict and the torch RNG state."""
    tensors = {"rng.torch": torch.get_rng_state()}
    meta: dict = {"param_groups": [], "state": {}}
    if optimizer is not None:
        state_dict = optimizer.state_dict()
        meta["param_groups"] = state_dict["param_groups"]
        for pid, entries in state_dict["state"].items():
            kept = {}
            for key, value in entries.items():
                if isinstance(value, torch.Tensor):
                    name = f"state.{pid}.{key}"
                    tensors[name] = value.detach().cpu().contiguous()
                    kept[key] = {"tensor": name}
                else:
                    kept[key] = {"value": value}
            meta["state"][str(pid)] = kept
    return tensors, meta


def save_checkpoint(
    run: Path, model: nn.Module, optimizer: torch.optim.Optimizer | None, state: dict
) -> None:
    """Write weights, optimizer + RNG state and ``state`` (JSON) atomically."""
    tmp = Path(tempfile.mkdtemp(prefix=".checkpoint.", dir=run))
    try:
        weights = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(weights, str(tmp / "model.safetensors"))
        tensors, meta = _optimizer_parts(optimizer)
        save_file(tensors, str(tmp / "optimizer.safetensors"))
        atomic_write_json(tmp / "optimizer.json", meta)
        record = dict(state, files={name: sha256_file(tmp / name) for name in _FILES})
        record["state_sha256"] = _self_digest(record)
        atomic_write_json(tmp / "state.json", record)
        current, old = run / "checkpoint", run / "checkpoint.old"
        shutil.rmtree(old, ignore_errors=True)
        if current.exists():
            os.replace(current, old)
        os.replace(tmp, current)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def read_state(run: Path) -> tuple[Path, dict]:
    """The checkpoint directory and its verified ``state.json``."""
    directory = _directory(run)
    if directory is None:
        raise InputError(f"{run} has no checkpoint; train it first (or pass another --run)")
    path = directory / "state.json"
    try:
        state = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError):
        raise InputError(f"{path} is not valid JSON; {_FIX}") from None
    if not isinstance(state, dict) or state.get("state_sha256") != _self_digest(state):
        raise InputError(f"{path} does not match its checksum; {_FIX}")
    files = state.get("files")
    if not isinstance(files, dict) or set(files) != set(_FILES):
        raise InputError(f"{path} lists no checksums of the checkpoint files; {_FIX}")
    for name, digest in files.items():
        file = directory / name
        try:
            ok = sha256_file(file) == digest
        except OSError:
            ok = False
        if not ok:
            raise InputError(f"{file} is missing or does not match its checksum; {_FIX}")
    return directory, state


def load_weights(run: Path, model: nn.Module) -> dict:
    """Load the checkpoint's weights into ``model``; returns its state."""
    directory, state = read_state(run)
    try:
        weights = load_file(str(directory / "model.safetensors"))
    except (SafetensorError, OSError) as error:
        raise InputError(
            f"{directory}/model.safetensors cannot be read ({error}); {_FIX}"
        ) from None
    expected = model.state_dict()
    missing = sorted(set(expected) - set(weights))
    unexpected = sorted(set(weights) - set(expected))
    wrong = sorted(
        k
        for k in set(expected) & set(weights)
        if expected[k].shape != weights[k].shape or expected[k].dtype != weights[k].dtype
    )
    if missing or unexpected or wrong:
        detail = (missing or unexpected or wrong)[0]
        raise InputError(
            f"{run}: the checkpoint does not match the model in its config.json "
            f"(first mismatch: {detail}); it was made by another model or another version"
        )
    if not all(bool(torch.isfinite(v).all()) for v in weights.values() if v.is_floating_point()):
        raise InputError(f"{directory}/model.safetensors holds NaN or infinite weights; {_FIX}")
    model.load_state_dict(weights)
    return state


def load_training_state(run: Path, optimizer: torch.optim.Optimizer) -> None:
    """Restore the optimizer and the global RNG from the (verified) checkpoint."""
    directory, _ = read_state(run)
    try:
        tensors = load_file(str(directory / "optimizer.safetensors"))
        meta = json.loads((directory / "optimizer.json").read_text())
        state = {
            int(pid): {
                key: tensors[entry["tensor"]] if "tensor" in entry else entry["value"]
                for key, entry in entries.items()
            }
            for pid, entries in meta["state"].items()
        }
        optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
        torch.set_rng_state(tensors["rng.torch"])
    except (
        SafetensorError,
        OSError,
        json.JSONDecodeError,
        KeyError,
        TypeError,
        ValueError,
        RuntimeError,
    ) as error:
        raise InputError(
            f"{directory}: the optimizer state cannot be restored ({type(error).__name__}); {_FIX}"
        ) from None
