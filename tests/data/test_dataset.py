import json
import shutil

import pytest
import torch

from robot_embed.data import load_dataset


def test_load_shapes_and_indices(tiny_dataset):
    data = load_dataset(tiny_dataset)
    assert data.n_poses == 480 and data.max_joints == 3 and data.layout == "planar"
    assert data.joint_angles.dtype == torch.float32 and data.joint_angles.is_contiguous()
    assert data.ee.shape == (480, 2) and data.ee_position.shape == (480, 1, 3)
    assert data.ee_quaternion is None and torch.all(data.ee_position[..., 2] == 0)
    two = data.n_joints[data.pose_structure] == 2
    assert torch.all(data.joint_angles[two, 2] == 0)  # zero padding
    train = data.pose_indices("train", "train")
    test = data.pose_indices("test", "all")
    assert len(set(train.tolist()) & set(test.tolist())) == 0
    held = data.pose_indices("all", "test")
    assert torch.all(data.structure_test[data.pose_structure[held]])


@pytest.fixture
def copy(tmp_path, tiny_dataset):
    target = tmp_path / "copy"
    shutil.copytree(tiny_dataset, target)
    return target


def test_truncated_shard(copy):
    shard = next((copy / "poses").iterdir())
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.raises(ValueError, match="truncated or edited"):
        load_dataset(copy)


def test_missing_file(copy):
    (copy / "structures.parquet").unlink()
    with pytest.raises(ValueError, match="structures.parquet is missing"):
        load_dataset(copy)


def _manifest(copy):
    return json.loads((copy / "manifest.json").read_text())


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: m.update(schema_version=99), "schema 99"),
        (lambda m: m.pop("generation"), "lacks a valid 'generation'"),
        (lambda m: m.update(layout="cubist"), "unknown layout"),
        (lambda m: m.update(files=[]), "lacks a valid 'files'"),
        (lambda m: m.update(complete=False), "did not finish"),
        (lambda m: m["files"].update({"poses/part-00009.parquet": "0" * 64}), "missing"),
    ],
)
def test_foreign_or_edited_manifest(copy, edit, message):
    manifest = _manifest(copy)
    edit(manifest)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=message):
        load_dataset(copy)


def test_not_a_dataset(copy, tmp_path):
    with pytest.raises(ValueError, match="no manifest.json"):
        load_dataset(tmp_path)
    (copy / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_dataset(copy)
    (copy / "manifest.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="foreign manifest"):
        load_dataset(copy)


def test_missing_directory(tmp_path):
    with pytest.raises(ValueError, match="no such dataset directory"):
        load_dataset(tmp_path / "nope")
