"""The CLI end to end, as a user runs it: through its entry point ``main`` in this
process (a new interpreter costs 2-3 s of imports a command), or as a real subprocess where
the test needs one (signals, resource limits)."""

import contextlib
import io
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
import traceback

import pytest
import torch

from robot_embed.cli import main
from robot_embed.data import load_dataset
from robot_embed.robots import reacher, to_urdf
from tests.conftest import pybullet_data_path

SMALL = ("--joints", "2,3", "--robots-per-joint", "3", "--poses-per-robot", "20")
COMMON = ("--steps", "3", "--batch-size", "32", "--eval-samples", "50")


def run(*args, cwd=None, preexec_fn=None):
    """``robot-embed ARGS``: exit code, stdout and stderr. An exception that escapes
    ``main`` is a traceback on stderr and exit code 1, as in a real process."""
    if preexec_fn is not None:
        return subprocess.run(
            [sys.executable, "-m", "robot_embed", *args],
            capture_output=True,
            text=True,
            cwd=cwd,
            preexec_fn=preexec_fn,
        )
    out, err = io.StringIO(), io.StringIO()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    threads = torch.get_num_threads()
    code = 0
    with (
        contextlib.chdir(cwd or os.getcwd()),
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
    ):
        try:
            main([str(a) for a in args])
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else int(exit_.code is not None)
        except BaseException:
            traceback.print_exc(file=err)
            code = 1
        finally:
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
            torch.set_num_threads(threads)
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def assert_one_line_error(result, needle):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr and needle in lines[0], lines[0]


def test_help_lists_commands():
    result = run("--help")
    assert result.returncode == 0
    for command in ("generate", "inspect", "visualize", "pretrain", "train", "evaluate"):
        assert command in result.stdout


