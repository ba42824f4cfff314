"""The CLI end to end: real subprocesses, as a user runs them."""

import subprocess
import sys

import pytest

from robot_embed.robots import reacher, to_urdf

SMALL = ("--joints", "2,3", "--robots-per-joint", "3", "--poses-per-robot", "20")


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "robot_embed", *args], capture_output=True, text=True, cwd=cwd
    )


def assert_one_line_error(result, needle):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr and needle in lines[0]


def test_help_lists_commands():
    result = run("--help")
    assert result.returncode == 0
    for command in ("generate", "inspect", "visualize"):
        assert command in result.stdout


def test_generate_help_explains_every_flag():
    out = run("generate", "--help").stdout
    for flag in (
        "--joints",
        "--robots-per-joint",
        "--poses-per-robot",
        "--link-length",
        "--ik",
        "--seed",
        "--workers",
        "--test-fraction",
        "--heldout-robot-fraction",
        "--preset",
    ):
        assert flag in out


def test_generate_and_visualize(tmp_path):
    out = tmp_path / "d"
    result = run("generate", "--out", str(out), *SMALL, "--workers", "1")
    assert result.returncode == 0, result.stderr
    assert "wrote 120 poses of 6 robots" in result.stdout
    png = tmp_path / "data.png"
    result = run("visualize", "data", "--data", str(out), "--out", str(png))
    assert result.returncode == 0, result.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = run("generate", "--out", str(out), *SMALL, "--seed", "9")
    assert_one_line_error(again, "differs in: seed")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("generate", "--out", "x", "--joints", "two"), "--joints"),
        (("generate", "--out", "x", "--ik", "magic"), "'magic' is not one of"),
        (("generate", "--bogus"), "No such option"),
        (("visualize", "data", "--data", "missing", "--out", "f.png"), "no such dataset directory"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, args, needle):
    assert_one_line_error(run(*args, cwd=tmp_path), needle)
    assert not (tmp_path / "x").exists()


def test_inspect_prints_tree_and_reach(tmp_path):
    path = tmp_path / "r.urdf"
    path.write_text(to_urdf(reacher([0.3, 0.2])))
    result = run("inspect", str(path))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("reacher: 2 joints")
    assert lines[2].split()[:3] == ["joint_0", "-", "0.0000"]
    assert "joint_1    joint_0       0.3000" in result.stdout
    # Inner radius with joint 1 at its 170° limit: sqrt(0.3² + 0.2² + 2·0.3·0.2·cos 170°).
    assert lines[-1] == "reach: 0.1087 .. 0.5000 m from the base"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("<robot><link", "malformed XML"),
        ('<!DOCTYPE r [<!ENTITY e SYSTEM "file:///etc/passwd">]><robot name="&e;"/>', "entities"),
        (to_urdf(reacher([0.3])).replace("continuous", "floating"), "unsupported joint type"),
    ],
)
def test_inspect_bad_urdf(tmp_path, text, needle):
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    assert_one_line_error(run("inspect", str(path)), needle)


