import numpy as np
import pytest

from robot_embed.evaluation.embeddings import (
    EmbeddingSet,
    embedding_spread,
    knn_accuracy,
    linear_probe_r2,
    tsne,
    tsne_trustworthiness,
)


def _set(z, joints, target):
    train = np.arange(z.shape[0]) % 4 != 0
    return EmbeddingSet(
        z=z, joints=joints, first_feature=target, train=train, targets={"t": target}
    )


def test_knn_accuracy_separable_and_random():
    rng = np.random.default_rng(0)
    joints = np.repeat([2, 3, 4], 40)
    separated = rng.normal(size=(120, 8)) * 0.1 + joints[:, None]
    assert knn_accuracy(_set(separated, joints, joints.astype(float))) == 1.0
    noise = rng.normal(size=(120, 8))
    assert knn_accuracy(_set(noise, joints, joints.astype(float))) < 0.7


def test_linear_probe_r2():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(200, 8))
    linear = z @ rng.normal(size=8) + 0.5
    assert linear_probe_r2(_set(z, np.zeros(200), linear), "t") == pytest.approx(1.0)
    unrelated = rng.normal(size=200)
    assert linear_probe_r2(_set(z, np.zeros(200), unrelated), "t") < 0.2


def test_tsne_and_trustworthiness():
    rng = np.random.default_rng(0)
    z = np.concatenate([rng.normal(size=(100, 8)), rng.normal(size=(100, 8)) + 6])
    rows, points = tsne(z, seed=0, max_points=150)
    assert rows.shape == (150,) and points.shape == (150, 2)
    assert tsne_trustworthiness(z[rows], points) > 0.8
    plane = rng.normal(size=(100, 2))
    assert tsne_trustworthiness(plane, plane) == pytest.approx(1.0)


def test_spread_detects_collapse():
    assert embedding_spread(np.ones((50, 8)) + 1e-6 * np.arange(50)[:, None]) < 1e-4
    assert embedding_spread(np.random.default_rng(0).normal(size=(50, 8))) > 0.5