def test_inspect_runs_without_torch_and_a_torch_command_imports_it_with_the_collector_paused():
    code = (
        "import gc, sys\n"
        "from robot_embed.cli import main\n"
        "def quietly(argv):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "quietly(['inspect', 'kuka_iiwa/model.urdf'])\n"
        "seen = ['torch' in sys.modules]\n"
        "quietly(['ik', 'kuka_iiwa/model.urdf', '--target', '0.4', '0.1', '0.5'])\n"
        "print(seen + [gc.get_freeze_count() > 10**5, gc.isenabled()])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.splitlines()[-1] == "[False, True, True]", out.stdout


def test_generate_help_explains_every_flag():
    out = run("generate", "--help").stdout
    for flag in (
        "--family",
        "--joints",
        "--chains",
        "--robots-per-joint",
        "--poses-per-robot",
        "--poses",
        "--link-length",
        "--ik",
        "--seed",
        "--workers",
        "--test-fraction",
        "--heldout-robot-fraction",
        "--preset",
        "--urdf",
        "--ee",
        "--capsule-radius",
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
    # `--out DIR` alone finishes or repairs the dataset with its own settings.
    shard = next((out / "poses").iterdir())
    shard.write_bytes(shard.read_bytes()[:200])
    broken = run("visualize", "data", "--data", str(out), "--out", str(png))
    assert_one_line_error(broken, f"robot-embed generate --out {out}")
    repaired = run("generate", "--out", str(out))
    assert repaired.returncode == 0, repaired.stderr
    assert run("visualize", "data", "--data", str(out), "--out", str(png)).returncode == 0


def test_generate_spatial_family_and_user_urdf(tmp_path):
    result = run(
        "generate", "--out", str(tmp_path / "hands"), "--family", "hand", "--chains", "3",
        "--robots-per-joint", "2", "--poses-per-robot", "10", "--workers", "1",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    kuka = str(pybullet_data_path() / "kuka_iiwa/model.urdf")
    result = run(
        "generate", "--out", str(tmp_path / "kuka"), "--urdf", kuka, "--poses-per-robot", "10"
    )
    assert result.returncode == 0, result.stderr
    manifest = json.loads((tmp_path / "kuka" / "manifest.json").read_text())
    assert manifest["config"]["family"] == "urdf" and manifest["layout"] == "spatial"


def test_generate_of_planar_urdfs_is_a_spatial_dataset(tmp_path):
    """Robots that are all planar, read from URDF, are stored like any other URDF robots
    (every EE's position and orientation), not refused half way."""
    paths = [tmp_path / "r2.urdf", tmp_path / "r3.urdf"]
    paths[0].write_text(to_urdf(reacher([0.3, 0.2])))
    paths[1].write_text(to_urdf(reacher([0.2, 0.2, 0.1])))
    urdfs = [a for path in paths for a in ("--urdf", str(path))]
    result = run("generate", "--out", str(tmp_path / "d"), *urdfs, "--poses-per-robot", "10")
    assert result.returncode == 0, result.stderr
    data = load_dataset(tmp_path / "d")
    assert data.ee_quaternion is not None and data.ee_quaternion.shape[0] == 20
    assert torch.isfinite(data.ee_quaternion).all()


def test_generate_refuses_an_unbounded_prismatic_joint_and_writes_nothing(tmp_path):
    rail = tmp_path / "rail.urdf"
    rail.write_text(
        '<robot name="rail"><link name="base"/><link name="cart"/>'
        '<joint name="slide" type="prismatic"><parent link="base"/><child link="cart"/>'
        '<axis xyz="1 0 0"/><limit lower="1" upper="-1"/></joint></robot>'
    )
    result = run("generate", "--out", str(tmp_path / "d"), "--urdf", str(rail))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith("robot-embed: warning:") and "'slide'" in lines[0]
    assert "no bounded stroke" in lines[-1] and "lower < upper" in lines[-1]
    assert not (tmp_path / "d").exists()


def test_a_new_dataset_that_fails_leaves_nothing(tmp_path, monkeypatch):
    import robot_embed.data.generate as generate

    def broken(*args):
        raise RuntimeError("a bug in a shard")

    monkeypatch.setattr(generate, "_run", broken)
    out = tmp_path / "d"
    with pytest.raises(RuntimeError, match="a bug"):
        generate.generate_dataset(out, generate.GenerateConfig(joints=(2,), robots_per_joint=2))
    assert not out.exists()
    out.mkdir()  # a folder the user made stays, empty
    with pytest.raises(RuntimeError, match="a bug"):
        generate.generate_dataset(out, generate.GenerateConfig(joints=(2,), robots_per_joint=2))
    assert out.is_dir() and not any(out.iterdir())


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("generate", "--out", "x", "--joints", "two"), "--joints"),
        (("generate", "--out", "x", "--ik", "magic"), "'magic' is not one of"),
        (("generate", "--bogus"), "No such option"),
        (("generate", "--out", "x", "--poses-per-robot", "0"), "--poses-per-robot >= 1"),
        (("generate", "--out", "x", "--robots-per-joint", "0"), "--robots-per-joint >= 1"),
        (("generate", "--out", "x", "--workers", "0"), "--workers"),
        (("generate", "--out", "x", "--link-length", "0.1:inf"), "--link-length"),
        (("generate", "--out", "x", "--link-length", "0.1"), "LOW:HIGH"),
        (("generate", "--out", "x", "--tolerance", "nan"), "--tolerance"),
        (("generate", "--out", "x", "--capsule-radius", "-1"), "--capsule-radius"),
        (("generate", "--out", "x", "--seed", "-1"), "--seed"),
        (("generate", "--out", "x", "--family", "hand", "--joints", "3"), "--joints applies"),
        (("generate", "--out", "x", "--joints", "2,40", *SMALL[2:]), "acceptance rule"),
        (("generate", "--out", "x", "--urdf", "/dev/zero"), "larger than"),
        (("visualize", "data", "--data", "missing", "--out", "f.png"), "no such dataset directory"),
        (
            ("visualize", "tsne", "--run", "r", "--data", "d", "--points", "0", "--out", "f.png"),
            "--points",
        ),
        (("train", "--data", "d", "--out", "x", "--lr", "nan"), "--lr"),
        (("train", "--data", "d", "--out", "x", "--lr", "inf"), "--lr"),
        (("train", "--data", "d", "--out", "x", "--w-fk", "nan"), "--w-fk"),
        (("train", "--data", "d", "--out", "x", "--w-ik", "-1"), "--w-ik"),
        (("train", "--data", "d", "--out", "x", "--batch-size", "0"), "--batch-size"),
        (("reproduce", "--out", "x", "--workers", "0"), "--workers"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, tiny_dataset, args, needle):
    args = tuple(str(tiny_dataset) if a == "d" else a for a in args)
    assert_one_line_error(run(*args, cwd=tmp_path), needle)
    assert not (tmp_path / "x").exists()


def test_inspect_prints_tree_and_reach(tmp_path):
    path = tmp_path / "r.urdf"
    path.write_text(to_urdf(reacher([0.3, 0.2])))
    result = run("inspect", str(path))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "reacher: 2 DOF, 1 end effector(s), chain, planar"
    assert lines[2].split()[:3] == ["joint_0", "continuous", "-"]
    assert lines[3].split()[:3] == ["joint_1", "revolute", "joint_0"]
    assert lines[3].endswith("-170.0..+170.0 deg")
    assert lines[-1] == "reach: 0.5000 m (longest root-to-EE path)"


def test_inspect_json_of_real_robots():
    result = run("inspect", "--json", str(pybullet_data_path() / "kuka_iiwa/model.urdf"))
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["dof"] == 7 and summary["end_effectors"] == ["lbr_iiwa_link_7"]
    first = summary["joints"][0]
    assert set(first) >= {"name", "type", "parent", "axis", "lower", "upper"}
    assert first["parent"] is None and summary["joints"][1]["parent"] == first["name"]
    result = run(
        "inspect",
        "--json",
        "--ee",
        "panda_hand",
        str(pybullet_data_path() / "franka_panda/panda.urdf"),
    )
    assert json.loads(result.stdout)["end_effectors"] == ["panda_hand"]
    result = run("inspect", str(pybullet_data_path() / "a1/a1.urdf"))
    assert result.returncode == 0 and "12 DOF" in result.stdout


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("<robot><link", "malformed XML"),
        ('<!DOCTYPE r [<!ENTITY e SYSTEM "file:///etc/passwd">]><robot name="&e;"/>', "entities"),
        (to_urdf(reacher([0.3])).replace("continuous", "floating"), "unsupported joint type"),
        (
            to_urdf(reacher([0.3]))
            .replace('"joint_0"', '"joint&#10;fake: line"', 1)
            .replace('type="floating"', "")
            .replace("continuous", "spherical"),
            "joint\\nfake: line",
        ),
    ],
)
def test_inspect_bad_urdf(tmp_path, text, needle):
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    assert_one_line_error(run("inspect", str(path)), needle)


