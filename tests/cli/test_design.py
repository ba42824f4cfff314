"""`robot-embed design` end to end, as a user runs it."""

import json

import pyarrow.parquet as pq
import pytest
import torch

from robot_embed.kinematics import forward_kinematics
from robot_embed.robots import read_mjcf, read_urdf
from robot_embed.robots.real import pybullet_data_path
from tests.cli.test_commands import assert_one_line_error, run
from tests.conftest import random_positions

SMALL = ("--dof", "4", "--budget", "24", "--population", "8", "--ik-restarts", "1")


@pytest.fixture(scope="module")
def targets(tmp_path_factory):
    """Positions the KUKA iiwa reaches, as a CSV file."""
    import numpy as np

    kuka = read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")
    q = random_positions(kuka, 6, np.random.default_rng(0))
    position = forward_kinematics(kuka, q).position[:, kuka.end_effectors[0]]
    path = tmp_path_factory.mktemp("task") / "targets.csv"
    rows = "\n".join(",".join(f"{v:.9f}" for v in row) for row in position.tolist())
    path.write_text("ee0_x,ee0_y,ee0_z\n" + rows + "\n")
    return path


def test_design_writes_the_best_arm_and_every_design(targets, tmp_path):
    out = tmp_path / "d"
    result = run("design", "--targets", targets, "--out", out, *SMALL, "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["evaluations"] == 24 and summary["dof"] == 4
    names = {p.name for p in out.iterdir()}
    assert names == {
        "best.urdf",
        "best.xml",
        "designs.parquet",
        "targets.csv",
        "design.json",
        "report.md",
        "report.html",
        "convergence.png",
        "best_design.png",
    }
    table = pq.read_table(out / "designs.parquet")
    assert table.num_rows == 24 and table.column("evaluation").to_pylist() == list(range(24))
    best = max(table.column("score").to_pylist())
    row = table.column("score").to_pylist().index(best)
    assert table.column("reached_fraction")[row].as_py() == summary["reached_fraction"]
    arm = read_urdf(out / "best.urdf")
    assert arm.n_joints == 4
    mjcf = read_mjcf(out / "best.xml")  # the same arm for MuJoCo
    q = torch.rand(16, arm.n_joints, dtype=torch.float64)
    ees = (mjcf.end_effectors.tolist(), arm.end_effectors.tolist())
    a, b = forward_kinematics(mjcf, q)[ees[0]], forward_kinematics(arm, q)[ees[1]]
    assert torch.allclose(a.position, b.position, atol=1e-9)
    assert "Pareto front" in (out / "report.md").read_text()
    again = run("design", "--targets", targets, "--out", out, *SMALL)
    assert_one_line_error(again, "not empty")


@pytest.mark.parametrize(
    ("text", "args", "needle"),
    [
        ("", (), "cannot be read"),
        ("ee0_x,ee0_y,ee0_z\n", (), "holds no targets"),
        ("ee0_x,ee0_y,ee0_z\nnan,0,0\n", (), "row 1 has no finite number in ee0_x"),
        ("ee0_x,ee0_y,ee0_z\n0.1,,0\n", (), "row 1 has no finite number in ee0_y"),
        ("ee0_x,ee0_y,ee0_z\n0.1,inf,0\n", (), "expected 3 finite numbers"),
        ("x,y,z\n1,2,3\n", (), "do not use"),
        ("ee0_x,ee0_y,ee0_z\n0.3,0,0.2\n", ("--dof", "7-3"), "reversed"),
        ("ee0_x,ee0_y,ee0_z\n0.3,0,0.2\n", ("--dof", "0"), "--dof in [1, 12]"),
        ("ee0_x,ee0_y,ee0_z\n0.3,0,0.2\n", ("--max-link", "0"), "--max-link"),
        ("ee0_x,ee0_y,ee0_z\n0.3,0,0.2\n", ("--max-link", "nan"), "--max-link"),
        ("ee0_x,ee0_y,ee0_z\n0.3,0,0.2\n", ("--budget", "0"), "--budget >= 1"),
        ("ee0_x,ee0_y,ee0_z\n0.3,0,0.2\n", ("--method", "magic"), "'magic' is not one of"),
        ("ee0_x,ee0_y,ee0_z\n9,0,0\n", ("--dof", "3"), "beyond the 2.000 m"),
    ],
)
def test_design_refuses_bad_input_in_one_line(tmp_path, text, args, needle):
    path = tmp_path / "targets.csv"
    path.write_text(text)
    result = run("design", "--targets", path, "--out", tmp_path / "out", *args)
    assert_one_line_error(result, needle)
    assert not (tmp_path / "out").exists()


def test_design_with_orientations(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("ee0_x,ee0_y,ee0_z,ee0_qw,ee0_qx,ee0_qy,ee0_qz\n0.2,0.1,0.5,0,1,0,0\n")
    result = run("design", "--targets", path, "--out", tmp_path / "o", *SMALL, "--json")
    assert result.returncode == 0, result.stderr
    # one target: reached or not, and the report says which
    reached = json.loads(result.stdout.splitlines()[-1])["reached_fraction"]
    assert reached in (0.0, 1.0)
    assert "with orientation" in (tmp_path / "o" / "report.md").read_text()