def test_pretrain_train_evaluate_end_to_end(tmp_path, tiny_dataset):
    data = str(tiny_dataset)
    common = ("--steps", "3", "--batch-size", "32", "--eval-samples", "50")
    pre = tmp_path / "pre"
    result = run(
        "pretrain", "--data", data, "--out", str(pre), "--target", "pose", "--task", "ed", *common
    )
    assert result.returncode == 0, result.stderr
    assert "final test metrics: loss=" in result.stdout
    mtl = tmp_path / "mtl"
    result = run(
        "train",
        "--data",
        data,
        "--out",
        str(mtl),
        "--pose-encoder",
        str(pre),
        "--ik-loss",
        "both",
        *common,
    )
    assert result.returncode == 0, result.stderr
    result = run("evaluate", "--run", str(mtl), "--data", data)
    assert result.returncode == 0, result.stderr
    assert "FK EE error: median" in result.stdout and (mtl / "metrics.json").exists()
    result = run("evaluate", "--run", str(pre), "--data", data)
    assert "reconstruction MAE: sin_angle" in result.stdout
    assert_one_line_error(run("evaluate", "--run", data, "--data", data), "not a robot-embed run")
    again = run("train", "--data", data, "--out", str(mtl), *common)
    assert_one_line_error(again, "pass --resume")
    foreign = run("train", "--data", str(tmp_path), "--out", str(tmp_path / "x"), *common)
    assert_one_line_error(foreign, "not a robot-embed dataset")
    assert not (tmp_path / "x").exists()  # nothing half-written
    wrong = run(
        "train",
        "--data",
        data,
        "--out",
        str(tmp_path / "y"),
        "--structure-encoder",
        str(pre),
        *common,
    )
    assert_one_line_error(wrong, "is a pose run; pass a `robot-embed pretrain --target structure`")
    assert not (tmp_path / "y").exists()


def test_torchrun_ddp_two_processes(tmp_path, tiny_dataset):
    torchrun = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        "29533",
    ]
    out = tmp_path / "ddp"
    result = subprocess.run(
        [
            *torchrun,
            "-m",
            "robot_embed",
            "train",
            "--data",
            str(tiny_dataset),
            "--out",
            str(out),
            "--steps",
            "4",
            "--batch-size",
            "64",
            "--eval-samples",
            "50",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert (out / "checkpoint" / "model.safetensors").exists()
    assert result.stdout.count("final test metrics") == 2  # each rank reports


def test_visualize_from_existing_runs(tmp_path, toy_reproduce):
    runs, data = toy_reproduce / "runs", str(toy_reproduce / "data")
    curves = tmp_path / "curves.png"
    result = run(
        "visualize",
        "curves",
        "--run",
        f"tree={runs / 'train-tree'}",
        "--run",
        f"mlp={runs / 'train-mlp'}",
        "--metric",
        "fk_mae_m",
        "--out",
        str(curves),
    )
    assert result.returncode == 0, result.stderr
    tsne = tmp_path / "ablation.png"
    result = run(
        "visualize",
        "tsne",
        "--run",
        str(runs / "ablation-down-1"),
        "--run",
        str(runs / "pretrain-structure-tree-fb"),
        "--data",
        data,
        "--points",
        "30",
        "--out",
        str(tsne),
    )
    assert result.returncode == 0, result.stderr
    assert "knn_accuracy_joints" in result.stdout
    poses = tmp_path / "poses.png"
    result = run(
        "visualize",
        "poses",
        "--run",
        str(runs / "train-tree"),
        "--data",
        data,
        "--points",
        "40",
        "--out",
        str(poses),
    )
    assert result.returncode == 0, result.stderr
    for png in (curves, tsne, poses):
        assert png.read_bytes()[:4] == b"\x89PNG"
    bad = run("visualize", "curves", "--run", "nolabel", "--out", str(curves))
    assert_one_line_error(bad, "LABEL=RUN")


def test_generate_with_pybullet_backend(tmp_path):
    out = tmp_path / "pb"
    result = run(
        "generate",
        "--out",
        str(out),
        "--joints",
        "3",
        "--robots-per-joint",
        "2",
        "--poses-per-robot",
        "15",
        "--ik",
        "pybullet",
        "--workers",
        "1",
    )
    assert result.returncode == 0, result.stderr
    manifest = __import__("json").loads((out / "manifest.json").read_text())
    assert manifest["config"]["ik"] == "pybullet" and manifest["n_poses"] == 30


def test_inspect_branching_tree(tmp_path):
    from tests.conftest import branching_tree

    path = tmp_path / "fork.urdf"
    path.write_text(to_urdf(branching_tree()))
    result = run("inspect", str(path))
    assert result.returncode == 0, result.stderr
    assert "3 joints, 2 end effector(s), tree" in result.stdout
    assert "ee_4       joint_1" in result.stdout
