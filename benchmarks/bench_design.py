"""Design search at equal budgets of exact evaluations: every method, several seeds, three
task suites. One exact evaluation is one design scored on every target of the suite by
the batched exact LM IK; every method pays the same for it (one scorer, one counter).

Suites (targets within 1 mm and 1°):
- ``kuka``: full poses (position and orientation) of the KUKA iiwa of pybullet_data at
  random joint positions inside its limits: a design must match a real arm's reach; the
  iiwa's own size (total link length) is printed beside the best design's;
- ``shelf``: a 3 x 3 x 2 grid in a 0.4 x 0.4 x 0.3 m box 0.4 m in front of the base, the
  tool's z axis pointing forward (+x);
- ``table``: a 4 x 4 grid on the plane z = 0.05 m, 0.3-0.6 m out, the tool pointing down.

A search's trajectory does not depend on its budget (the same seed asks the same designs
in the same order), so one run to the largest budget gives the best design at every
smaller one. Prints per suite and method the median over seeds of the best objective,
its reached fraction and size, and the seconds spent, at each budget; then, per method,
the exact evaluations and seconds it took to first match the objective that ``cma`` has at
the largest budget (the median over the seeds that matched it), and the smallest design
that reached at least 99 % of the targets. ``--figure`` draws, per suite, every method's
median best objective against exact evaluations and against seconds.

    python benchmarks/bench_design.py --figure docs/design_methods.png  # 5 seeds, 100 / 1,000
    python benchmarks/bench_design.py --suites kuka --budgets 100,1000,10000
    python benchmarks/bench_design.py --suites kuka --size-weight 0.3 --budgets 1000,10000
    python benchmarks/bench_design.py --seeds 1 --budgets 50 --targets 8   # a smoke run
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
from pathlib import Path

import numpy as np
import torch

from robot_embed.config.design import DESIGN_METHODS, DesignConfig
from robot_embed.config.spec import parse_int_set
from robot_embed.design import Task, search
from robot_embed.design.scoring import Evaluated
from robot_embed.kinematics.targets import random_targets
from robot_embed.robots import read_urdf
from robot_embed.robots.real import pybullet_data_path
from robot_embed.robots.urdf import rpy_to_matrix


def kuka_suite(count: int) -> tuple[Task, float]:
    """Full poses of the KUKA iiwa, and its size (sum of its offsets' lengths)."""
    kuka = read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")
    position, rotation = random_targets(kuka, count, 0)  # `inspect --poses COUNT` writes them
    path = [kuka.end_effectors[0]]
    while kuka.parents[path[-1]] >= 0:
        path.append(int(kuka.parents[path[-1]]))
    size = float(np.linalg.norm(kuka.origin_xyz[path], axis=1).sum())
    return Task(position[:, 0], rotation[:, 0]), size


def _grid(xs: np.ndarray, ys: np.ndarray, zs: np.ndarray, rotation: np.ndarray) -> Task:
    points = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)
    rotations = np.repeat(rotation[None], len(points), 0)
    return Task(torch.as_tensor(points), torch.as_tensor(rotations))


def shelf_suite() -> Task:
    forward = rpy_to_matrix(0.0, math.pi / 2, 0.0)  # the tool's z along +x
    return _grid(
        np.linspace(0.4, 0.8, 2), np.linspace(-0.2, 0.2, 3), np.linspace(0.2, 0.5, 3), forward
    )


