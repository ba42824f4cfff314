import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from robot_embed.config.data import GenerateConfig
from robot_embed.data import generate_dataset, load_dataset
from robot_embed.data.generate import MIN_ACCEPTANCE, make_structures, plan_shards
from robot_embed.data.poses import accept_poses
from robot_embed.data.schema import SCHEMAS
from robot_embed.kinematics import TreeGroup, forward_kinematics
from robot_embed.kinematics.collision import CollisionPairs
from robot_embed.kinematics.fk import matrix_to_quaternion
from robot_embed.robots import reacher
from tests.conftest import TINY, pybullet_data_path

SPATIAL = GenerateConfig(
    family="arm", joints=(3, 5), robots_per_joint=3, poses_per_robot=30, seed=2
)


def _data_bytes(path):
    return {
        p.relative_to(path).as_posix(): p.read_bytes()
        for p in sorted(path.rglob("*"))
        if p.is_file() and p.name != "manifest.json"
    }


def test_layout_and_schema(tiny_dataset):
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    assert manifest["complete"] and manifest["n_poses"] == 2 * 6 * 40
    assert manifest["poses_per_size"] == {"2": 240, "3": 240} and manifest["layout"] == "spatial"
    assert sorted((tiny_dataset / "urdf").iterdir())[0].suffix == ".urdf"
    # The paper's reachers are stored as every robot is: spatial trees turning about z.
    structures = pq.read_table(tiny_dataset / "structures.parquet")
    assert structures.schema.equals(SCHEMAS["spatial"][0], check_metadata=False)
    assert set(structures.column("family").to_pylist()) == {"reacher"}
    poses = pq.read_table(next((tiny_dataset / "poses").iterdir()))
    assert poses.column_names == [
        "structure_id",
        "joint_positions",
        "ee_xyz",
        "ee_quat_wxyz",
        "split",
    ]
    assert poses.schema.metadata[b"robot_embed.generation"] == manifest["generation"].encode()
    # The stored rotation is the EE's heading about z, exactly as the FK gives it.
    data = load_dataset(tiny_dataset, dtype=torch.float64)
    assert data.layout == "planar" and data.ee_quaternion is None  # the paper's model: (x, y)
    row = poses.slice(0, 1).to_pylist()[0]
    tree = data.trees[row["structure_id"]]
    frames = forward_kinematics(tree, torch.tensor([row["joint_positions"]], dtype=torch.float64))
    quaternion = matrix_to_quaternion(frames.rotation[0, tree.primary_end_effector])
    stored = torch.tensor(row["ee_quat_wxyz"], dtype=torch.float64)
    assert torch.allclose(quaternion, stored, atol=1e-12)


