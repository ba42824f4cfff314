"""The checkpoint's own refusals: each names its problem (the one line a user sees)."""

import itertools
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file
from torch import nn

from robot_embed.errors import InputError
from robot_embed.io import sha256_file
from robot_embed.training.checkpoint import _self_digest, load_weights, save_checkpoint


def _model(*widths: int) -> nn.Module:
    return nn.Sequential(*(nn.Linear(a, b) for a, b in itertools.pairwise(widths)))


@pytest.fixture
def run(tmp_path: Path) -> Path:
    out = tmp_path / "run"
    out.mkdir()
    model = _model(3, 4, 2)
    save_checkpoint(out, model, torch.optim.Adam(model.parameters()), {"step": 1})
    return out


def _rewrite_state(run: Path, change: dict) -> None:
    """Edit state.json and give it a valid self-checksum (a consistent, foreign state)."""
    path = run / "checkpoint" / "state.json"
    state = {**json.loads(path.read_text()), **change}
    state["state_sha256"] = _self_digest(state)
    path.write_text(json.dumps(state))


def test_the_weights_load_into_the_model_that_made_them(run):
    model = _model(3, 4, 2)
    assert load_weights(run, model)["step"] == 1


@pytest.mark.parametrize(
    ("widths", "first"),
    [
        ((3, 4, 2, 2), "2.bias"),  # one layer more: keys missing from the checkpoint
        ((3, 4), "1.bias"),  # one layer fewer: keys the model does not have
        ((3, 5, 2), "0.bias"),  # the same keys, other shapes
    ],
)
def test_a_checkpoint_of_another_model_names_the_first_mismatch(run, widths, first):
    with pytest.raises(InputError, match=rf"does not match the model .*first mismatch: {first}\)"):
        load_weights(run, _model(*widths))


def test_missing_checkpoint_is_named(tmp_path):
    with pytest.raises(InputError, match="has no checkpoint; train it first"):
        load_weights(tmp_path, _model(3, 4, 2))


def test_state_that_is_not_json_is_named(run):
    (run / "checkpoint" / "state.json").write_text("{not json")
    with pytest.raises(InputError, match="state.json is not valid JSON; it is damaged"):
        load_weights(run, _model(3, 4, 2))


@pytest.mark.parametrize("text", ["[]", '"state"', "3"])
def test_state_that_is_not_an_object_fails_its_checksum(run, text):
    (run / "checkpoint" / "state.json").write_text(text)
    with pytest.raises(InputError, match="state.json does not match its checksum; it is damaged"):
        load_weights(run, _model(3, 4, 2))


@pytest.mark.parametrize("files", [[], {"model.safetensors": "0" * 64}, "x"])
def test_state_without_the_file_checksums_is_named(run, files):
    _rewrite_state(run, {"files": files})
    with pytest.raises(InputError, match="lists no checksums of the checkpoint files"):
        load_weights(run, _model(3, 4, 2))


@pytest.mark.parametrize("name", ["model.safetensors", "optimizer.safetensors", "optimizer.json"])
def test_a_deleted_checkpoint_file_is_named(run, name):
    (run / "checkpoint" / name).unlink()
    with pytest.raises(InputError, match=rf"{name} is missing or does not match its checksum"):
        load_weights(run, _model(3, 4, 2))


def test_unreadable_weights_with_matching_checksums_are_named(run):
    weights = run / "checkpoint" / "model.safetensors"
    weights.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}garbage")
    files = json.loads((run / "checkpoint" / "state.json").read_text())["files"]
    _rewrite_state(run, {"files": {**files, "model.safetensors": sha256_file(weights)}})
    with pytest.raises(InputError, match=r"model.safetensors cannot be read \("):
        load_weights(run, _model(3, 4, 2))


def test_non_finite_weights_are_refused(run):
    model = _model(3, 4, 2)
    weights = {k: v.clone() for k, v in model.state_dict().items()}
    weights["0.weight"][0, 0] = float("nan")
    path = run / "checkpoint" / "model.safetensors"
    save_file(weights, str(path))
    files = json.loads((run / "checkpoint" / "state.json").read_text())["files"]
    _rewrite_state(run, {"files": {**files, "model.safetensors": sha256_file(path)}})
    with pytest.raises(InputError, match="holds NaN or infinite weights; it is damaged"):
        load_weights(run, model)
