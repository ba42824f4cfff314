"""The paper's figures as PNG files (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure

from robot_embed.data.dataset import RobotDataset
from robot_embed.io import atomic_write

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
    dataset: RobotDataset, out: str | Path, max_points: int = 20_000, seed: int = 0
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
