"""Closed-chain FK speed: the batched Newton assembly of :mod:`robot_embed.kinematics.loops`
against a per-sample Newton on MuJoCo's own constraint residual and Jacobian, same run.

For a delta robot and a Cassie-style leg: 4,096 poses, each warm-started from the
previous sample's solution (a trajectory's step of 0.01 rad per input), float64, on one
core by default. Reported: poses/s, Newton iterations (max), the largest loop residual.
With ``--threads N`` ours runs on N threads and the baseline on N processes (its samples
split between them, the pool started and warmed before the clock), so the ratio is at
equal cores.

The baseline: for each sample, MuJoCo's ``mj_forward`` gives the equality rows' residual
``efc_pos`` and Jacobian ``efc_J``; a Gauss–Newton step on the passive joints
(``lstsq``), to the same 1e-12 stop, from the same warm start. It is the same algorithm,
one sample at a time in MuJoCo's C with Python around each step.

    python benchmarks/bench_loops.py              # one core
    python benchmarks/bench_loops.py --threads 2  # both cores of this machine
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import mujoco
import numpy as np
import torch

from robot_embed.kinematics.loops import assemble, input_range, passive, rest_positions
from robot_embed.robots import linkages
from robot_embed.robots.mjcf import parse_mjcf, qpos_from_joint_positions
from robot_embed.robots.tree import KinematicTree

BATCH = 4096
BASELINE_SAMPLES = 256


def trajectory(tree: KinematicTree, count: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Previous solutions (count, J) and the next inputs (count, A), 0.01 rad on, every
    input inside its limits (``assemble`` clips one outside them, the baseline would not)."""
    split = torch.as_tensor(passive(tree))
    rest = torch.as_tensor(rest_positions(tree))
    lower, upper = (torch.as_tensor(b) for b in input_range(tree))
    generator = torch.Generator().manual_seed(seed)
    inputs = rest[~split] + 0.2 * torch.randn(count, int((~split).sum()), generator=generator,
                                              dtype=torch.float64)  # fmt: skip
    inputs = inputs.clamp(lower, upper)
    previous = assemble(tree, inputs)
    ok = previous.assembled
    step = 0.01 * torch.randn(int(ok.sum()), inputs.shape[1], generator=generator,
                              dtype=torch.float64)  # fmt: skip
    return previous.joint_positions[ok], (inputs[ok] + step).clamp(lower, upper)


def ours(
    tree: KinematicTree, start: torch.Tensor, inputs: torch.Tensor
) -> tuple[float, int, float]:
    assemble(tree, inputs[:64], start[:64])  # warm up
    best = float("inf")
    for _ in range(5):
        began = time.perf_counter()
        out = assemble(tree, inputs, start)
        best = min(best, time.perf_counter() - began)
    assert bool(out.assembled.all())
    assert torch.equal(out.joint_positions[:, torch.as_tensor(~passive(tree))], inputs)
    return inputs.shape[0] / best, int(out.iterations.max()), float(out.residual.max())


def mujoco_newton(
    xml: str, tree: KinematicTree, start: torch.Tensor, inputs: torch.Tensor, processes: int = 1
) -> float:
    """Poses/s of the per-sample Newton on MuJoCo's equality residual and Jacobian, the
    samples split over ``processes``."""
    count = min(BASELINE_SAMPLES * processes, len(inputs))
    if processes == 1:
        return count / _newton_seconds(xml, tree, start[:count], inputs[:count])
    parts = [
        (xml, tree, start[k:count:processes], inputs[k:count:processes]) for k in range(processes)
    ]
    with ProcessPoolExecutor(processes) as pool:
        warm = [pool.submit(_newton_seconds, x, t, q[:4], i[:4]) for x, t, q, i in parts]
        for future in warm:  # the workers started and warm off the clock
            future.result()
        began = time.perf_counter()
        for future in [pool.submit(_newton_seconds, *part) for part in parts]:
            future.result()
        return count / (time.perf_counter() - began)


def _newton_seconds(
    xml: str, tree: KinematicTree, start: torch.Tensor, inputs: torch.Tensor
) -> float:
    """Seconds of the per-sample Newton over every sample of ``inputs``."""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    split = passive(tree)
    # the passive joints' qvel columns (hinge and slide joints: one each, as qpos)
    dof = [model.joint(name).dofadr[0] for name, p in zip(tree.dof_names, split, strict=True) if p]
    qpos_columns = [
        model.joint(name).qposadr[0] for name, p in zip(tree.dof_names, split, strict=True) if p
    ]
    q = start.clone()
    q[:, torch.as_tensor(~split)] = inputs
    qpos = qpos_from_joint_positions(tree, q.numpy())
    began = time.perf_counter()
    worst = 0.0
    for row in qpos:
        data.qpos[:] = row
        for _ in range(20):
            mujoco.mj_forward(model, data)
            rows = data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
            r = data.efc_pos[: data.nefc][rows]
            if np.abs(r).max() < 1e-12:
                break
            jac = data.efc_J.reshape(data.nefc, model.nv)[rows][:, dof]
            data.qpos[qpos_columns] -= np.linalg.lstsq(jac, r, rcond=None)[0]
        worst = max(worst, float(np.abs(r).max()))
    elapsed = time.perf_counter() - began
    assert worst < 1e-9, worst
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--threads", type=int, default=1, help="cores: our threads, the baseline's processes"
    )
    args = parser.parse_args()
    if args.threads < 1:
        parser.error(f"--threads must be at least 1 (got {args.threads})")
    torch.set_num_threads(args.threads)
    robots = {
        "delta (3 arms, 12 joints, 9 equations)": (
            linkages.delta(0.2, 0.05, 0.3, 0.8),
            ("ee",),
        ),
        "Cassie-style leg (7 joints, 2 loops)": (linkages.biped_leg(0.5, 0.5, 0.1, 0.15), ("ee",)),
    }
    print(
        f"closed-chain FK, {BATCH} poses warm-started from the previous sample, "
        f"{args.threads} core(s)"
    )
    print(
        f"{'robot':<40} {'ours /s':>10} {'MuJoCo Newton /s':>17} {'ratio':>7} "
        f"{'iters':>6} {'residual':>9}"
    )
    for label, (xml, ees) in robots.items():
        tree = parse_mjcf(xml, label, ees)
        start, inputs = trajectory(tree, BATCH)
        rate, iterations, residual = ours(tree, start, inputs)
        baseline = mujoco_newton(xml, tree, start, inputs, args.threads)
        print(f"{label:<40} {rate:>10,.0f} {baseline:>17,.0f} {rate / baseline:>6.1f}x "
              f"{iterations:>6} {residual:>9.1e}")  # fmt: skip


if __name__ == "__main__":
    main()
