"""The spatial commands end to end (ik, embed, train --init), as a user runs them."""

import csv
import json
import re

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from robot_embed.kinematics.fk import matrix_to_quaternion
from robot_embed.kinematics.table import forward_kinematics
from robot_embed.robots import read_urdf
from robot_embed.robots.real import pybullet_data_path
from tests.cli.test_commands import assert_one_line_error, run
from tests.conftest import random_positions

KUKA = str(pybullet_data_path() / "kuka_iiwa/model.urdf")
A1 = str(pybullet_data_path() / "a1/a1.urdf")


def _reachable(path: str, seed: int, count: int = 1) -> list[list[list[float]]]:
    """EE poses (x y z qw qx qy qz per EE) of random joint positions within the limits."""
    robot = read_urdf(path)
    q = random_positions(robot, count, np.random.default_rng(seed))
    frames = forward_kinematics(robot, q)
    ee = list(robot.end_effectors)
    position, rotation = frames.position[:, ee], matrix_to_quaternion(frames.rotation[:, ee])
    return torch.cat([position, rotation], -1).tolist()


@pytest.mark.parametrize(
    ("run_name", "init"), [("tree", "model"), ("mixture", "model"), ("tree", "random")]
)
def test_ik_solves_a_real_arm_to_a_micrometre(spatial_runs, run_name, init):
    (target,) = _reachable(KUKA, 0)
    seeded = ["--run", str(spatial_runs / run_name)] if init == "model" else []
    args = ["ik", KUKA, *seeded, "--init", init, "--json"]
    result = run(*args, "--target", *(f"{v:.12g}" for v in target[0]))
    assert result.returncode == 0, result.stderr
    record = json.loads(result.stdout)
    assert record["solved"] and record["residual_m"] <= 1e-6
    assert record["angle_residual_rad"] <= 1e-6
    robot = read_urdf(KUKA)
    assert list(record["joint_positions"]) == list(robot.dof_names)


def test_ik_keeps_the_targets_full_precision(spatial_runs, tmp_path):
    """A robot without spare DOF reaches full-pose targets given to 17 digits to the
    refinement's 1e-8 only if the CLI does not round them to float32 on the way (rounded,
    one of these three stops at 2.5e-8 m)."""
    path = str(pybullet_data_path() / "TwoJointRobot_wo_fixedJoints.urdf")
    targets = [_reachable(path, seed)[0][0] for seed in (2, 3, 4)]
    file = tmp_path / "targets.csv"
    with file.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow([f"ee0_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")])
        writer.writerows(targets)
    args = ["ik", path, "--json", "--targets", str(file)]
    result = run(*args)
    assert result.returncode == 0, result.stderr
    records = json.loads(result.stdout)  # one document: a list for --targets
    assert len(records) == 3
    assert max(r["residual_m"] for r in records) <= 1e-8
    assert max(r["angle_residual_rad"] for r in records) <= 1e-8


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("", "cannot be read"),
        ("ee0_x,ee0_y,ee0_z\n", "holds no targets"),
        ("a,b\n1,2\n", "do not use: a, b"),
    ],
)
def test_ik_refuses_empty_and_foreign_target_files(spatial_runs, tmp_path, text, needle):
    path = tmp_path / "targets.csv"
    path.write_text(text)
    result = run("ik", KUKA, "--targets", str(path))
    assert_one_line_error(result, needle)


def test_ik_takes_one_target_per_ee_and_many_from_a_file(spatial_runs, tmp_path):
    targets = _reachable(A1, 1, count=3)
    ees = len(targets[0])
    assert ees == 4
    columns = [f"ee{k}_{c}" for k in range(ees) for c in ("x", "y", "z")]
    path = tmp_path / "targets.csv"
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        writer.writerows([[v for t in row for v in t[:3]] for row in targets])
    args = ["ik", A1, "--json", "--targets", str(path)]
    result = run(*args)
    assert result.returncode == 0, result.stderr
    records = json.loads(result.stdout)  # one document: a list for --targets
    assert len(records) == 3 and all(r["residual_m"] <= 1e-6 for r in records)
    one_short = run("ik", A1, "--target", "0.1", "0", "0")
    assert_one_line_error(one_short, "4 end effector(s)")
    assert "--ee LINK" in one_short.stderr
    path.write_text("ee0_x,ee0_y,ee0_z\n0.1,0,0\n")  # a file of the first EE alone
    first_only = run("ik", A1, "--targets", str(path))
    assert_one_line_error(first_only, "needs the columns ee1_x")
    assert "--ee LINK" in first_only.stderr