def test_a_schema_2_planar_dataset_reads_as_the_same_tensors(tmp_path):
    """A dataset written before schema 3, in the reachers' planar layout (a copy made by
    an earlier release, same settings as a fresh one here), loads into the same robots,
    splits and layout as the same generation written today, and into exact poses. (Its
    poses are that release's IK answers; today's come from the planar kernel inside the
    one IK loop, which stops and restarts as the spatial one does.)"""
    old = load_dataset(Path(__file__).parent / "planar_v2", dtype=torch.float64)
    assert old.manifest["schema_version"] == 2 and old.manifest["layout"] == "planar"
    config = GenerateConfig.from_json(old.manifest["config"])
    generate_dataset(tmp_path / "again", config, 1)
    new = load_dataset(tmp_path / "again", dtype=torch.float64)
    assert old.layout == new.layout == "planar" and old.families == new.families
    for key in ("pose_structure", "pose_test", "structure_test"):
        assert torch.equal(getattr(old, key), getattr(new, key)), key
    for data in (old, new):  # each pose's EE lies where today's FK puts it
        for row, structure in enumerate(data.pose_structure.tolist()):
            tree = data.trees[structure]
            q = data.joint_positions[row : row + 1, : tree.n_joints]
            ee = forward_kinematics(tree, q).position[0, tree.primary_end_effector]
            torch.testing.assert_close(ee, data.ee_position[row, 0], atol=1e-9, rtol=0)
    for a, b in zip(old.trees, new.trees, strict=True):
        assert np.array_equal(a.origin_xyz, b.origin_xyz) and np.array_equal(a.axis, b.axis)
        assert np.array_equal(a.joint_lower, b.joint_lower) and a.is_planar and b.is_planar
    # It is read, never repaired in place: its shards are of the older schema.
    copy = tmp_path / "old"
    shutil.copytree(Path(__file__).parent / "planar_v2", copy)
    with pytest.raises(ValueError, match="schema-2 dataset: it reads as it is"):
        generate_dataset(copy, config, 1)
    assert load_dataset(copy).n_poses == old.n_poses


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
        assert torch.equal(pos[:, group.ee, :2], data.ee[rows])
        assert torch.all(q > -np.pi) and torch.all(q <= np.pi)
        assert torch.all(q[:, 1:].abs() <= np.radians(170) + 1e-12)
        pairs = CollisionPairs.from_trees(group.trees, 0.01)
        if pairs.valid.shape[1]:
            assert pairs.distances(pos).where(pairs.valid[robot], torch.inf).min() >= 0.02
    test_fraction = data.pose_test.double().mean().item()
    assert 0.12 < test_fraction < 0.28


def test_acceptance_rule_on_hand_made_poses():
    """Each clause of the rule rejects the pose that breaks it, and only that pose."""
    tree = reacher([0.3, 0.3, 0.3], joint_limit=np.radians(170))
    group = TreeGroup.from_trees([tree])
    config = GenerateConfig(tolerance=1e-6, capsule_radius=0.01)
    q = torch.tensor(
        [
            [0.5, 0.3, -0.2],  # good
            [0.5, 0.3, -0.2],  # good, but its target is 2e-6 m away: IK missed
            [0.5, 3.0, -0.2],  # joint 1 past its 170° limit (and nothing else wrong)
            [0.0, np.pi - 0.05, np.pi - 0.05],  # folded: links 1 and 3 overlap
        ],
        dtype=torch.float64,
    )
    robot = torch.zeros(4, dtype=torch.long)
    targets = group.positions(robot, q)[:, group.ee, :2].clone()
    targets[1, 0] += 2e-6
    targets[3] = group.positions(robot, q)[3, group.ee, :2]
    kept, ee, _ = accept_poses(
        group, CollisionPairs.from_trees([tree], 0.01), robot, q, targets, config
    )
    assert kept.tolist() == [True, False, False, False]
    assert torch.equal(ee[:, 0, :2], group.positions(robot, q)[:, group.ee, :2])
    loose = dataclasses.replace(config, tolerance=1e-5)
    kept, _, _ = accept_poses(
        group, CollisionPairs.from_trees([tree], 0.01), robot, q, targets, loose
    )
    assert kept.tolist() == [True, True, False, False]


def test_acceptance_rule_on_hand_made_poses_of_a_spatial_robot_with_several_ees():
    """The same per row for every EE of a real robot with mimic fingers: one EE missed
    rejects its row only; a joint past its limit is rejected though FK matches."""
    from robot_embed.robots import read_urdf

    tree = read_urdf(pybullet_data_path() / "franka_panda/panda.urdf")
    group = TreeGroup.from_trees([tree])
    assert group.has_mimic and len(tree.end_effectors) > 1
    config = GenerateConfig(tolerance=1e-6, capsule_radius=0.01)
    good = torch.tensor([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8, 0.02], dtype=torch.float64)
    q = good.repeat(4, 1)
    q[3, 0] = 3.0  # past the first joint's 2.8973 rad limit; the arm only turns about z
    robot = torch.zeros(4, dtype=torch.long)
    targets = group.fk(robot, q).position[:, group.end_effectors].clone()
    targets[1, -1, 2] += 2e-6  # the last EE missed by 2e-6 m, the others exact
    targets[2, :2, 0] += 8e-7  # two EEs each within the tolerance (not the two together)
    pairs = CollisionPairs.from_trees([tree], 0.01)
    kept, ee, rotation = accept_poses(group, pairs, robot, q, targets, config)
    assert kept.tolist() == [True, False, True, False]
    frames = group.fk(robot, q)
    assert torch.equal(ee, frames.position[:, group.end_effectors])
    assert rotation is not None and torch.equal(rotation, frames.rotation[:, group.end_effectors])


