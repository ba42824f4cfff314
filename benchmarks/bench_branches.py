"""Which assembly branch a closed chain's pose is on, when no previous pose is given.

A pose of a closed chain drawn on its actuated joints is reached from the rest pose along a
straight path of the inputs (``assemble(tree, inputs)``: :func:`~robot_embed.kinematics.
loops.from_rest`), as a mechanism built at its rest pose and driven there would be. The
baseline is what the data generator did before: one damped Newton from the rest pose
(``assemble(tree, inputs, start=rest)``). For each family of
:mod:`robot_embed.robots.linkages`, random robots and inputs uniform in the actuated joints'
limits, same run:

- the share of inputs each assembles;
- the share of inputs both assemble whose EEs lie more than 1 mm apart (another branch);
- the same share between the path and one of 4x its steps (what the step count leaves);
- poses/s of each, float64, on the cores torch is given.

    python benchmarks/bench_branches.py
    python benchmarks/bench_branches.py --robots 1 --inputs 16   # a smoke run
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from robot_embed.kinematics import loops
from robot_embed.kinematics.loops import Assembly, assemble, rest_positions
from robot_embed.kinematics.table import forward_kinematics
from robot_embed.robots import linkages
from robot_embed.robots.tree import KinematicTree


def random_inputs(tree: KinematicTree, count: int, rng: np.random.Generator) -> torch.Tensor:
    """(count, A) actuated inputs uniform in their limits (±π where a turn has none)."""
    lower, upper = loops.input_range(tree)
    return torch.as_tensor(lower + (upper - lower) * rng.random((count, lower.size)))


def timed(call: object) -> tuple[Assembly, float]:
    began = time.perf_counter()
    out = call()  # type: ignore[operator]
    return out, time.perf_counter() - began


def apart(tree: KinematicTree, a: Assembly, b: Assembly) -> tuple[int, int]:
    """(inputs both assemble, of which EEs more than 1 mm apart)."""
    both = a.assembled & b.assembled
    ees = list(tree.end_effectors)
    pa = forward_kinematics(tree, a.joint_positions[both]).position[:, ees]
    pb = forward_kinematics(tree, b.joint_positions[both]).position[:, ees]
    distance = torch.linalg.vector_norm(pa - pb, dim=-1).amax(-1)
    return int(both.sum()), int((distance > 1e-3).sum())


def family_row(family: str, robots: int, inputs: int, seed: int) -> list[str]:
    rng = np.random.default_rng(seed)
    counts = np.zeros(6)  # drawn, direct ok, path ok, both, apart, fine apart
    seconds = np.zeros(2)
    steps = loops.PATH_STEPS
    for _ in range(robots):
        tree = linkages.sample(family, rng)
        q = random_inputs(tree, inputs, rng)
        rest = torch.as_tensor(rest_positions(tree))
        assemble(tree, q[:1], rest)  # the robot's solver built off the clock
        direct, t_direct = timed(lambda tree=tree, q=q, rest=rest: assemble(tree, q, rest))
        path, t_path = timed(lambda tree=tree, q=q: assemble(tree, q))
        loops.PATH_STEPS = 4 * steps
        try:
            fine = assemble(tree, q)
        finally:
            loops.PATH_STEPS = steps
        both, differ = apart(tree, direct, path)
        _, fine_differ = apart(tree, path, fine)
        counts += [inputs, direct.assembled.sum(), path.assembled.sum(), both, differ, fine_differ]
        seconds += [t_direct, t_path]
    drawn = counts[0]
    return [
        family,
        f"{counts[1] / drawn:.1%}",
        f"{counts[2] / drawn:.1%}",
        f"{counts[4] / max(counts[3], 1):.1%}",
        f"{counts[5] / max(counts[2], 1):.1%}",
        f"{drawn / seconds[0]:,.0f}",
        f"{drawn / seconds[1]:,.0f}",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=4, help="robots per family")
    parser.add_argument("--inputs", type=int, default=200, help="random inputs per robot")
    parser.add_argument("--seed", type=int, default=0, help="seed of the robots and inputs")
    args = parser.parse_args()
    if args.robots < 1 or args.inputs < 1:
        parser.error("--robots and --inputs must be at least 1")
    if args.seed < 0:
        parser.error(f"--seed must be at least 0 (got {args.seed})")
    print(
        f"{args.robots} robots x {args.inputs} inputs per family; path: "
        f"{loops.PATH_STEPS} steps, fine: {4 * loops.PATH_STEPS}"
    )
    headers = [
        "family", "Newton ok", "path ok", "Newton's on another branch",
        "path vs fine path", "Newton /s", "path /s",
    ]  # fmt: skip
    rows = [family_row(f, args.robots, args.inputs, args.seed) for f in linkages.RANGES]
    widths = [max(len(h), *(len(r[k]) for r in rows)) for k, h in enumerate(headers)]
    for row in [headers, *rows]:
        print("  ".join(cell.rjust(w) for cell, w in zip(row, widths, strict=True)))


if __name__ == "__main__":
    main()