def test_inspect_writes_full_pose_targets_that_ik_solves(spatial_runs, tmp_path):
    path = tmp_path / "feet.csv"
    written = run("inspect", A1, "--poses", "3", "--seed", "5", "--out", str(path))
    assert written.returncode == 0, written.stderr
    feet = re.search(r"wrote 3 targets \(of ([^)]*)\)", written.stderr)
    assert feet is not None and len(feet[1].split(", ")) == 4, written.stderr
    args = ["ik", A1, "--json", "--targets", str(path)]
    result = run(*args)
    assert result.returncode == 0, result.stderr
    records = json.loads(result.stdout)  # one document: a list for --targets
    assert len(records) == 3 and all(r["solved"] for r in records)  # 4 feet, full poses
    assert_one_line_error(run("inspect", A1, "--poses", "3"), "go together")


@pytest.mark.parametrize(
    ("columns", "needle"),
    [
        # part of a quaternion must not be solved (and reported) as a position-only target
        (("ee0_x", "ee0_y", "ee0_z", "ee0_qw", "ee0_qx"), "add ee0_qy, ee0_qz"),
        # an EE the robot does not have
        (("ee0_x", "ee0_y", "ee0_z", "ee1_x", "ee1_y", "ee1_z"), "do not use: ee1_x"),
        (("ee0_x", "ee0_y", "ee0_z", "ee0_rw"), "do not use: ee0_rw"),
        (("ee0_x", "ee0_y", "ee0_z", "ee0_x"), "ee0_x more than once"),
    ],
)
def test_ik_refuses_target_columns_it_would_not_use(spatial_runs, tmp_path, columns, needle):
    path = tmp_path / "targets.csv"
    path.write_text(",".join(columns) + "\n" + ",".join(["0.1"] * len(columns)) + "\n")
    result = run("ik", KUKA, "--targets", str(path))
    assert_one_line_error(result, needle)


def test_ik_json_is_standard_json_when_a_residual_overflows(spatial_runs):
    args = ["ik", KUKA, "--json"]
    result = run(*args, "--target", "1e308", "-1e308", "1e308")
    assert result.returncode == 1, result.stderr  # not solved
    assert "Infinity" not in result.stdout and "NaN" not in result.stdout
    record = json.loads(result.stdout)
    assert record["solved"] is False and record["residual_m"] is None


def test_ik_says_how_far_an_unreached_target_is_and_exits_1(tmp_path):
    path = tmp_path / "targets.csv"
    path.write_text("ee0_x,ee0_y,ee0_z\n0.3,0.2,0.6\n3.0,0.0,0.5\n")
    result = run("ik", KUKA, "--targets", str(path))
    assert result.returncode == 1
    assert result.stdout.strip().splitlines()[-1] == "1/2 solved"
    last = result.stderr.strip().splitlines()[-1]
    assert "1 of 2 target(s) not solved" in last
    assert "target 2 is 3.041 m from the base and the robot reaches at most 1.261 m" in last


@pytest.mark.parametrize(
    ("target", "needle"),
    [
        (("1", "2"), "expected 3 finite numbers"),
        (("nan", "0", "0"), "expected 3 finite numbers"),
        (("0", "0", "0", "0", "0", "0", "0"), "zero length"),
        (("a", "b", "c"), "expected numbers"),
    ],
)
def test_ik_refuses_bad_targets_in_one_line(spatial_runs, target, needle):
    result = run("ik", KUKA, "--target", *target)
    assert_one_line_error(result, needle)


def test_a_planar_run_refuses_to_seed_a_spatial_robot(runs_planar):
    """The paper's planar model knows arms in the plane: asked to seed the KUKA it says so
    in one line instead of guessing; random starts need no model and solve the pose."""
    (target,) = _reachable(KUKA, 5)
    args = ["ik", KUKA, "--json", "--target"]
    seeded = [*args[:-1], "--run", str(runs_planar), "--init", "model", "--target"]
    refused = run(*seeded, *(f"{v:.12g}" for v in target[0]))
    assert_one_line_error(refused, "planar (paper) run: it cannot answer IK for")
    solved = run(*args, *(f"{v:.12g}" for v in target[0]))
    assert solved.returncode == 0 and json.loads(solved.stdout)["solved"]


