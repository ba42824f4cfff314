"""Property-based fuzzing of the dataset loader: a mutated manifest or data file is either
refused with the one-line InputError or, when the mutation changed nothing, loads the same
data; it never raises anything else and never loads altered data unseen."""

import json
import shutil

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_embed.data import load_dataset
from robot_embed.errors import InputError

FUZZ = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
FILES = ["manifest.json", "structures.parquet", "poses/part-00000.parquet", "urdf/0.urdf"]


@pytest.fixture(scope="module")
def reference(tiny_dataset):
    return load_dataset(tiny_dataset)


def _same(a, b) -> bool:
    return torch.equal(a.joint_positions, b.joint_positions) and torch.equal(
        a.ee_position, b.ee_position
    )


@FUZZ
@given(
    st.sampled_from(FILES),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=8),
    st.booleans(),
)
def test_mutated_files(tmp_path_factory, tiny_dataset, reference, name, edits, truncate):
    root = tmp_path_factory.mktemp("fuzz") / "d"
    shutil.copytree(tiny_dataset, root)
    path = root / name
    original = path.read_bytes()
    data = bytearray(original)
    for position, value in edits:
        data[position % len(data)] = value
    if truncate:
        data = data[: edits[0][0] % len(data)]
    path.write_bytes(bytes(data))
    try:
        loaded = load_dataset(root)
    except InputError:
        return
    assert bytes(data) == original or name == "manifest.json"
    assert _same(loaded, reference)  # what loads is the data that was generated


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 3),
    # No subnormals: a library built with -ffast-math (loaded by earlier tests) flushes them.
    st.floats(allow_nan=True, allow_subnormal=False),
    st.text(max_size=5),
    st.lists(st.integers(), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@FUZZ
@given(
    st.lists(
        st.tuples(st.sampled_from(["set", "delete", "config"]), st.text(max_size=12), _VALUES),
        min_size=1,
        max_size=5,
    )
)
def test_edited_manifests(tmp_path_factory, tiny_dataset, reference, edits):
    root = tmp_path_factory.mktemp("fuzz") / "d"
    shutil.copytree(tiny_dataset, root)
    manifest = json.loads((root / "manifest.json").read_text())
    keys = sorted(manifest)
    for kind, key, value in edits:
        target = (
            manifest["config"]
            if kind == "config" and isinstance(manifest.get("config"), dict)
            else manifest
        )
        name = key if key in target else keys[len(key) % len(keys)]
        if kind == "delete":
            target.pop(name, None)
        else:
            target[name] = value
    (root / "manifest.json").write_text(json.dumps(manifest))
    try:
        loaded = load_dataset(root)
    except InputError:
        return
    assert _same(loaded, reference)
