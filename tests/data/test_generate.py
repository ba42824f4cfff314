import dataclasses
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from robot_embed.data import GenerateConfig, generate_dataset, load_dataset
from robot_embed.data.generate import plan_shards
from robot_embed.kinematics import TreeGroup, self_collides
from tests.conftest import TINY


def _data_bytes(path):
    return {p.relative_to(path).as_posix(): p.read_bytes() for p in sorted(path.rglob("*.parquet"))}


def test_layout_and_schema(tiny_dataset):
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    assert manifest["complete"] and manifest["n_poses"] == 2 * 6 * 40
    assert manifest["poses_per_joint_count"] == {"2": 240, "3": 240}
    assert sorted((tiny_dataset / "urdf").iterdir())[0].suffix == ".urdf"
    structures = pq.read_table(tiny_dataset / "structures.parquet")
    assert structures.column_names[:7] == [
        "structure_id",
        "n_joints",
        "parents",
        "link_lengths",
        "link_angles",
        "joint_lower",
        "joint_upper",
    ]
    poses = pq.read_table(next((tiny_dataset / "poses").iterdir()))
    assert poses.column_names == ["structure_id", "joint_angles", "ee_x", "ee_y", "split"]


def test_every_pose_is_exact_within_limits_and_collision_free(tiny_dataset):
    data = load_dataset(tiny_dataset, dtype=torch.float64)
    for n in (2, 3):
        ids = [i for i, t in enumerate(data.trees) if t.n_joints == n]
        group = TreeGroup.from_trees([data.trees[i] for i in ids])
        local = {sid: k for k, sid in enumerate(ids)}
        rows = torch.nonzero(data.n_joints[data.pose_structure] == n).squeeze(-1)
        robot = torch.tensor([local[int(s)] for s in data.pose_structure[rows]])
        q = data.joint_angles[rows, :n]
        pos = group.positions(robot, q)
        # Stored EE is the FK of the stored angles.
        assert torch.equal(pos[:, group.ee], data.ee[rows])
        assert torch.all(q > -np.pi) and torch.all(q <= np.pi)
        assert torch.all(q[:, 1:].abs() <= np.radians(170) + 1e-12)
        assert not self_collides(pos, group.trees[0].parents, 0.01).any()
    test_fraction = data.pose_test.double().mean().item()
    assert 0.12 < test_fraction < 0.28


def test_same_flags_same_bytes_whatever_workers(tmp_path, tiny_dataset):
    other = tmp_path / "w2"
    generate_dataset(other, TINY, workers=2)
    assert _data_bytes(other) == _data_bytes(tiny_dataset)


def test_resume_finishes_only_missing_shards(tmp_path, tiny_dataset):
    out = tmp_path / "resume"
    generate_dataset(out, TINY, workers=1)
    shards = sorted((out / "poses").iterdir())
    assert len(shards) == len(plan_shards(TINY))
    kept_mtime = shards[0].stat().st_mtime_ns
    shards[-1].unlink()
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["complete"] = False
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="did not finish"):
        load_dataset(out)
    generate_dataset(out, TINY, workers=1)
    assert shards[0].stat().st_mtime_ns == kept_mtime  # not recomputed
    assert _data_bytes(out) == _data_bytes(tiny_dataset)
    assert not list(out.rglob("*.tmp"))


def test_other_flags_are_refused(tiny_dataset):
    with pytest.raises(ValueError, match=r"differs in: seed"):
        generate_dataset(tiny_dataset, dataclasses.replace(TINY, seed=4))


def test_foreign_directory_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a robot-embed dataset"):
        generate_dataset(tmp_path, TINY)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("joints", (0,), "joint counts"),
        ("ik", "ikfast", "unknown --ik"),
        ("link_length", (0.4, 0.1), "0 < LOW <= HIGH"),
        ("test_fraction", 1.0, "test-fraction"),
    ],
)
def test_config_validation(field, value, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(GenerateConfig(), **{field: value})


def test_heldout_robots(tiny_dataset):
    config = dataclasses.replace(TINY, heldout_robot_fraction=0.5)
    from robot_embed.data.generate import make_structures

    _, split = make_structures(config)
    assert 0 < (split == "test").sum() < len(split)