def test_same_flags_same_bytes_whatever_workers(tmp_path, tiny_dataset):
    other = tmp_path / "w2"
    generate_dataset(other, TINY, workers=2)
    assert _data_bytes(other) == _data_bytes(tiny_dataset)


def test_spatial_family_bytes_whatever_workers_and_exact(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    generate_dataset(one, SPATIAL, workers=1)
    generate_dataset(two, SPATIAL, workers=2)
    assert _data_bytes(one) == _data_bytes(two)
    data = load_dataset(one, dtype=torch.float64)
    assert data.layout == "spatial" and data.ee_quaternion is not None
    from robot_embed.kinematics import forward_kinematics

    for s, tree in enumerate(data.trees):
        rows = data.pose_structure == s
        frames = forward_kinematics(tree, data.joint_positions[rows, : tree.n_joints])
        ees = torch.tensor(tree.end_effectors.tolist())
        assert torch.equal(frames.position[:, ees], data.ee_position[rows, : len(ees)])
    structures = pq.read_table(one / "structures.parquet")
    assert {"joint_names", "joint_types", "ee_links"} <= set(structures.column_names)
    poses = pq.read_table(next((one / "poses").iterdir()))
    assert poses.column_names == [
        "structure_id",
        "joint_positions",
        "ee_xyz",
        "ee_quat_wxyz",
        "split",
    ]


@pytest.mark.parametrize("family", ["hand", "legged"])
def test_branching_families_generate(tmp_path, family):
    config = GenerateConfig(family=family, chains=(2, 4), robots_per_joint=2, poses_per_robot=20)
    manifest = generate_dataset(tmp_path / family, config)
    data = load_dataset(tmp_path / family)
    assert manifest["n_poses"] == 80 and int(data.n_ee.max()) == 4
    assert all(not t.is_chain and t.joint_types[0] == 0 for t in data.trees)


def test_workspace_sampling_of_spatial_arms_and_user_urdfs(tmp_path):
    kuka = str(pybullet_data_path() / "kuka_iiwa/model.urdf")
    config = GenerateConfig(urdf=(kuka,), poses_per_robot=40, poses="workspace")
    generate_dataset(tmp_path / "kuka", config)
    data = load_dataset(tmp_path / "kuka", dtype=torch.float64)
    assert data.trees[0].name == "kuka_iiwa/model" and data.n_poses == 40
    structures = pq.read_table(tmp_path / "kuka" / "structures.parquet")
    assert structures.column("joint_names").to_pylist()[0] == [
        f"lbr_iiwa_joint_{i}" for i in range(1, 8)
    ]
    assert structures.column("ee_links").to_pylist()[0] == ["lbr_iiwa_link_7"]


def test_user_urdf_edit_is_another_generation(tmp_path):
    urdf = tmp_path / "arm.urdf"
    shutil.copy(pybullet_data_path() / "kuka_iiwa/model.urdf", urdf)
    config = GenerateConfig(urdf=(str(urdf),), poses_per_robot=10)
    generate_dataset(tmp_path / "d", config)
    urdf.write_text(urdf.read_text().replace('xyz="0 0 0.1575"', 'xyz="0 0 0.2"'))
    generate_dataset(tmp_path / "d", config)  # the same flags: the new file is regenerated
    data = load_dataset(tmp_path / "d")
    assert abs(float(data.trees[0].origin_xyz[0, 2]) - 0.2) < 1e-12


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


def _flip(path, offset=200):
    data = bytearray(path.read_bytes())
    data[offset : offset + 8] = bytes(b ^ 0xFF for b in data[offset : offset + 8])
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "damage",
    [
        lambda out: _flip(out / "poses/part-00001.parquet"),
        lambda out: (out / "poses/part-00000.parquet").write_bytes(
            (out / "poses/part-00000.parquet").read_bytes()[:300]
        ),
        lambda out: (out / "urdf/2.urdf").write_text("<robot name='edited'/>"),
        lambda out: _flip(out / "structures.parquet", 100),
        lambda out: (out / "poses/part-00001.parquet").unlink(),
    ],
    ids=["flipped-bytes", "truncated", "edited-urdf", "flipped-structures", "missing-shard"],
)
def test_the_prescribed_fix_repairs_damage_byte_for_byte(tmp_path, tiny_dataset, damage):
    out = tmp_path / "damaged"
    shutil.copytree(tiny_dataset, out)
    damage(out)
    with pytest.raises(ValueError, match=r"robot-embed generate --out"):
        load_dataset(out)
    generate_dataset(out)  # what the message prescribes: `generate --out DIR`, its own settings
    load_dataset(out)
    assert _data_bytes(out) == _data_bytes(tiny_dataset)


