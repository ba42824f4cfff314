"""Learned IK on robots it never saw: its samples scored like IKFlow's, and exact IK from
its seeds against random seeds (the same targets, the same LM solver).

For every real arm of pybullet_data (none of which any run trained on) and a few held-out
robots of the run's own dataset, full-pose targets (every EE, position and orientation)
come from FK of random joint positions inside the limits.

- Samples (a run with --ik-hypotheses > 1): every sample's error by exact FK, the best
  of K, the share inside the limits, distinct exact solutions from the samples against
  those of 64 random LM starts (`robot_embed.evaluation.ik_samples`).
- Seeds: the native LM refines random starts, the IK decoder's answers ("decoder": every
  hypothesis competes with the random candidates), or those with the top one moved by the
  descent through the learned FK ("learned") to 1e-6 m and 1e-6 rad; we report the share
  solved, the LM iterations per target (restarts included) and the wall time, which for
  the model's seeds includes the network's passes; random starts also run with more
  restarts: their best success and its time, and their success within each model start's
  time. Then where the wall time goes: the targets that random starts need the most
  iterations for, and how often a single start converges on them, from the model's
  hypotheses or from random poses. One torch thread, like bench_kinematics.

    python benchmarks/bench_ik.py                       # the shipped run, 512 targets/robot
    python benchmarks/bench_ik.py --run RUN --data DIR  # a run of yours, with its dataset
    python benchmarks/bench_ik.py --targets 64          # a smoke run
    python benchmarks/bench_ik.py --robot xarm/xarm6_robot  # one robot (repeatable)
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

from robot_embed.config.ik import IKConfig
from robot_embed.evaluation.ik_samples import score_samples
from robot_embed.evaluation.ik_seeds import HARD_ITERATIONS, STARTS, compare_seeds, hard_targets
from robot_embed.io import atomic_write_json, finite_json
from robot_embed.pretrained import default_run
from robot_embed.reproduce.spatial import judged_robots
from robot_embed.runs import DESCENT_STEPS, load_run


def _share(value: float) -> str:
    """A share as a percentage, or n/a where there was nothing to count."""
    return "   n/a" if math.isnan(value) else f"{value:6.1%}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, default=None, help="spatial train run [shipped]")
    parser.add_argument("--data", type=Path, default=None, help="its dataset (in-family robots)")
    parser.add_argument("--targets", type=int, default=512, help="targets per robot")
    parser.add_argument(
        "--sample-targets", type=int, default=64, help="targets per robot for the sampling scores"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument(
        "--robot", action="append", metavar="LABEL", help="only these robots (repeatable)"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    run = load_run(args.run or default_run(), "cpu")
    robots = judged_robots(args.data, {"arm": 5})
    sampled = judged_robots(args.data, {"arm": 5, "hand": 2, "legged": 2})
    if args.robot:
        labels = [name for name, _ in sampled]
        if unknown := sorted(set(args.robot) - set(labels)):
            parser.error(f"no robot {', '.join(unknown)}; choose from {', '.join(labels)}")
        robots = [(name, tree) for name, tree in robots if name in args.robot]
        sampled = [(name, tree) for name, tree in sampled if name in args.robot]
    settings = IKConfig()
    results: dict[str, dict] = {"seeds": {}, "samples": {}}
    if run.hypotheses > 1:
        modes = {"one pass": 0, f"each moved by {DESCENT_STEPS} descent steps": DESCENT_STEPS}
        for mode, steps in modes.items():
            print(
                f"{run.hypotheses} samples per target ({mode}), {args.sample_targets} targets: "
                "error by exact FK (worst EE), median per sample and of the best; distinct "
                "exact solutions from the samples and from 64 random LM starts"
            )
            print(
                f"{'robot':36s} {'DOF':>3s} {'mm':>7s} {'deg':>6s} {'best mm':>8s} {'deg':>6s} "
                f"{'in limits':>9s} {'distinct':>8s} {'random':>6s} {'ms':>6s}"
            )
            scores = results["samples"][mode] = {}
            for name, tree in sampled:
                k = run.hypotheses
                r = score_samples(run, tree, args.sample_targets, args.seed, k, settings, steps)
                scores[name] = r
                print(
                    f"{name:36s} {tree.n_joints:3d} {r['sample_position_mm']:7.1f} "
                    f"{r['sample_rotation_deg']:6.1f} {r['best_position_mm']:8.1f} "
                    f"{r['best_rotation_deg']:6.1f} {r['inside_limits']:9.1%} "
                    f"{r['distinct_from_samples']:8.1f} {r['distinct_from_random']:6.1f} "
                    f"{r['seconds'] * 1e3:6.1f}",
                    flush=True,
                )
    print(
        f"\n{'robot':36s} {'DOF':>3s}"
        + "".join(f"  {s + ': solved':>16s} {'its':>6s} {'s':>6s}" for s in STARTS)
        + f"  {'random best':>11s} {'s':>6s}"
        + "".join(f"  {'random @ ' + s + ' s':>18s}" for s in STARTS[1:])
    )
    for name, tree in robots:
        r = compare_seeds(run, tree, args.targets, args.seed, settings)
        results["seeds"][name] = r
        cells = "".join(
            f"  {r[s]['solved']:16.1%} {r[s]['mean_iterations']:6.1f} {r[s]['seconds']:6.2f}"
            for s in STARTS
        )
        cells += f"  {r['random']['best_solved']:11.1%} {r['random']['best_seconds']:6.2f}"
        cells += "".join(f"  {r[s]['random_at_equal_time']:18.1%}" for s in STARTS[1:])
        print(f"{name:36s} {tree.n_joints:3d}{cells}", flush=True)
    print(
        f"\nwhere the time goes: targets random starts need > {HARD_ITERATIONS} LM iterations "
        "for, the solver's loop against the median target, and on those targets the share "
        "of single starts that converge"
    )
    print(
        f"{'robot':36s} {'hard':>5s} {'loop its':>8s} {'median':>6s} {'model':>6s} {'random':>6s}"
    )
    results["hard"] = {}
    for name, tree in robots:
        h = results["hard"][name] = hard_targets(run, tree, args.targets, args.seed, settings)
        print(
            f"{name:36s} {h['hard']:5.0f} {h['loop_iterations']:8.0f} "
            f"{h['median_iterations']:6.0f} {_share(h['converge_from_model'])} "
            f"{_share(h['converge_from_random'])}",
            flush=True,
        )
    if args.json is not None:
        atomic_write_json(args.json, finite_json(results))  # standard JSON: NaN as null


if __name__ == "__main__":
    main()
