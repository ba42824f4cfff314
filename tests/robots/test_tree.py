import math

import numpy as np
import pytest

from robot_embed.robots import KinematicTree, reacher, sample_reachers


def test_reacher_layout():
    tree = reacher([0.3, 0.2, 0.1])
    assert tree.parents.tolist() == [-1, 0, 1, 2]
    assert tree.link_lengths.tolist() == [0.0, 0.3, 0.2, 0.1]
    assert tree.n_joints == 3 and tree.joint_nodes.tolist() == [0, 1, 2]
    assert tree.is_end_effector.tolist() == [False, False, False, True]
    assert tree.joint_lower[0] == -math.pi and tree.joint_upper[1] == pytest.approx(
        math.radians(170)
    )
    assert tree.is_chain and tree.primary_end_effector == 3


def test_branching_tree_properties(fork):
    assert fork.end_effectors.tolist() == [3, 4]
    assert fork.n_joints == 3 and not fork.is_chain
    assert fork.path_to_primary.tolist() == [0, 1, 2, 3]
    assert fork.depth.tolist() == [0, 1, 2, 3, 2]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"link_lengths": [0.0, 0.3, -0.2]}, "got -0.2 at link 2"),
        ({"parents": [-1, 0, -1]}, "pre-order"),
        ({"parents": [0, 0, 1]}, "root"),
        ({"joint_lower": [-1.0, 2.0, 0.0], "joint_upper": [1.0, 1.0, 0.0]}, "at joint 1"),
        ({"joint_upper": [4.0, 1.0, 0.0]}, "-pi <= lower"),
        ({"link_lengths": [0.0, math.nan, 0.2]}, "finite link_lengths"),
        ({"joint_lower": [-1.0, -1.0, -0.5]}, "end-effector node 2"),
        ({"link_lengths": [0.0, 0.3]}, "one value per node"),
    ],
)
def test_validation_names_the_bad_value(change, message):
    base = {
        "parents": [-1, 0, 1],
        "link_lengths": [0.0, 0.3, 0.2],
        "joint_lower": [-1.0, -1.0, 0.0],
        "joint_upper": [1.0, 1.0, 0.0],
    }
    base.update(change)
    with pytest.raises(ValueError, match=message):
        KinematicTree(**{k: np.asarray(v) for k, v in base.items()})


def test_pre_order_rejects_interleaved_subtrees():
    # 0 -> 1, 0 -> 2, then 3 under 1: node 3's parent is no longer on the current path.
    with pytest.raises(ValueError, match="pre-order"):
        KinematicTree(
            parents=np.array([-1, 0, 0, 1]),
            link_lengths=np.array([0.0, 0.1, 0.1, 0.1]),
            joint_lower=np.zeros(4),
            joint_upper=np.zeros(4),
        )


def test_sample_reachers_ranges():
    trees = sample_reachers(4, 50, np.random.default_rng(0), (0.1, 0.4))
    lengths = np.stack([t.link_lengths[1:] for t in trees])
    assert lengths.shape == (50, 4)
    assert lengths.min() >= 0.1 and lengths.max() <= 0.4
    assert len({t.link_lengths.tobytes() for t in trees}) == 50


def test_arrays_are_read_only():
    tree = reacher([0.2, 0.2])
    with pytest.raises(ValueError):
        tree.link_lengths[1] = 1.0