def test_a_shard_of_another_generation_is_never_accepted(tmp_path, tiny_dataset):
    other = tmp_path / "other"
    generate_dataset(other, dataclasses.replace(TINY, seed=4))
    out = tmp_path / "mixed"
    shutil.copytree(tiny_dataset, out)
    shutil.copy(other / "poses/part-00000.parquet", out / "poses/part-00000.parquet")
    # Even with the journal rewritten to the foreign bytes, the shard names its generation.
    manifest = json.loads((out / "manifest.json").read_text())
    from robot_embed.io import sha256_file

    manifest["files"]["poses/part-00000.parquet"] = sha256_file(out / "poses/part-00000.parquet")
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="another generation"):
        load_dataset(out)
    generate_dataset(out)
    assert _data_bytes(out) == _data_bytes(tiny_dataset)


def test_nan_values_in_a_rehashed_shard_are_refused(tmp_path, tiny_dataset):
    out = tmp_path / "nan"
    shutil.copytree(tiny_dataset, out)
    path = out / "poses/part-00000.parquet"
    table = pq.read_table(path)
    angles = table.column("joint_positions").combine_chunks()
    values = angles.flatten().to_numpy().copy()
    values[3] = np.nan
    fixed = pa.ListArray.from_arrays(angles.offsets, pa.array(values))
    table = table.set_column(1, "joint_positions", fixed)
    pq.write_table(table, path)
    manifest = json.loads((out / "manifest.json").read_text())
    from robot_embed.io import sha256_file

    manifest["files"]["poses/part-00000.parquet"] = sha256_file(path)
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="NaN|another generation"):
        load_dataset(out)


def test_other_flags_are_refused(tiny_dataset):
    with pytest.raises(ValueError, match=r"differs in: seed"):
        generate_dataset(tiny_dataset, dataclasses.replace(TINY, seed=4))