def test_inspect_prints_hostile_names_on_one_line(tmp_path):
    path = tmp_path / "named.urdf"
    path.write_text(to_urdf(reacher([0.3])).replace('name="reacher"', 'name="arm&#10;reach: 99 m"'))
    result = run("inspect", str(path))
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[0].startswith("arm\\nreach: 99 m: 1 DOF")
    assert sum(line.startswith("reach:") for line in result.stdout.splitlines()) == 1
    refused = run("inspect", str(pybullet_data_path() / "humanoid/humanoid.urdf"))
    assert_one_line_error(refused, "NUL byte")


def test_pretrain_train_evaluate_end_to_end(tmp_path, tiny_dataset):
    data = str(tiny_dataset)
    pre = tmp_path / "pre"
    result = run(
        "pretrain", "--data", data, "--out", str(pre), "--target", "pose", "--task", "ed", *COMMON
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
        *COMMON,
    )
    assert result.returncode == 0, result.stderr
    result = run("evaluate", "--run", str(mtl), "--data", data)
    assert result.returncode == 0, result.stderr
    assert "median per end effector: FK position" in result.stdout
    assert (mtl / "metrics.json").exists()
    result = run("evaluate", "--run", str(pre), "--data", data)
    assert "reconstruction MAE: sin_angle" in result.stdout
    assert_one_line_error(run("evaluate", "--run", data, "--data", data), "not a robot-embed run")
    again = run("train", "--data", data, "--out", str(mtl), *COMMON)
    assert_one_line_error(again, "pass --resume")
    foreign = run("train", "--data", str(tmp_path), "--out", str(tmp_path / "x"), *COMMON)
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
        *COMMON,
    )
    assert_one_line_error(wrong, "is a pose run; pass a `robot-embed pretrain --target structure`")
    assert not (tmp_path / "y").exists()


