"""What a design search leaves in its folder: ``best.urdf`` and ``best.xml`` (MJCF),
``designs.parquet`` (every evaluated design), the task (``targets.csv``) and settings
(``design.json``) that rebuild them (``robot-embed view --design``), and ``report.md`` /
``report.html`` with its figures, all written at the end and atomically (an interrupted
search leaves nothing half-written)."""

from __future__ import annotations

import dataclasses
import io
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from robot_embed.config.design import DesignConfig
from robot_embed.design.scoring import Evaluated, Task, ik_settings, solve_designs
from robot_embed.design.search import SearchResult, search
from robot_embed.errors import InputError
from robot_embed.evaluation.report import to_html, to_markdown
from robot_embed.io import atomic_write, atomic_write_bytes, atomic_write_json
from robot_embed.kinematics import forward_kinematics
from robot_embed.kinematics.collision import checked_links
from robot_embed.kinematics.targets import read_targets, target_tensors, write_targets
from robot_embed.robots.mjcf import to_mjcf
from robot_embed.robots.urdf import DEFAULT_CAPSULE_RADIUS, to_urdf


def designs_table(history: list[Evaluated]) -> pa.Table:
    """One row per evaluated design."""
    return pa.table(
        {
            "method": [r.method for r in history],
            "evaluation": pa.array([r.evaluation for r in history], pa.int64()),
            "dof": pa.array([r.design.dof for r in history], pa.int32()),
            "parameters": [r.design.parameters.tolist() for r in history],
            "reached_fraction": [r.reached for r in history],
            "size_m": [r.size for r in history],
            "score": [r.score for r in history],
            "seconds": [r.seconds for r in history],
        }
    )


def pareto_front(history: list[Evaluated]) -> list[Evaluated]:
    """The designs no other design beats on both reached fraction (more) and size (less),
    by increasing size."""
    front: list[Evaluated] = []
    for record in sorted(history, key=lambda r: (r.size, -r.reached)):
        if not front or record.reached > front[-1].reached:
            front.append(record)
    return front


def _figures(result: SearchResult, task: Task, config: DesignConfig, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    history = result.history
    best_so_far = np.maximum.accumulate([r.score for r in history])
    reached_best = [
        max(history[: i + 1], key=lambda r: r.score).reached for i in range(len(history))
    ]
    figure, (by_count, by_time, pareto) = plt.subplots(1, 3, figsize=(15, 4))
    evaluations = np.arange(1, len(history) + 1)
    seconds = [r.seconds for r in history]
    for axis, x, label in (
        (by_count, evaluations, "exact evaluations"),
        (by_time, seconds, "seconds"),
    ):
        axis.plot(x, reached_best, label="reached fraction of the best")
        axis.plot(x, best_so_far, label="objective of the best", linestyle="--")
        axis.set_xlabel(label)
        axis.set_ylim(-0.05, 1.05)
        axis.legend(loc="lower right")
    by_count.set_xscale("log")
    pareto.scatter([r.size for r in history], [r.reached for r in history], s=4, alpha=0.3)
    front = pareto_front(history)
    pareto.step([r.size for r in front], [r.reached for r in front], where="post", color="C3")
    pareto.set_xlabel("size (total link length, m)")
    pareto.set_ylabel("reached fraction")
    pareto.set_title("every design and the Pareto front")
    figure.suptitle(f"{config.method}: {len(history)} exact evaluations")
    figure.tight_layout()
    names = ["convergence.png"]
    _save(figure, out / names[0])
    plt.close(figure)

    # Drawn with the ik command's restarts: a target the search reached is reached here too
    # (the search's own solutions are not kept), and the title says the drawing's count.
    settings = dataclasses.replace(ik_settings(config), restarts=max(config.ik_restarts, 48))
    generator = torch.Generator().manual_seed(config.seed)
    _, q, solved = solve_designs(task, config, [result.best_record.design], settings, generator)
    reached = solved[0].numpy()
    shown = torch.nonzero(solved[0]).flatten()[:5]
    tree = result.best
    figure = plt.figure(figsize=(7, 6.5))
    axis = figure.add_subplot(projection="3d")
    targets = task.position.double().numpy()
    # The viewer's colours: reached targets green, missed red, the arm blue, ghosts grey.
    for mask, color, label in ((reached, "#1eaa3c", "reached"), (~reached, "#d22828", "missed")):
        if mask.any():
            axis.scatter(*targets[mask].T, s=28, color=color, depthshade=False,
                         label=f"{label} targets ({int(mask.sum())})")  # fmt: skip
    axis.scatter([0], [0], [0], s=60, marker="s", color="black", label="base")
    if shown.numel():
        frames = forward_kinematics(tree, q[0, shown, : tree.n_joints]).position.numpy()
        parents = tree.parents
        for k, points in enumerate(frames):  # the first solution drawn, the others ghosts
            starts = np.where(parents[:, None] >= 0, points[np.maximum(parents, 0)], 0.0)
            color, width, alpha = ("#285ac8", 3.0, 1.0) if k == 0 else ("0.55", 1.2, 0.5)
            for start, end in zip(starts, points, strict=True):
                axis.plot(*np.stack([start, end]).T, color=color, linewidth=width, alpha=alpha)
            axis.scatter(*points[tree.movable].T, s=18 if k == 0 else 6, color=color, alpha=alpha)
    extent = np.abs(np.concatenate([targets, np.zeros((1, 3))])).max() * 1.1
    axis.set(
        xlim=(-extent, extent), ylim=(-extent, extent), zlim=(min(0, targets[:, 2].min()), extent)
    )
    axis.set_box_aspect((2, 2, (extent - min(0, targets[:, 2].min())) / extent))
    axis.set_xlabel("x (m)")
    axis.set_ylabel("y (m)")
    axis.set_zlabel("z (m)")
    axis.set_title(
        f"best design: {tree.n_joints} joints, {result.best_record.size:.2f} m, "
        f"{int(reached.sum())} of {len(reached)} targets reached (the search scored "
        f"{result.best_record.reached:.0%})\n"
        f"blue: its IK solution of one target; grey: {max(shown.numel() - 1, 0)} more"
    )
    axis.legend(loc="upper left", fontsize=8)
    names.append("best_design.png")
    _save(figure, out / names[1])
    plt.close(figure)
    return names


def _save(figure: object, path: Path) -> None:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)  # type: ignore[attr-defined]
    atomic_write_bytes(path, buffer.getvalue())