def test_foreign_directory_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a robot-embed dataset"):
        generate_dataset(tmp_path, TINY)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"joints": (0,)}, r"--joints in \[1, 64\]"),
        ({"ik": "ikfast"}, "unknown --ik"),
        ({"link_length": (0.4, 0.1)}, "0 < LOW <= HIGH"),
        ({"link_length": (0.1, float("inf"))}, "--link-length"),
        ({"test_fraction": 1.0}, "test-fraction"),
        ({"poses_per_robot": 0}, "--poses-per-robot >= 1"),
        ({"robots_per_joint": 0}, "--robots-per-joint >= 1"),
        ({"tolerance": float("nan")}, "--tolerance"),
        ({"capsule_radius": -1.0}, "--capsule-radius"),
        ({"family": "arm", "link_length": (0.1, 0.4)}, "applies to the reacher family"),
        ({"family": "hand", "joints": (3,)}, "--joints applies"),
        ({"family": "urdf"}, "needs robots"),
        ({"ee": ("tip",)}, "--ee picks"),
        ({"poses": "joint"}, "samples poses by IK"),
    ],
)
def test_config_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        GenerateConfig(**changes)


@pytest.mark.parametrize(
    "changes",
    [{"joints": (2, 40)}, {"capsule_radius": 0.5}],
    ids=["forty-joints", "huge-capsules"],
)
def test_impossible_requests_are_refused_before_any_write(tmp_path, changes):
    config = dataclasses.replace(TINY, **changes)
    start = time.perf_counter()
    with pytest.raises(ValueError, match="pass the acceptance rule"):
        generate_dataset(tmp_path / "never", config)
    assert not (tmp_path / "never").exists()
    assert time.perf_counter() - start < 60
    assert MIN_ACCEPTANCE > 0


def test_one_joint_reachers_are_possible(tmp_path):
    manifest = generate_dataset(tmp_path / "one", dataclasses.replace(TINY, joints=(1,)))
    assert manifest["n_poses"] == 6 * 40


def test_heldout_robots():
    config = dataclasses.replace(TINY, heldout_robot_fraction=0.5)
    _, split, _, _ = make_structures(config)
    assert 0 < (split == "test").sum() < len(split)


_GENERATE = [
    sys.executable,
    "-m",
    "robot_embed",
    "generate",
    "--joints",
    "4",
    "--robots-per-joint",
    "1000",
    "--poses-per-robot",
    "1000",
    "--workers",
    "2",
]


def _children(pid):
    result = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return [int(p) for p in result.stdout.split()]


def _cmdline(pid):
    with open(f"/proc/{pid}/cmdline") as handle:
        return handle.read()


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as handle:
        return handle.read().split()[2] != "Z"


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_die_with_their_parent(tmp_path, sig):
    parent = subprocess.Popen(
        [*_GENERATE, "--out", str(tmp_path / "d")], stderr=subprocess.PIPE, text=True
    )
    workers: list[int] = []
    deadline = time.time() + 60
    while time.time() < deadline and len(workers) < 2:
        time.sleep(0.2)
        workers = [p for p in _children(parent.pid) if "spawn_main" in _cmdline(p)]
    assert len(workers) >= 2, "the workers never started"
    parent.send_signal(sig)
    _, stderr = parent.communicate(timeout=60)
    if sig == signal.SIGTERM:
        assert parent.returncode == 130
        lines = stderr.strip().splitlines()
        assert lines[-1].startswith("robot-embed: interrupted; resume with: robot-embed generate")
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.2)
    assert not any(_alive(w) for w in workers)


def test_the_design_screen_redraws_robots_whose_capsules_always_touch():
    """A design whose links are shorter than the capsules collides in every pose; the
    collision check drops such pairs as "always in collision", so the screen must refuse
    the design itself (as the pilot does), or the generation stops on it later."""
    from robot_embed.data.poses import per_robot_acceptance
    from robot_embed.robots.families import random_arm

    rng = np.random.default_rng(3)
    arm = random_arm(4, rng, "arm")
    tiny = dataclasses.replace(arm, name="tiny", origin_xyz=arm.origin_xyz * 1e-3)
    config = GenerateConfig(family="arm", robots_per_joint=1, poses_per_robot=10)
    rates = per_robot_acceptance([arm, tiny], config, torch.Generator().manual_seed(0))
    assert rates[0] > 0.5 and rates[1] == 0.0
