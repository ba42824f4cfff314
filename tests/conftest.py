from pathlib import Path

import numpy as np
import pytest

from robot_embed.data import GenerateConfig, generate_dataset
from robot_embed.robots import KinematicTree

TINY = GenerateConfig(joints=(2, 3), robots_per_joint=6, poses_per_robot=40, seed=3)


def branching_tree() -> KinematicTree:
    """A joint with two branches: 0 -> 1 -> {2 -> EE 3, EE 4}."""
    return KinematicTree(
        parents=np.array([-1, 0, 1, 2, 1]),
        link_lengths=np.array([0.0, 0.3, 0.2, 0.15, 0.25]),
        joint_lower=np.array([-np.pi, -2.0, -2.5, 0.0, 0.0]),
        joint_upper=np.array([np.pi, 2.0, 2.5, 0.0, 0.0]),
        link_angles=np.array([0.0, 0.0, 0.4, 0.0, -0.6]),
        name="fork",
    )


@pytest.fixture
def fork() -> KinematicTree:
    return branching_tree()


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("data") / "tiny"
    generate_dataset(out, TINY, workers=1)
    return out


@pytest.fixture(scope="session")
def toy_reproduce(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The whole pipeline at its smallest preset, run once for the session."""
    from robot_embed.reproduce import reproduce

    out = tmp_path_factory.mktemp("reproduce") / "toy"
    reproduce("toy", out, seed=0, workers=1)
    return out
