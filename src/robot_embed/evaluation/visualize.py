"""`robot-embed visualize`: the paper's figures drawn from a dataset or from runs, each
one call (what a figure needs is loaded here; the drawing is :mod:`figures`')."""

from __future__ import annotations

from pathlib import Path

from robot_embed.batching import StructureTable
from robot_embed.config.evaluation import FigureConfig
from robot_embed.data import load_dataset
from robot_embed.errors import InputError
from robot_embed.evaluation.embeddings import probe_poses, study
from robot_embed.evaluation.figures import (
    cluster_ends,
    plot_data_distribution,
    plot_learning_curves,
    plot_sampled_poses,
    plot_tsne_grid,
)
from robot_embed.runs import load_run


def draw_data(data: Path, out: Path, config: FigureConfig) -> None:
    """The data-distribution figure of dataset ``data`` into the PNG ``out``."""
    plot_data_distribution(load_dataset(data), out, max_points=config.max_points)


def draw_curves(runs: tuple[str, ...], out: Path, config: FigureConfig) -> None:
    """Learning curves of ``runs`` (``LABEL=RUN`` each) on one axis."""
    labelled = {}
    for item in runs:
        label, sep, path = item.partition("=")
        if not sep or not Path(path, "metrics.csv").is_file():
            raise InputError(f"--run expects LABEL=RUN with a run directory (got {item!r})")
        labelled[label] = Path(path)
    plot_learning_curves([(config.metric, config.metric, labelled)], out, config.split)


def draw_tsne(runs: tuple[Path, ...], data: Path, out: Path, config: FigureConfig) -> list[str]:
    """t-SNE maps of each run's embeddings side by side; one line of scores per run."""
    dataset = load_dataset(data)
    table = StructureTable(dataset.trees)
    which, points = config.which, config.points
    feature = "first link length (m)" if which == "structure" else "first joint angle (rad)"
    columns, lines = [], []
    for run in runs:
        scores, m = study(load_run(run, "cpu"), dataset, table, which, config.seed, points, points)
        columns.append((run.name, m.points, m.joints, m.first_feature, feature))
        lines.append(f"{run}: " + ", ".join(f"{k} {v:.3f}" for k, v in scores.items()))
    plot_tsne_grid(columns, out)
    return lines


def draw_poses(run: Path, data: Path, out: Path, config: FigureConfig) -> None:
    """Arms sampled from both ends of the pose-embedding cluster of ``run``."""
    dataset = load_dataset(data)
    points, seed = config.points, config.seed
    _, m = study(
        load_run(run, "cpu"), dataset, StructureTable(dataset.trees), "pose", seed, points, points
    )
    plot_sampled_poses(cluster_ends(m, dataset, probe_poses(dataset, points, seed)[0]), out)