@pytest.fixture(scope="module")
def runs_planar(tmp_path_factory, tiny_dataset):
    out = tmp_path_factory.mktemp("planar") / "run"
    args = ["train", "--data", str(tiny_dataset), "--out", str(out), "--steps", "2"]
    assert run(*args, "--batch-size", "16", "--eval-samples", "16").returncode == 0
    return out


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_embed_writes_one_row_per_robot(spatial_runs, tmp_path, suffix):
    out = tmp_path / f"z{suffix}"
    result = run("embed", KUKA, A1, "--run", str(spatial_runs / "tree"), "--out", str(out))
    assert result.returncode == 0, result.stderr
    if suffix == ".parquet":
        table = pq.read_table(out)
        assert table.column_names == ["robot", "embedding"]
        z = np.asarray(table.column("embedding").to_pylist())
    else:
        with out.open() as handle:
            rows = list(csv.DictReader(handle))
        z = np.asarray([[float(v) for v in r["embedding"].split()] for r in rows])
    assert z.shape == (2, 8) and np.isfinite(z).all()
    assert not np.allclose(z[0], z[1]), "an arm and a quadruped should not embed alike"
    assert result.stdout.count("DOF") == 2


def test_embed_refuses_an_unknown_output_format_before_writing(spatial_runs, tmp_path):
    out = tmp_path / "z.xlsx"
    result = run("embed", KUKA, "--run", str(spatial_runs / "tree"), "--out", str(out))
    assert_one_line_error(result, ".parquet or .csv")
    assert not out.exists()


def test_finetuning_starts_from_the_run_and_takes_its_architecture(
    spatial_runs, spatial_dataset, tmp_path
):
    from safetensors.torch import load_file

    base = ["train", "--data", str(spatial_dataset), "--batch-size", "16", "--eval-samples", "16"]
    tree = str(spatial_runs / "tree")
    out = tmp_path / "tuned"
    tuned = run(*base, "--steps", "1", "--lr", "1e-7", "--init", tree, "--out", str(out))
    assert tuned.returncode == 0, tuned.stderr
    start = load_file(str(spatial_runs / "tree" / "checkpoint" / "model.safetensors"))
    after = load_file(str(out / "checkpoint" / "model.safetensors"))
    assert start.keys() == after.keys()
    moved = max(float((start[k] - after[k]).abs().max()) for k in start)
    assert 0 < moved < 1e-5, "one step at lr 1e-7 from the trained weights"
    for flag in (["--hidden-dim", "32"], ["--fk-features"]):
        other = run(*base, *flag, "--init", tree, "--out", str(tmp_path / "x"))
        assert_one_line_error(other, f"drop {flag[0]}")
        assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    ("flag", "value", "needle"),
    [
        ("--init", "learned", "--init"),
        ("--restarts", "-1", "--restarts"),
        ("--descent-steps", "-3", "--descent-steps"),
        ("--run", "runs/any", "add --init model"),  # random starts need no trained run
    ],
)
def test_ik_refuses_bad_solver_flags_in_one_line(flag, value, needle):
    (target,) = _reachable(KUKA, 0)
    result = run("ik", KUKA, flag, value, "--target", *(f"{v:.12g}" for v in target[0]))
    assert_one_line_error(result, needle)


@pytest.mark.parametrize("flag", [["--ik-hypotheses", "4"], ["--fk-features"]])
def test_train_refuses_tree_head_options_without_a_spatial_tree_model(tiny_dataset, tmp_path, flag):
    out = tmp_path / "run"
    result = run("train", "--data", str(tiny_dataset), "--out", str(out), *flag)
    assert_one_line_error(result, "spatial tree model")
    assert not out.exists()


def test_train_fine_tunes_the_shipped_run_by_name(spatial_dataset, tmp_path):
    out = tmp_path / "tuned"
    args = ["--steps", "2", "--batch-size", "16", "--eval-samples", "16"]
    result = run(
        "train", "--data", str(spatial_dataset), "--out", str(out), "--init", "shipped", *args
    )
    assert result.returncode == 0, result.stderr
    config = json.loads((out / "config.json").read_text())
    assert config["init_run"].endswith("pretrained/spatial")
