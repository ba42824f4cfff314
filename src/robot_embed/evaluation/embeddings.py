"""Embedding quality in numbers: kNN accuracy, linear probes, t-SNE trustworthiness.

The paper only showed t-SNE pictures; these scores check what the pictures claim. Probes
are fitted on robots (or poses) seen in training and scored on held-out ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from openTSNE import TSNE
from sklearn.linear_model import LinearRegression
from sklearn.manifold import trustworthiness
from sklearn.metrics import r2_score
from sklearn.neighbors import KNeighborsClassifier
from torch import Tensor

from robot_embed.batching.tree_batch import StructureTable
from robot_embed.data.dataset import RobotDataset
from robot_embed.runs import LoadedRun


@dataclass
class EmbeddingSet:
    """Embeddings with what they are coloured and probed by.

    Shapes: z (M, D); joints (M,); first_feature (M,) (first link length, or first
    joint angle); train (M,) bool, the rows probes are fitted on.
    """

    z: np.ndarray
    joints: np.ndarray
    first_feature: np.ndarray
    train: np.ndarray
    targets: dict[str, np.ndarray]


def structure_set(run: LoadedRun, data: RobotDataset, table: StructureTable) -> EmbeddingSet:
    """Every robot's structure embedding; held-out robots are the probes' test rows."""
    index = torch.arange(len(data.trees))
    z = run.embed_table(table, index, "structure").numpy()
    first = np.asarray([t.link_lengths[1] for t in data.trees])
    reach = np.asarray([t.link_lengths[t.path_to_primary].sum() for t in data.trees])
    train = ~data.structure_test.numpy()
    if train.all() or not train.any():  # no held-out robots: fall back to every 5th robot
        train = np.arange(len(data.trees)) % 5 != 0
    return EmbeddingSet(
        z=z,
        joints=data.n_joints.numpy(),
        first_feature=first,
        train=train,
        targets={"first_link_length": first, "total_reach": reach},
    )


def probe_poses(data: RobotDataset, count: int, seed: int) -> tuple[Tensor, np.ndarray]:
    """``count`` random training and ``count`` test poses of seen robots, and which are
    the training ones."""
    generator = torch.Generator().manual_seed(seed)
    picks = []
    for split in ("train", "test"):
        index = data.pose_indices(split, "train")
        picks.append(index[torch.randperm(index.numel(), generator=generator)[:count]])
    train = np.arange(sum(p.numel() for p in picks)) < picks[0].numel()
    return torch.cat(picks), train


def pose_set(
    run: LoadedRun, data: RobotDataset, table: StructureTable, count: int, seed: int
) -> EmbeddingSet:
    """Pose embeddings of ``count`` training and ``count`` test poses (seen robots)."""
    index, train = probe_poses(data, count, seed)
    structure = data.pose_structure[index]
    angles = data.joint_angles[index]
    z = run.embed_table(table, structure, "pose", angles).numpy()
    first = angles[:, 0].numpy()
    return EmbeddingSet(
        z=z,
        joints=data.n_joints[structure].numpy(),
        first_feature=first,
        train=train,
        targets={
            "first_angle_sincos": np.stack([np.sin(first), np.cos(first)], -1),
            "ee_position": data.ee[index].numpy(),
        },
    )


def knn_accuracy(s: EmbeddingSet, k: int = 5) -> float:
    """Accuracy of the joint count from the k nearest training embeddings."""
    model = KNeighborsClassifier(n_neighbors=min(k, int(s.train.sum())))
    model.fit(s.z[s.train], s.joints[s.train])
    return float((model.predict(s.z[~s.train]) == s.joints[~s.train]).mean())


def linear_probe_r2(s: EmbeddingSet, name: str) -> float:
    """R² on the test rows of a linear map from the embedding to ``targets[name]``."""
    y = s.targets[name]
    model = LinearRegression().fit(s.z[s.train], y[s.train])
    return float(r2_score(y[~s.train], model.predict(s.z[~s.train])))


def quality(s: EmbeddingSet, with_knn: bool) -> dict[str, float]:
    scores = {f"r2_{name}": linear_probe_r2(s, name) for name in s.targets}
    if with_knn:
        scores["knn_accuracy_joints"] = knn_accuracy(s)
    return scores


def tsne(z: np.ndarray, seed: int, max_points: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """(rows used, 2-D t-SNE) of at most ``max_points`` embeddings (openTSNE)."""
    rng = np.random.default_rng(seed)
    rows = np.sort(rng.permutation(z.shape[0])[:max_points])
    points = z[rows].astype(np.float64)
    perplexity = float(min(30.0, max(2.0, (rows.size - 1) / 3.0)))
    embedding = TSNE(perplexity=perplexity, n_jobs=2, random_state=seed, verbose=False).fit(points)
    return rows, np.asarray(embedding)


def tsne_trustworthiness(z: np.ndarray, z2d: np.ndarray, k: int = 10) -> float:
    """How well the 2-D map keeps each point's nearest neighbours (1 is perfect)."""
    return float(trustworthiness(z, z2d, n_neighbors=min(k, (z.shape[0] - 1) // 2)))


def embedding_spread(z: Tensor | np.ndarray) -> float:
    """Mean per-dimension standard deviation: near 0 means collapsed embeddings."""
    return float(np.asarray(z).std(axis=0).mean())


@dataclass
class TsneMap:
    """A 2-D map of embeddings. Shapes: points (M, 2); joints, first_feature (M,);
    rows (M,) into the embedded set (for poses: into :func:`probe_poses`)."""

    points: np.ndarray
    joints: np.ndarray
    first_feature: np.ndarray
    rows: np.ndarray


def study(
    run: LoadedRun,
    data: RobotDataset,
    table: StructureTable,
    which: str,
    seed: int,
    tsne_points: int,
    probe_count: int,
) -> tuple[dict[str, float], TsneMap]:
    """Scores and the t-SNE map of a run's structure or pose embeddings: at most
    ``tsne_points`` mapped; ``which="pose"``: ``probe_count`` training and as many test
    poses."""
    if which == "structure":
        s = structure_set(run, data, table)
    else:
        s = pose_set(run, data, table, probe_count, seed)
    scores = quality(s, with_knn=which == "structure")
    rows, points = tsne(s.z, seed, tsne_points)
    scores["tsne_trustworthiness"] = tsne_trustworthiness(s.z[rows], points)
    scores["spread"] = embedding_spread(s.z)
    return scores, TsneMap(points, s.joints[rows], s.first_feature[rows], rows)
