"""The paper's figures as PNG files (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from robot_embed.config.evaluation import FigureConfig
from robot_embed.data.dataset import RobotDataset
from robot_embed.evaluation.embeddings import TsneMap
from robot_embed.io import atomic_write
from robot_embed.kinematics.table import forward_kinematics

JOINT_COLOURS = {2: "tab:blue", 3: "tab:orange", 4: "tab:green", 5: "tab:red", 6: "tab:purple"}


def save_figure(figure: Figure, out: str | Path) -> Path:
    """Write ``figure`` as a PNG atomically and close it."""
    out = Path(out)
    atomic_write(out, lambda tmp: figure.savefig(tmp, format="png", dpi=130, bbox_inches="tight"))
    plt.close(figure)
    return out


def _scatter_by_joints(ax: plt.Axes, x: np.ndarray, y: np.ndarray, joints: np.ndarray) -> None:
    for n in np.unique(joints):
        mask = joints == n
        ax.scatter(
            x[mask],
            y[mask],
            s=2,
            alpha=0.4,
            color=JOINT_COLOURS.get(int(n)),
            label=f"{n} joints",
            rasterized=True,
        )
    ax.legend(markerscale=5, fontsize=8)


def plot_data_distribution(
    dataset: RobotDataset,
    out: str | Path,
    max_points: int = FigureConfig.max_points,
    seed: int = FigureConfig.seed,
) -> Path:
    """First vs second node feature, coloured by joint count (the paper's Fig. 5):
    (a) structures: link lengths 1 and 2; (b) poses: joint angles 1 and 2."""
    figure, (ax_s, ax_p) = plt.subplots(1, 2, figsize=(10, 4.5))
    lengths = np.stack([t.link_lengths[1:3] for t in dataset.trees])
    joints = dataset.n_joints.numpy()
    _scatter_by_joints(ax_s, lengths[:, 0], lengths[:, 1], joints)
    ax_s.set(title="(a) structures", xlabel="link length 1 (m)", ylabel="link length 2 (m)")
    generator = torch.Generator().manual_seed(seed)
    pick = torch.randperm(dataset.n_poses, generator=generator)[:max_points]
    angles = dataset.joint_angles[pick].numpy()
    pose_joints = dataset.n_joints[dataset.pose_structure[pick]].numpy()
    _scatter_by_joints(ax_p, angles[:, 0], angles[:, 1], pose_joints)
    ax_p.set(title="(b) poses", xlabel="joint angle 1 (rad)", ylabel="joint angle 2 (rad)")
    figure.suptitle(
        f"{len(dataset.trees):,} robots, {dataset.n_poses:,} poses ({len(pick):,} drawn)"
    )
    return save_figure(figure, out)


def read_curve(run: str | Path, metric: str, split: str = "test") -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of ``metric`` in a run's metrics.csv."""
    import csv

    steps, values = [], []
    with (Path(run) / "metrics.csv").open() as handle:
        for row in csv.DictReader(handle):
            if row["split"] == split and row["metric"] == metric:
                steps.append(int(row["step"]))
                values.append(float(row["value"]))
    return np.asarray(steps), np.asarray(values)


def plot_learning_curves(
    panels: list[tuple[str, str, dict[str, str | Path]]], out: str | Path, split: str = "test"
) -> Path:
    """One panel per (title, metric, {label: run}); the paper's Fig. 6 is four of them."""
    columns = min(2, len(panels))  # one panel fills the figure; no blank half
    rows = (len(panels) + 1) // 2
    figure, axes = plt.subplots(rows, columns, figsize=(5 * columns, 3.6 * rows), squeeze=False)
    for ax, (title, metric, runs) in zip(axes.flat, panels, strict=False):
        for label, run in runs.items():
            steps, values = read_curve(run, metric, split)
            if steps.size:
                ax.plot(steps, values, marker="o", markersize=2, label=label)
        ax.set(title=title, xlabel="step", ylabel=f"{split} {metric}")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    figure.tight_layout()
    return save_figure(figure, out)


def scatter_panel(
    ax: plt.Axes, points: np.ndarray, colour: np.ndarray, title: str, categorical: bool
) -> None:
    """One t-SNE panel: categorical colours (joint counts) or a colour bar."""
    if categorical:
        _scatter_by_joints(ax, points[:, 0], points[:, 1], colour)
    else:
        image = ax.scatter(
            points[:, 0], points[:, 1], c=colour, s=2, cmap="viridis", rasterized=True
        )
        plt.colorbar(image, ax=ax, fraction=0.046, pad=0.02)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def plot_tsne_grid(
    columns: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, str]], out: str | Path
) -> Path:
    """Each column (title, 2-D points, joint counts, first feature, feature name) is drawn
    twice: coloured by joint count (top) and by the first node's feature (bottom)."""
    figure, axes = plt.subplots(2, len(columns), figsize=(3.6 * len(columns), 6.8), squeeze=False)
    for i, (title, points, joints, feature, name) in enumerate(columns):
        scatter_panel(axes[0, i], points, joints, f"{title}\nby joint count", categorical=True)
        scatter_panel(axes[1, i], points, feature, f"{title}\nby {name}", categorical=False)
    figure.tight_layout()
    return save_figure(figure, out)


