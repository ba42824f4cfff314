"""Property-based fuzzing of the checkpoint loader: damaged checkpoint files are refused
with the one-line InputError; nothing else is raised and no altered weight is loaded."""

import shutil

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_embed import load_run
from robot_embed.config.models import EncoderConfig
from robot_embed.config.training import RunConfig
from robot_embed.errors import InputError
from robot_embed.training import train

FUZZ = settings(
    max_examples=80,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
FILES = ["model.safetensors", "optimizer.safetensors", "optimizer.json", "state.json"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, tiny_dataset):
    out = tmp_path_factory.mktemp("ckpt") / "run"
    config = RunConfig(
        stage="train",
        data=str(tiny_dataset),
        structure=EncoderConfig(),
        pose=EncoderConfig(target="pose"),
        steps=2,
        batch_size=32,
        eval_samples=32,
    )
    train(config, out, progress=False)
    return out


@FUZZ
@given(
    st.sampled_from(FILES),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=6),
    st.booleans(),
)
def test_damaged_checkpoint_files(tmp_path_factory, run_dir, name, edits, truncate):
    copy = tmp_path_factory.mktemp("fuzz") / "run"
    shutil.copytree(run_dir, copy)
    path = copy / "checkpoint" / name
    original = path.read_bytes()
    data = bytearray(original)
    for position, value in edits:
        data[position % len(data)] = value
    if truncate:
        data = data[: edits[0][0] % len(data)]
    path.write_bytes(bytes(data))
    try:
        loaded = load_run(copy, "cpu")
    except InputError:
        return
    assert bytes(data) == original
    reference = load_run(run_dir, "cpu").model.state_dict()
    for key, value in loaded.model.state_dict().items():
        assert torch.equal(value, reference[key])
