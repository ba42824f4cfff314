"""Native batched IK against PyBullet's IK, and the paper-scale generation time.

Both backends get the same robots, the same targets, the same acceptance rule
(`accept_poses`) and one process each. PyBullet runs at its most accurate settings
(joint damping 1e-6, 1000 iterations, residual threshold 1e-12, a fresh simulation per
robot, the same restarts as the native solver).

    python benchmarks/bench_generate.py                 # comparison + paper-scale run
    python benchmarks/bench_generate.py --no-paper      # comparison only
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

from robot_embed.data.generate import PRESETS, GenerateConfig, accept_poses, generate_dataset
from robot_embed.kinematics import TreeGroup, solve_ik, workspace_radii
from robot_embed.kinematics.ik import sample_targets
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


def residual_stats(residual: torch.Tensor) -> str:
    r = residual.double()
    return (
        f"median {r.median().item():.2e} m, p99 {torch.quantile(r, 0.99).item():.2e} m, "
        f"max {r.max().item():.2e} m"
    )


def compare(n_joints: int, robots: int, targets_per_robot: int, seed: int) -> float:
    torch.set_num_threads(1)
    config = GenerateConfig()
    trees = sample_reachers(n_joints, robots, np.random.default_rng(seed))
    group = TreeGroup.from_trees(trees)
    generator = torch.Generator().manual_seed(seed)
    r_min, r_max = workspace_radii(group, generator)
    robot = torch.arange(robots).repeat_interleave(targets_per_robot)
    targets = sample_targets(r_min[robot], r_max[robot], generator)
    rates = {}
    for backend in ("native", "pybullet"):
        start = time.perf_counter()
        result = solve_ik(
            group, robot, targets, torch.Generator().manual_seed(seed), backend=backend
        )
        kept, _ = accept_poses(group, robot, targets, result.joint_angles, config)
        seconds = time.perf_counter() - start
        rates[backend] = int(kept.sum()) / seconds
        print(
            f"{backend:>8}: {robot.numel():,} targets, kept {int(kept.sum()):,} "
            f"({kept.double().mean().item():.1%}) in {seconds:.2f} s "
            f"= {rates[backend]:,.0f} poses/s"
        )
        kept_stats = residual_stats(result.residual[kept])
        print(f"{'':>8}  residual of kept poses: {kept_stats}")
        print(f"{'':>8}  residual of all solves: {residual_stats(result.residual)}")
    ratio = rates["native"] / rates["pybullet"]
    print(f"native / pybullet poses per second: {ratio:.1f}x (one process each)")
    return ratio


def paper_scale(workers: int) -> None:
    config = GenerateConfig(**PRESETS["paper"])
    with tempfile.TemporaryDirectory(prefix="robot_embed_paper_") as out:
        start = time.perf_counter()
        manifest = generate_dataset(out, config, workers=workers)
        seconds = time.perf_counter() - start
        load = subprocess.run(
            [sys.executable, "-c", LOAD_SNIPPET, out], capture_output=True, text=True, check=True
        )
    peak_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024**2
    peak_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    print(
        f"paper scale: {manifest['n_poses']:,} poses of {manifest['n_structures']:,} robots in "
        f"{seconds:.1f} s with {workers} workers ({manifest['n_poses'] / seconds:,.0f} poses/s); "
        f"peak RSS {max(peak_children, peak_self):.2f} GiB per process"
    )
    print(f"paper scale: {load.stdout.strip()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--joints", type=int, default=3)
    parser.add_argument("--robots", type=int, default=20)
    parser.add_argument("--targets-per-robot", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-paper", action="store_true", help="skip the paper-scale run")
    args = parser.parse_args()
    compare(args.joints, args.robots, args.targets_per_robot, args.seed)
    if not args.no_paper:
        paper_scale(args.workers)


if __name__ == "__main__":
    main()
