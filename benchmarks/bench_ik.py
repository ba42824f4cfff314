"""Exact IK from learned seeds against random seeds: the same targets, the same LM solver.

For every real arm of pybullet_data (none of which any run trained on) and a few held-out
arms of the run's own dataset, full-pose targets (every EE, position and orientation) come
from FK of random joint positions inside the limits. The native LM refines random starts,
the IK decoder's answer ("decoder"), or that answer after the descent through the learned
FK ("learned") to 1e-6 m and 1e-6 rad; we report the share solved, the LM iterations per
target (restarts included) and the wall time, which for the model's seeds includes the
network's passes. One torch thread, like bench_kinematics.

    python benchmarks/bench_ik.py                       # the shipped run, 512 targets/robot
    python benchmarks/bench_ik.py --run RUN --data DIR  # a run of yours, with its dataset
    python benchmarks/bench_ik.py --targets 64          # a smoke run
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from robot_embed.data import load_dataset
from robot_embed.evaluation.ik_seeds import STARTS, compare_seeds
from robot_embed.kinematics.ik_setup import IKSettings
from robot_embed.pretrained import default_run
from robot_embed.robots import KinematicTree, read_urdf
from robot_embed.robots.real import real_robot_files, robot_label
from robot_embed.runs import load_run


def heldout_arms(data_dir: Path, count: int) -> list[KinematicTree]:
    """Up to ``count`` arms of the dataset that its runs never trained on."""
    data = load_dataset(data_dir)
    held = data.structure_test.tolist()
    arms = [t for t, f, h in zip(data.trees, data.families, held, strict=True) if f == "arm" and h]
    return arms[:count]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, default=None, help="spatial train run [shipped]")
    parser.add_argument("--data", type=Path, default=None, help="its dataset (in-family arms)")
    parser.add_argument("--targets", type=int, default=512, help="targets per robot")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    run = load_run(args.run or default_run(), "cpu")
    robots = [(robot_label(p), read_urdf(p)) for p in real_robot_files(("arm",))]
    if args.data is not None:
        robots = [(f"in-family {t.name}", t) for t in heldout_arms(args.data, 4)] + robots
    settings = IKSettings()
    results = {}
    print(
        f"{'robot':36s} {'DOF':>3s}"
        + "".join(f"  {s + ': solved':>16s} {'its':>6s} {'s':>7s}" for s in STARTS)
    )
    for name, tree in robots:
        r = compare_seeds(run, tree, args.targets, args.seed, settings)
        results[name] = r
        cells = "".join(
            f"  {r[s]['solved']:16.1%} {r[s]['mean_iterations']:6.1f} {r[s]['seconds']:7.2f}"
            for s in STARTS
        )
        print(f"{name:36s} {tree.n_joints:3d}{cells}", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