def check_out(out: Path) -> None:
    """Refuse an ``--out`` that holds anything: a search writes a folder whole."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out} exists and is not empty; choose another --out")


def write_outputs(result: SearchResult, task: Task, config: DesignConfig, out: Path) -> None:
    """``best.urdf``, ``designs.parquet``, the figures and ``report.md`` / ``report.html``,
    written into a hidden folder beside ``out`` that is then renamed into place: an
    interrupted write leaves no part of them."""
    check_out(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        _write(result, task, config, staging)
        os.replace(staging, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _write(result: SearchResult, task: Task, config: DesignConfig, out: Path) -> None:
    atomic_write_bytes(out / "best.urdf", to_urdf(result.best, portable=True).encode())
    (pairs,) = checked_links([result.best], DEFAULT_CAPSULE_RADIUS)  # the same, for MuJoCo
    atomic_write_bytes(out / "best.xml", to_mjcf(result.best, self_collisions=pairs).encode())
    # The task and the settings, so the designs can be rebuilt and shown among their targets
    rotation = None if task.rotation is None else task.rotation[:, None]
    write_targets(out / "targets.csv", task.position[:, None].double(), rotation)
    atomic_write_json(out / "design.json", dataclasses.asdict(config))
    table = designs_table(result.history)
    atomic_write(out / "designs.parquet", lambda tmp: pq.write_table(table, tmp))
    convergence, drawing = _figures(result, task, config, out)
    best = result.best_record
    front = pareto_front(result.history)
    blocks = [
        ("h1", "Design search"),
        (
            "p",
            f"{len(task.position)} targets ({'with' if task.rotation is not None else 'without'} "
            f"orientation), reached within {config.tolerance_mm:g} mm and "
            f"{config.tolerance_deg:g}° by the exact IK; {config.method}, "
            f"{len(result.history)} exact evaluations, seed {config.seed} on "
            f"{torch.get_num_threads()} torch threads; joint counts "
            f"{', '.join(map(str, config.dof))}; objective = reached fraction − "
            f"{config.size_weight:g} × size.",
        ),
        (
            "table",
            ["best design", "reached", "size (m)", "DOF", "at evaluation", "seconds"],
            [
                [
                    "best.urdf",
                    f"{100 * best.reached:.1f}%",
                    f"{best.size:.3f}",
                    best.design.dof,
                    best.evaluation + 1,
                    f"{best.seconds:.1f}",
                ]
            ],
        ),
        (
            "img",
            convergence,
            "The best design so far, by exact evaluations and by seconds; "
            "every design's reached fraction against its size, and the Pareto front.",
        ),
        ("img", drawing, "The best design in some of its IK solutions among the targets."),
        ("h2", "Pareto front"),
        (
            "table",
            ["size (m)", "reached", "DOF", "evaluation"],
            [
                [f"{r.size:.3f}", f"{100 * r.reached:.1f}%", r.design.dof, r.evaluation + 1]
                for r in front
            ],
        ),
    ]
    atomic_write_bytes(out / "report.md", to_markdown(blocks).encode())
    atomic_write_bytes(out / "report.html", to_html(blocks).encode())


def design_for(targets: Path, config: DesignConfig, out: Path) -> dict:
    """`robot-embed design`: search for the arm that reaches the targets of file
    ``targets`` (a progress bar on a terminal), write the folder ``out`` and return
    :func:`summary`'s record."""
    from tqdm import tqdm

    check_out(out)
    position, rotation = target_tensors(read_targets(targets, 1))
    task = Task(position[:, 0], None if rotation is None else rotation[:, 0])
    task.check_reach(config)
    with tqdm(total=config.budget, desc="design", unit="design", disable=None) as bar:
        result = search(task, config, progress=lambda done: bar.update(done - bar.n))
    write_outputs(result, task, config, out)
    return summary(result, config, out) | {"targets": len(position)}


def summary(result: SearchResult, config: DesignConfig, out: Path) -> dict:
    """`robot-embed design --json`'s one object: the best design and what it cost."""
    best = result.best_record
    return {
        "method": config.method,
        "reached_fraction": best.reached,
        "size_m": best.size,
        "dof": best.design.dof,
        "evaluations": len(result.history),
        "seconds": result.history[-1].seconds,
        "torch_threads": torch.get_num_threads(),  # the search's path depends on it
        "best_urdf": str(out / "best.urdf"),
        "best_mjcf": str(out / "best.xml"),
    }


def summary_line(record: dict, out: Path) -> str:
    """:func:`design_for`'s record as the line `robot-embed design` prints."""
    return (
        f"best design: {100 * record['reached_fraction']:.1f}% of {record['targets']} targets "
        "reached, "
        f"{record['dof']} joints, size {record['size_m']:.3f} m ({record['evaluations']} exact "
        f"evaluations, {record['seconds']:.1f} s); wrote {out}"
    )
