"""MJCF robots: how many of the wheels' models load exactly, how fast a file reads, and the
shipped model zero-shot on MuJoCo arms it never saw.

1. Every ``.xml`` of the installed gymnasium, dm_control and robosuite wheels: read with
   ``read_mjcf`` and, where it loads, FK of every body and site at 64 random joint
   positions (and floating-base poses) against MuJoCo's ``mj_kinematics`` (float64); the
   count of models that load and match to 1e-9, and why the others do not.
2. Reading a robosuite arm: the best of 5 reads of each arm's file (MuJoCo's compile
   included; the first import of ``mujoco`` is not).
3. Zero-shot: a dataset of robosuite's arms and dm_control's Jaco (``generate --robot``)
   beside pybullet_data's KUKA, Panda and xArm6, scored by the shipped run (``evaluate
   --structures all``): FK and IK errors per robot, median, in mm.

    python benchmarks/bench_mjcf.py               # about 3 min
    python benchmarks/bench_mjcf.py --poses 50    # a smoke run
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from robot_embed.config.data import GenerateConfig
from robot_embed.data import generate_dataset
from robot_embed.errors import InputError
from robot_embed.evaluation.metrics import evaluate_run
from robot_embed.kinematics.against_mujoco import mujoco_deviation
from robot_embed.pretrained import default_run
from robot_embed.robots.mjcf import FREE, load_mujoco, model_tree, read_mjcf
from robot_embed.robots.real import mjcf_label, mjcf_model_files, pybullet_data_path

#: robosuite's arms and dm_control's Jaco (wheel paths), none trained on.
ARMS = (
    "robosuite/models/assets/robots/panda/robot.xml",
    "robosuite/models/assets/robots/iiwa/robot.xml",
    "robosuite/models/assets/robots/sawyer/robot.xml",
    "robosuite/models/assets/robots/jaco/robot.xml",
    "robosuite/models/assets/robots/kinova3/robot.xml",
    "robosuite/models/assets/robots/ur5e/robot.xml",
    "robosuite/models/assets/robots/xarm7/robot.xml",
    "robosuite/models/assets/robots/spot_arm/robot.xml",
    "dm_control/third_party/kinova/jaco_arm.xml",
)
URDF_ARMS = ("kuka_iiwa/model.urdf", "franka_panda/panda.urdf", "xarm/xarm6_robot.urdf")


def _wheel(name: str) -> Path | None:
    for path in mjcf_model_files():
        if str(path).endswith(name):
            return path
    return None


def count(samples: int) -> None:
    files = mjcf_model_files()
    if not files:
        print("the MJCF wheels are not installed (make setup installs them)")
        return
    rng = np.random.default_rng(0)
    exact, worst, why = [], 0.0, Counter()
    for path in files:
        try:
            model = load_mujoco(path)
        except InputError as error:
            text = str(error)
            why["not an MJCF model (a schema, a package.xml)" if "MJCF model" in text
                else "MuJoCo refuses it (its own message)" if "MuJoCo cannot" in text
                else "an include it names is absent"] += 1  # fmt: skip
            continue
        if all(int(t) == FREE for t in model.jnt_type):
            why["no joints, or only loose free bodies (a scene, an object)"] += 1
            continue
        tree = model_tree(model, str(path))
        joints = tree.joint_nodes
        low = np.where(np.isfinite(tree.joint_lower[joints]), tree.joint_lower[joints], -1.0)
        high = np.where(np.isfinite(tree.joint_upper[joints]), tree.joint_upper[joints], 1.0)
        q = low + (high - low) * rng.random((samples, joints.size))
        base = None
        if tree.source.base is not None:
            base = np.concatenate([rng.normal(size=(samples, 3)), rng.normal(size=(samples, 4))], 1)
        deviation = mujoco_deviation(model, tree, q, base)
        worst = max(worst, deviation)
        if deviation <= 1e-9:
            exact.append(mjcf_label(path))
    print(f"{len(files)} .xml files in the wheels; {len(exact)} robots load and match MuJoCo")
    print(f"  (every body and site, {samples} random poses each, largest difference {worst:.1e})")
    for reason, n in why.most_common():
        print(f"  {n:3d} do not load: {reason}")


def read_times() -> None:
    print("reading a robosuite arm (read_mjcf, best of 5):")
    for name in ARMS[:7]:
        path = _wheel(name)
        if path is None:
            continue
        read_mjcf(path)
        times = []
        for _ in range(5):
            start = time.perf_counter()
            read_mjcf(path)
            times.append(time.perf_counter() - start)
        print(f"  {mjcf_label(path):<40} {min(times) * 1e3:7.1f} ms")


def zero_shot(poses: int) -> None:
    arms = [p for p in (_wheel(n) for n in ARMS) if p is not None]
    robots = [str(p) for p in arms] + [str(pybullet_data_path() / n) for n in URDF_ARMS]
    with tempfile.TemporaryDirectory() as folder:
        data = Path(folder) / "data"
        config = GenerateConfig(urdf=tuple(robots), poses_per_robot=poses, seed=0)
        generate_dataset(data, config, workers=1)
        metrics = evaluate_run(default_run(), data, "all", "all", Path(folder) / "m.json")
    print(f"the shipped run zero-shot, {poses} poses per robot, median per EE (mm):")
    print(f"  {'robot':<34} {'FK':>7} {'IK decoder':>11} {'IK descent':>11}")
    keys = ("fk_position_mm", "ik_decoder_position_mm", "ik_position_mm")
    for robot in metrics[keys[0]]["by_robot"]:
        row = [metrics[k]["by_robot"][robot]["median"] for k in keys]
        print(f"  {robot:<34} {row[0]:7.1f} {row[1]:11.1f} {row[2]:11.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=500, help="poses per robot (zero-shot)")
    parser.add_argument("--samples", type=int, default=64, help="poses per model (count)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    logging.disable(logging.WARNING)  # the models' notes (left-out constraints, assets)
    count(args.samples)
    read_times()
    zero_shot(args.poses)


if __name__ == "__main__":
    main()