def test_runs_know_their_data(tmp_path, tiny_dataset):
    data = str(tiny_dataset)
    other = tmp_path / "other"
    assert run("generate", "--out", str(other), *SMALL, "--seed", "5").returncode == 0
    mtl = tmp_path / "mtl"
    assert run("train", "--data", data, "--out", str(mtl), *COMMON).returncode == 0
    resumed = run("train", "--data", str(other), "--out", str(mtl), "--resume", *COMMON)
    assert_one_line_error(resumed, "trained on another dataset")
    assert_one_line_error(
        run("evaluate", "--run", str(mtl), "--data", str(other)), "--structures all"
    )
    unseen = run(
        "evaluate", "--run", str(mtl), "--data", str(other), "--structures", "all", "--split", "all"
    )
    assert unseen.returncode == 0 and "trained on another dataset" in unseen.stdout


@pytest.mark.parametrize(
    ("damage", "needle"),
    [
        (lambda c: _flip(c / "model.safetensors", -16), "model.safetensors"),
        (lambda c: _flip(c / "optimizer.safetensors", -16), "optimizer.safetensors"),
        (lambda c: (c / "optimizer.json").write_text("{"), "optimizer.json"),
        (lambda c: (c / "state.json").write_text("{not json"), "not valid JSON"),
        (
            lambda c: (c / "state.json").write_text(
                (c / "state.json").read_text().replace('"step": 3', '"step": 2')
            ),
            "checksum",
        ),
        (lambda c: (c / "model.safetensors").unlink(), "model.safetensors"),
    ],
    ids=["weights", "optimizer-tensors", "optimizer-json", "state-json", "state-edited", "missing"],
)
def test_damaged_checkpoints_are_one_line(tmp_path, tiny_dataset, damage, needle):
    run_dir = tmp_path / "r"
    assert run("train", "--data", str(tiny_dataset), "--out", str(run_dir), *COMMON).returncode == 0
    damage(run_dir / "checkpoint")
    assert_one_line_error(
        run("evaluate", "--run", str(run_dir), "--data", str(tiny_dataset)), needle
    )
    resumed = run("train", "--data", str(tiny_dataset), "--out", str(run_dir), "--resume", *COMMON)
    assert_one_line_error(resumed, needle)


def _flip(path, offset):
    data = bytearray(path.read_bytes())
    data[offset : offset + 8] = bytes(b ^ 0x55 for b in data[offset : offset + 8])
    path.write_bytes(bytes(data))


def test_sigterm_saves_the_step_and_names_the_resume_command(tmp_path, tiny_dataset):
    run_dir = tmp_path / "long"
    args = [
        "train",
        "--data",
        str(tiny_dataset),
        "--out",
        str(run_dir),
        "--steps",
        "100000",
        "--batch-size",
        "32",
        "--eval-samples",
        "50",
    ]
    process = subprocess.Popen(
        [sys.executable, "-m", "robot_embed", *args], stderr=subprocess.PIPE, text=True
    )
    deadline = time.time() + 120
    while time.time() < deadline and not (run_dir / "checkpoint").exists():
        time.sleep(0.2)  # the first epoch's end: the loop is running
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    last = stderr.strip().splitlines()[-1]
    assert "robot-embed: interrupted after step" in last
    assert last.endswith("--resume") and "robot-embed train --data" in last
    state = json.loads((run_dir / "checkpoint" / "state.json").read_text())
    assert state["step"] == int(last.split("after step ")[1].split(";")[0])
    assert not list(run_dir.glob(".checkpoint.*"))


