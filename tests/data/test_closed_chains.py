"""Closed-chain datasets: `--family linkage` writes assembled poses and the loops; older
datasets (no loop columns) still read, as trees."""

import pyarrow.parquet as pq
import pytest
import torch

from robot_embed.data import GenerateConfig, generate_dataset, load_dataset
from robot_embed.errors import InputError
from robot_embed.io import sha256_file
from robot_embed.kinematics.loops import loop_residual, passive, rest_positions, sweep
from robot_embed.kinematics.table import forward_kinematics

LINKAGE = GenerateConfig(
    family="linkage",
    linkages=("four_bar", "stewart", "parallel_gripper"),
    robots_per_joint=1,
    poses_per_robot=12,
    seed=1,
)


@pytest.fixture(scope="module")
def linkage_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "linkage"
    generate_dataset(out, LINKAGE, workers=1)
    return out


def test_linkage_poses_are_assembled_and_the_loops_stored(linkage_dataset):
    import json

    manifest = json.loads((linkage_dataset / "manifest.json").read_text())
    assert manifest["closed_chains"] == 3 and manifest["unassembled_dropped"] > 0  # Stewart legs
    data = load_dataset(linkage_dataset, dtype=torch.float64)
    assert sorted(set(data.families)) == ["four_bar", "parallel_gripper", "stewart"]
    for k, tree in enumerate(data.trees):
        assert tree.loops and tree.actuated is not None and passive(tree).any()
        # the loops' anchor leaves stored: one aimed EE, two for a gripper's two fingers
        assert tree.auxiliary is not None
        assert len(tree.aimed) == (2 if data.families[k] == "parallel_gripper" else 1)
        rows = torch.nonzero(data.pose_structure == k).squeeze(-1)
        q = data.joint_positions[rows, : tree.n_joints]
        assert float(loop_residual(tree, q).max()) < 1e-9  # closed, to the stored precision
        ee = forward_kinematics(tree, q).position[:, tree.end_effectors]
        stored = data.ee_position[rows, : len(tree.end_effectors)]
        assert float((ee - stored).abs().max()) < 1e-9
        if data.families[k] == "four_bar":  # the rest pose's branch: a sweep from it ends there
            actuated = ~torch.as_tensor(passive(tree))
            rest = torch.as_tensor(rest_positions(tree))[actuated]
            path = torch.linspace(0, 1, 49, dtype=torch.float64)[:, None]
            for pose in q:
                swept = sweep(tree, rest + (pose[actuated] - rest) * path).joint_positions[-1]
                assert torch.allclose(swept, pose, atol=1e-6)


def test_each_closed_chain_is_written_as_mjcf_with_its_loops(linkage_dataset):
    """URDF cannot say a loop: ``mjcf/<id>.xml`` reads back the stored robot, loops,
    inputs and rest pose, and MuJoCo's equality rows close at its stored poses, where it
    finds no contact (the poses are collision-free, and its links collide as the filter's)."""
    import mujoco
    import numpy as np

    from robot_embed.kinematics.loops import summary
    from robot_embed.robots.mjcf import qpos_from_joint_positions, read_mjcf

    data = load_dataset(linkage_dataset, dtype=torch.float64)
    for k, tree in enumerate(data.trees):
        path = linkage_dataset / "mjcf" / f"{k}.xml"
        back = read_mjcf(path)
        assert (back.n_nodes, len(back.loops)) == (tree.n_nodes, len(tree.loops))
        assert all(np.allclose(a.xyz, b.xyz) for a, b in zip(tree.loops, back.loops, strict=True))
        assert summary(back) | {"loops": 0} == summary(tree) | {"loops": 0}  # by their names
        assert np.allclose(rest_positions(back), rest_positions(tree), atol=1e-12)
        q = data.joint_positions[data.pose_structure == k, : tree.n_joints]
        model = mujoco.MjModel.from_xml_path(str(path))
        mj = mujoco.MjData(model)
        for row in qpos_from_joint_positions(back, q.numpy()):
            mj.qpos[:] = row
            mujoco.mj_forward(model, mj)
            equality = mj.efc_type[: mj.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
            assert equality.any() and np.abs(mj.efc_pos[: mj.nefc][equality]).max() < 1e-9
            assert mj.ncon == 0


def test_linkage_is_refused_with_workspace_poses():
    with pytest.raises(InputError, match="--poses joint"):
        GenerateConfig(family="linkage", poses="workspace")
    with pytest.raises(InputError, match="linkage"):
        GenerateConfig(family="linkage", linkages=("four_bar", "crane"))


@pytest.mark.parametrize("schema", [3, 4])
def test_a_dataset_of_an_older_schema_reads(spatial_dataset, linkage_dataset, schema, tmp_path):
    """A schema 3 dataset from before closed chains (no loop columns) reads, as trees, and
    a schema 4 one without auxiliary leaves (every leaf an aimed EE); neither is extended in
    place, since this version writes schema 5 (a schema 3 reader would drop coupling terms,
    a schema 4 one the auxiliary flags)."""
    import json
    import shutil

    made = spatial_dataset if schema == 3 else linkage_dataset
    old = tmp_path / "old"
    shutil.copytree(made, old)
    table = pq.read_table(old / "structures.parquet")
    kept = table.column_names[: -(3 if schema == 3 else 1)]
    pq.write_table(table.select(kept), old / "structures.parquet")
    manifest = json.loads((old / "manifest.json").read_text())
    manifest["files"]["structures.parquet"] = sha256_file(old / "structures.parquet")
    manifest["schema_version"] = manifest["config"]["schema_version"] = schema
    (old / "manifest.json").write_text(json.dumps(manifest))
    data, new = load_dataset(old), load_dataset(made)
    assert len(data.trees) == len(new.trees)
    assert [bool(t.loops) for t in data.trees] == [schema == 4 and bool(t.loops) for t in new.trees]
    assert all(t.auxiliary is None for t in data.trees)
    config = GenerateConfig.from_json(new.manifest["config"])
    with pytest.raises(InputError, match=f"schema-{schema} dataset: it reads as it is"):
        generate_dataset(old, config, workers=1)