def table_suite() -> Task:
    down = rpy_to_matrix(math.pi, 0.0, 0.0)  # the tool's z along -z
    return _grid(np.linspace(0.3, 0.6, 4), np.linspace(-0.3, 0.3, 4), np.asarray([0.05]), down)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--suites", default="kuka,shelf,table")
    parser.add_argument("--methods", default=",".join(DESIGN_METHODS))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--budgets", default="100,1000", help="comma-separated, increasing")
    parser.add_argument("--targets", type=int, default=32, help="targets of the kuka suite")
    parser.add_argument("--dof", default="3-7")
    parser.add_argument(
        "--size-weight",
        type=float,
        default=DesignConfig().size_weight,
        help="the objective's price of a metre of link length",
    )
    parser.add_argument("--figure", type=Path, help="write the convergence figure here (PNG)")
    args = parser.parse_args()
    budgets = [int(b) for b in args.budgets.split(",")]
    torch.set_num_threads(2)
    kuka, kuka_size = kuka_suite(args.targets)
    suites = {"kuka": kuka, "shelf": shelf_suite(), "table": table_suite()}
    base = DesignConfig(
        dof=parse_int_set(args.dof), budget=max(budgets), size_weight=args.size_weight
    )
    print(f"KUKA iiwa: size {kuka_size:.3f} m, 7 DOF; design space: DOF {args.dof}")
    results = {}
    for suite in args.suites.split(","):
        task = suites[suite]
        histories = results[suite] = {}
        for method in args.methods.split(","):
            runs = []
            for seed in range(args.seeds):
                config = dataclasses.replace(base, method=method, seed=seed)
                runs.append(search(task, config).history)
            histories[method] = runs
            for budget in budgets:
                best = [max(h[:budget], key=lambda r: r.score) for h in runs]
                seconds = [h[:budget][-1].seconds for h in runs]
                print(
                    f"{suite:<6} {method:<7} budget {budget:>6,}: best objective "
                    f"{statistics.median(b.score for b in best):.3f}, reached "
                    f"{100 * statistics.median(b.reached for b in best):.1f}%, size "
                    f"{statistics.median(b.size for b in best):.3f} m, "
                    f"{statistics.median(seconds):.1f} s (median of {args.seeds} seeds, "
                    f"{len(task.position)} targets)",
                    flush=True,
                )
        if "cma" in histories:
            bar = statistics.median(max(r.score for r in h) for h in histories["cma"])
            for method, runs in histories.items():
                print(f"{suite:<6} {method:<9} {matching(runs, bar)}", flush=True)
    if args.figure is not None:
        draw(results, args.figure)


def best_so_far(runs: list[list[Evaluated]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(evaluations, the median best objective over the runs after each, the median seconds)."""
    count = min(len(h) for h in runs)
    best = np.stack([np.maximum.accumulate([r.score for r in h[:count]]) for h in runs])
    seconds = np.stack([[r.seconds for r in h[:count]] for h in runs])
    return np.arange(1, count + 1), np.median(best, 0), np.median(seconds, 0)


def draw(results: dict[str, dict[str, list[list[Evaluated]]]], path: Path) -> None:
    """Per suite: every method's median best objective by evaluations and by seconds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(results), figsize=(4.5 * len(results), 6.5), squeeze=False)
    for column, (suite, histories) in enumerate(results.items()):
        low = 1.0
        for method, runs in histories.items():
            evaluations, best, seconds = best_so_far(runs)
            axes[0, column].plot(evaluations, best, label=method)
            axes[1, column].plot(seconds, best, label=method)
            low = min(low, float(best[len(best) // 10]))  # the last 90 % of the budget shown
        axes[0, column].set(title=suite, xscale="log", xlabel="exact evaluations")
        axes[1, column].set(xscale="log", xlabel="seconds")
        for row in (0, 1):
            axes[row, column].set_ylim(low - 0.02, 1.0)
            axes[row, column].set_ylabel("best objective (median of seeds)")
    axes[0, 0].legend(loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def matching(runs: list[list[Evaluated]], bar: float) -> str:
    """When the runs first matched ``bar`` (cma's median best), and their smallest design
    that reached 99 % of the targets."""
    hits = [next((r for r in h if r.score >= bar - 1e-12), None) for h in runs]
    matched = [r for r in hits if r is not None]
    first = (
        f"matched cma's best ({bar:.3f}) in {len(matched)}/{len(runs)} seeds, after "
        f"{statistics.median(r.evaluation + 1 for r in matched):,.0f} evaluations and "
        f"{statistics.median(r.seconds for r in matched):.1f} s (median)"
        if matched
        else f"did not match cma's best ({bar:.3f})"
    )
    reaching = [min((r.size for r in h if r.reached >= 0.99), default=math.inf) for h in runs]
    return f"{first}; smallest design reaching 99 %: {min(reaching):.3f} m (best seed)"


if __name__ == "__main__":
    main()