def draw_arm(ax: plt.Axes, positions: np.ndarray, parents: np.ndarray, colour: str) -> None:
    """A planar tree as links (lines) and joints (dots). positions: (N, 2)."""
    for i in range(1, positions.shape[0]):
        p = parents[i]
        ax.plot(positions[[p, i], 0], positions[[p, i], 1], color=colour, linewidth=2)
    ax.scatter(positions[:1, 0], positions[:1, 1], s=40, color="black", marker="s", zorder=3)
    ax.scatter(positions[1:-1, 0], positions[1:-1, 1], s=10, color="black", zorder=3)
    ax.scatter(positions[-1:, 0], positions[-1:, 1], s=25, color="red", marker="*", zorder=4)


def plot_sampled_poses(
    ends: list[tuple[str, list[tuple[np.ndarray, np.ndarray]]]], out: str | Path
) -> Path:
    """Poses drawn as arms, one row per end of the pose-embedding cluster (paper Fig. 8).

    ``ends``: (title, [(node positions (N, 2), parents (N,)), ...]) per row.
    """
    count = max(len(arms) for _, arms in ends)
    figure, axes = plt.subplots(
        len(ends), count, figsize=(2.4 * count, 2.6 * len(ends)), squeeze=False
    )
    for row, (title, arms) in enumerate(ends):
        for col in range(count):
            ax = axes[row, col]
            ax.set_aspect("equal")
            ax.set_xlim(-1.2, 1.2)
            ax.set_ylim(-1.2, 1.2)
            ax.set_xticks([])
            ax.set_yticks([])
            if col < len(arms):
                positions, parents = arms[col]
                draw_arm(ax, positions, parents, "tab:blue" if row == 0 else "tab:orange")
                ax.set_title(f"{title}: {positions.shape[0] - 1} joints", fontsize=8)
    legend = [
        Line2D([], [], marker="s", color="black", linestyle="", label="base joint"),
        Line2D([], [], marker="o", color="black", linestyle="", markersize=4, label="joint"),
        Line2D([], [], marker="*", color="red", linestyle="", markersize=8, label="end effector"),
        Line2D([], [], color="tab:blue", linewidth=2, label="one end of the pose cluster"),
        Line2D([], [], color="tab:orange", linewidth=2, label="the other end"),
    ]
    figure.legend(handles=legend, loc="lower center", ncol=5, fontsize=8, frameon=False)
    figure.tight_layout(rect=(0, 0.06, 1, 1))
    return save_figure(figure, out)


def cluster_ends(
    pose_map: TsneMap, data: RobotDataset, pose_index: torch.Tensor, count: int = 4
) -> list[tuple[str, list[tuple[np.ndarray, np.ndarray]]]]:
    """The poses at both ends of a pose map's long (first principal) axis, as arms."""
    centred = pose_map.points - pose_map.points.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    order = np.argsort(centred @ axis)
    chosen = pose_index[torch.as_tensor(pose_map.rows)]
    ends = []
    for title, picks in (("(a) one end", order[:count]), ("(b) other end", order[-count:])):
        arms = []
        for i in picks.tolist():
            tree = data.trees[int(data.pose_structure[chosen[i]])]
            q = data.joint_angles[chosen[i], : tree.n_joints].double()[None]
            arms.append((forward_kinematics(tree, q).position[0, :, :2].numpy(), tree.parents))
        ends.append((title, arms))
    return ends