def test_read_only_folder_and_full_disk(tmp_path, tiny_dataset):
    if os.geteuid() == 0:
        # root ignores permission bits: a full disk (a file-size limit) stands in for both
        pass
    else:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        assert_one_line_error(run("generate", "--out", str(locked / "d"), *SMALL), "permissions")

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    out = tmp_path / "full"
    result = run(
        "generate",
        "--out",
        str(out),
        "--joints",
        "3",
        "--robots-per-joint",
        "40",
        "--poses-per-robot",
        "200",
        "--workers",
        "1",
        preexec_fn=limit,
    )
    assert_one_line_error(result, "free space")
    assert not list(out.rglob("*.tmp"))  # nothing half-written: temporary files are removed
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] is False


def test_reproduce_refuses_a_folder_of_another_kind(tmp_path, tiny_dataset):
    copy = tmp_path / "data"
    shutil.copytree(tiny_dataset, copy)
    assert_one_line_error(
        run("reproduce", "--out", str(copy), "--preset", "toy"), "not a reproduce folder"
    )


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
        [*torchrun, "-m", "robot_embed", "train", "--data", str(tiny_dataset), "--out", str(out),
         "--steps", "4", "--batch-size", "64", "--eval-samples", "50"],
        capture_output=True,
        text=True,
        timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert (out / "checkpoint" / "model.safetensors").exists()
    assert result.stdout.count("final test metrics") == 2  # each rank reports


def test_visualize_from_existing_runs(tmp_path, toy_reproduce):
    runs, data = toy_reproduce / "runs", str(toy_reproduce / "data")
    curves = tmp_path / "curves.png"
    result = run(
        "visualize", "curves", "--run", f"tree={runs / 'train-tree'}", "--run",
        f"mlp={runs / 'train-mlp'}", "--metric", "fk_mae_m", "--out", str(curves),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    tsne = tmp_path / "ablation.png"
    result = run(
        "visualize", "tsne", "--run", str(runs / "ablation-down-1"), "--run",
        str(runs / "pretrain-structure-tree-fb"), "--data", data, "--points", "30",
        "--out", str(tsne),
    )  # fmt: skip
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
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["ik"] == "pybullet" and manifest["n_poses"] == 30


def test_inspect_branching_tree(tmp_path):
    from tests.conftest import branching_tree

    path = tmp_path / "fork.urdf"
    path.write_text(to_urdf(branching_tree()))
    result = run("inspect", str(path))
    assert result.returncode == 0, result.stderr
    assert "3 DOF, 2 end effector(s), tree, planar" in result.stdout


def _leaf_commands(group, path=()):
    import click

    for name, command in group.commands.items():
        if isinstance(command, click.Group):
            yield from _leaf_commands(command, (*path, name))
        else:
            yield (*path, name), command


def test_every_option_is_a_config_field_with_its_default():
    """Every option of every command is generated from a config field, and shows that
    field's default: flags and repeatable options are empty, and an option whose default
    is None while its field has one (a value parsed from text, or left to a preset) says
    in its help where the default comes from."""
    import dataclasses

    import click

    from robot_embed.cli import cli
    from robot_embed.cli.options import FieldOption

    checked = 0
    for path, command in _leaf_commands(cli):
        for option in (p for p in command.params if isinstance(p, click.Option)):
            if option.name == "help":
                continue
            assert isinstance(option, FieldOption), (path, option.name)
            field, shown = option.field, option.default
            checked += 1
            if field.default is dataclasses.MISSING:
                assert option.required, (path, option.name)
            elif shown is None and field.default is not None:
                assert "[default:" in option.help, (path, option.name)
            elif option.is_flag or option.multiple:
                assert shown in (False, ()) and field.default in (False, ()), (path, option.name)
            elif shown is not None:
                assert shown == field.default, (path, option.name, shown, field.default)
    assert checked >= 100
