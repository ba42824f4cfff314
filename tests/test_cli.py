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
