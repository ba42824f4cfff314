"""Dataset generation: native batched IK against PyBullet at its fastest, and the scale targets.

1. The planar reacher's IK, one process each, the same robots, targets and acceptance rule
   (`accept_poses`): native LM against PyBullet's `calculateInverseKinematics` at the
   fastest settings that reach the same acceptance. PyBullet is swept over its iteration
   cap; every try starts from a fresh random pose passed as `currentPositions` and all
   tries of a round are checked by one batched FK (no `resetJointState`, no `getLinkState`).
2. End to end through the CLI: `robot-embed generate` with `--ik native` and `--ik
   pybullet`, the marginal rate between two sizes (start-up costs cancel).
3. The planar paper-scale set (3 x 1000 robots x 10,000 poses) and a spatial set of arms
   with 3-7 joints (5 x 1000 x 10,000 = 50M poses), 2 workers: wall time and peak memory
   of all processes together.

    python benchmarks/bench_generate.py                 # everything (about 10 min)
    python benchmarks/bench_generate.py --skip-scale    # 1 and 2 only
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from common import peak_memory
from robot_embed.config.data import GenerateConfig
from robot_embed.data import generate_dataset
from robot_embed.data.poses import accept_poses, generation_ik
from robot_embed.kinematics import TreeGroup, wrap_angle
from robot_embed.kinematics.collision import CollisionPairs
from robot_embed.kinematics.ik import solve_ik
from robot_embed.kinematics.ik_setup import planar_targets
from robot_embed.kinematics.planar_ik import sample_targets, workspace_radii
from robot_embed.kinematics.pybullet_ik import solve_pybullet
from robot_embed.reproduce.presets import PRESETS
from robot_embed.robots import sample_reachers

LOAD_SNIPPET = """
import resource, sys, time
from robot_embed.data import load_dataset
start = time.perf_counter()
data = load_dataset(sys.argv[1])
seconds = time.perf_counter() - start
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
print(f"load_dataset: {data.n_poses:,} poses in {seconds:.1f} s, peak RSS {peak:.2f} GiB")
"""


def compare(n_joints: int, robots: int, targets_per_robot: int, seed: int) -> None:
    torch.set_num_threads(1)
    config = GenerateConfig(joints=(n_joints,))
    trees = sample_reachers(n_joints, robots, np.random.default_rng(seed))
    group = TreeGroup.from_trees(trees)
    pairs = CollisionPairs.from_trees(trees, config.capsule_radius)
    generator = torch.Generator().manual_seed(seed)
    r_min, r_max = workspace_radii(group, generator)
    robot = torch.arange(robots).repeat_interleave(targets_per_robot)
    targets = sample_targets(r_min[robot], r_max[robot], generator)
    settings = generation_ik(config)

    def measure(name: str, solve: object) -> float:
        start = time.perf_counter()
        q = solve()  # type: ignore[operator]
        kept, _, _ = accept_poses(group, pairs, robot, q, targets, config)
        seconds = time.perf_counter() - start
        rate = int(kept.sum()) / seconds
        print(
            f"{name:>26}: kept {int(kept.sum()):,} of {robot.numel():,} "
            f"({kept.double().mean().item():.1%}) in {seconds:6.2f} s = {rate:9,.0f} poses/s"
        )
        return rate

    native = measure(
        "native LM",
        lambda: (
            solve_ik(
                group, robot, targets, torch.Generator().manual_seed(1), settings
            ).joint_positions
        ),
    )
    spatial_targets = planar_targets(group, targets)
    best = 0.0
    for iterations in (20, 50, 100, 1000):
        rate = measure(
            f"PyBullet, {iterations} iterations",
            lambda n=iterations: wrap_angle(
                solve_pybullet(
                    group, robot, spatial_targets, torch.Generator().manual_seed(1), settings, n
                )
            ),
        )
        best = max(best, rate)
    print(
        f"native / fastest PyBullet, kept poses per second: {native / best:.1f}x (one process each)"
    )


def end_to_end(sizes: tuple[int, int], poses: int) -> None:
    """`robot-embed generate` through the CLI, marginal poses/s between two sizes."""
    rates = {}
    for backend in ("native", "pybullet"):
        times = []
        for robots in sizes:
            with tempfile.TemporaryDirectory() as folder:
                command = [
                    sys.executable, "-m", "robot_embed", "generate", "--out", f"{folder}/d",
                    "--robots-per-joint", str(robots), "--poses-per-robot", str(poses),
                    "--ik", backend, "--workers", "1",
                ]  # fmt: skip
                start = time.perf_counter()
                subprocess.run(command, check=True, capture_output=True)
                times.append(time.perf_counter() - start)
        extra = 3 * (sizes[1] - sizes[0]) * poses
        rates[backend] = extra / (times[1] - times[0])
        print(
            f"generate --ik {backend:<8}: {times[0]:6.1f} s and {times[1]:6.1f} s for "
            f"{sizes[0]} and {sizes[1]} robots per joint count: "
            f"{rates[backend]:9,.0f} poses/s marginal"
        )
    print(f"end to end, native / PyBullet: {rates['native'] / rates['pybullet']:.1f}x")


def scale(name: str, config: GenerateConfig, workers: int, target_seconds: float) -> None:
    with tempfile.TemporaryDirectory(prefix="robot_embed_scale_") as out, peak_memory() as peak:
        start = time.perf_counter()
        manifest = generate_dataset(Path(out) / "d", config, workers=workers)
        seconds = time.perf_counter() - start
        load = subprocess.run(
            [sys.executable, "-c", LOAD_SNIPPET, str(Path(out) / "d")],
            capture_output=True,
            text=True,
            check=True,
        )
        print(
            f"{name}: {manifest['n_poses']:,} poses of {manifest['n_structures']:,} robots in "
            f"{seconds:.1f} s with {workers} workers ({manifest['n_poses'] / seconds:,.0f} "
            f"poses/s; target <= {target_seconds:.0f} s); peak RSS of all processes "
            f"{peak():.2f} GiB"
        )
        print(f"{name}: {load.stdout.strip()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--joints", type=int, default=3)
    parser.add_argument("--robots", type=int, default=20)
    parser.add_argument("--targets-per-robot", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--skip-scale", action="store_true", help="skip the scale runs")
    parser.add_argument(
        "--end-to-end",
        default="10,60,200",
        help="the CLI runs: two robots-per-joint sizes and the poses per robot",
    )
    args = parser.parse_args()
    compare(args.joints, args.robots, args.targets_per_robot, args.seed)
    small, large, poses = (int(v) for v in args.end_to_end.split(","))
    end_to_end((small, large), poses)
    if args.skip_scale:
        return
    paper = PRESETS["paper"]
    planar = GenerateConfig(
        robots_per_joint=paper.robots_per_size, poses_per_robot=paper.poses_per_robot
    )
    scale("planar paper scale", planar, args.workers, 120)
    spatial = GenerateConfig(family="arm", robots_per_joint=1000, poses_per_robot=10_000)
    scale("spatial arms 3-7 joints", spatial, args.workers, 300)


if __name__ == "__main__":
    main()