FAMILY_COLOURS = {
    "arm": "tab:blue",
    "hand": "tab:orange",
    "legged": "tab:green",
    "four_bar": "tab:red",
    "five_bar": "tab:purple",
    "delta": "tab:brown",
    "stewart": "tab:pink",
    "biped_leg": "tab:olive",
    "parallel_gripper": "tab:cyan",
}


def plot_structure_map(
    points: np.ndarray,
    families: np.ndarray,
    dof: np.ndarray,
    real: np.ndarray,
    names: list[str],
    out: str | Path,
    dof_label: str = "DOF",
) -> Path:
    """A t-SNE map of structure embeddings, twice: random robots coloured by family (left,
    the families present) and by ``dof`` (right, named ``dof_label``); real robots drawn as
    black crosses and labelled in both."""
    figure, axes = plt.subplots(1, 2, figsize=(14, 6.5))
    random = ~real
    for family, colour in FAMILY_COLOURS.items():
        rows = random & (families == family)
        if rows.any():
            axes[0].scatter(
                points[rows, 0], points[rows, 1], s=4, alpha=0.5, color=colour, label=family
            )
    axes[0].legend(markerscale=4, fontsize=8)
    image = axes[1].scatter(
        points[random, 0], points[random, 1], s=4, c=dof[random], cmap="viridis"
    )
    plt.colorbar(image, ax=axes[1], fraction=0.046, pad=0.02, label=dof_label)
    labelled = "; real robots labelled" if real.any() else ""
    for ax, title in zip(axes, ("by family", f"by {dof_label}"), strict=True):
        if real.any():
            ax.scatter(
                points[real, 0], points[real, 1], s=40, marker="x", color="black",
                label="real robots",
            )  # fmt: skip
        for i in np.flatnonzero(real):
            ax.annotate(names[i], points[i], fontsize=6, xytext=(3, 3), textcoords="offset points")
        ax.set_title(f"structure embeddings {title}{labelled}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    figure.tight_layout()
    return save_figure(figure, out)


def plot_finetuning(results: dict, out: str | Path) -> Path:
    """FK and IK position errors (medians) on one robot against the number of its poses
    trained on, fine-tuned vs from scratch. ``results[mode][count][metric]["median"]``."""
    figure, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, title in zip(
        axes, ("fk_position_mm", "ik_position_mm"), ("FK", "IK"), strict=True
    ):
        for mode, by_count in results.items():
            counts = sorted(by_count, key=int)
            ax.plot(
                [int(c) for c in counts],
                [by_count[c][key]["median"] for c in counts],
                marker="o",
                label=mode,
            )
        ax.set(
            xscale="log",
            yscale="log",
            xlabel="poses of the robot trained on",
            ylabel=f"{title} median (mm)",
        )
        ax.legend(fontsize=8)
    figure.tight_layout()
    return save_figure(figure, out)


def plot_coupler_curve(
    exact: np.ndarray,
    learned: dict[str, np.ndarray],
    robot: str,
    out: str | Path,
    from_rest: np.ndarray | None = None,
) -> Path:
    """A four-bar's coupler curve (T, 2) over a crank turn, exact and as each model
    predicts it (``learned[name]``: (T, 2)), in millimetres; equal axes. ``from_rest``
    (T, 2): the exact curve with each crank angle reached from the rest pose (as the
    data is)."""
    figure, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot(exact[:, 0] * 1e3, exact[:, 1] * 1e3, color="black", lw=2.5, label="exact")
    if from_rest is not None:
        ax.plot(from_rest[:, 0] * 1e3, from_rest[:, 1] * 1e3, "o", color="0.6", ms=4,
                zorder=0, label="exact, from the rest pose (the data)")  # fmt: skip
    for (name, curve), style in zip(learned.items(), ("-", "--", ":", "-."), strict=False):
        ax.plot(curve[:, 0] * 1e3, curve[:, 1] * 1e3, style, lw=1.4, label=f"learned: {name}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"coupler curve of {robot}, one crank turn", fontsize=9)
    ax.legend(fontsize=8)
    figure.tight_layout()
    return save_figure(figure, out)
