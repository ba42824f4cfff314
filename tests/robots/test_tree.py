import dataclasses
import math

import numpy as np
import pytest

from robot_embed.robots import KinematicTree, describe, planar_tree, reacher, sample_reachers
from robot_embed.robots.families import sample_family
from robot_embed.robots.tree import CONTINUOUS, NONE, PRISMATIC, REVOLUTE, printable


def test_reacher_layout():
    tree = reacher([0.3, 0.2, 0.1])
    assert tree.parents.tolist() == [-1, 0, 1, 2]
    assert tree.link_lengths.tolist() == [0.0, 0.3, 0.2, 0.1]
    assert tree.n_joints == 3 and tree.joint_nodes.tolist() == [0, 1, 2]
    assert tree.joint_types.tolist() == [CONTINUOUS, REVOLUTE, REVOLUTE, NONE]
    assert tree.is_end_effector.tolist() == [False, False, False, True]
    assert tree.joint_lower[0] == -math.pi and tree.joint_upper[1] == pytest.approx(
        math.radians(170)
    )
    assert tree.is_chain and tree.primary_end_effector == 3 and tree.is_planar
    # The planar reacher is the spatial tree with z axes and offsets along x.
    assert tree.axis[:3].tolist() == [[0.0, 0.0, 1.0]] * 3
    assert tree.origin_xyz[1].tolist() == [0.3, 0.0, 0.0]
    assert np.array_equal(tree.origin_rotation, np.broadcast_to(np.eye(3), (4, 3, 3)))


def test_branching_tree_properties(fork):
    assert fork.end_effectors.tolist() == [3, 4]
    assert fork.n_joints == 3 and not fork.is_chain
    assert fork.path_to_primary.tolist() == [0, 1, 2, 3]
    assert fork.depth.tolist() == [0, 1, 2, 3, 2]
    assert fork.ancestor_matrix[1].tolist() == [False, True, True, True, True]


def _spatial(**changes):
    base = {
        "parents": np.array([-1, 0, 1]),
        "joint_types": np.array([REVOLUTE, PRISMATIC, NONE]),
        "origin_xyz": np.array([[0, 0, 0.1], [0, 0.2, 0], [0, 0, 0.1]], dtype=float),
        "origin_rotation": np.broadcast_to(np.eye(3), (3, 3, 3)).copy(),
        "axis": np.array([[0, 0, 1], [1, 0, 0], [0, 0, 0]], dtype=float),
        "joint_lower": np.array([-1.0, 0.0, 0.0]),
        "joint_upper": np.array([1.0, 0.3, 0.0]),
    }
    base.update(changes)
    return KinematicTree(**base)


def test_spatial_tree_and_reach():
    tree = _spatial()
    assert not tree.is_planar and tree.n_joints == 2
    # Longest root-to-EE path: 0.1 + 0.2 + 0.3 (prismatic stroke) + 0.1.
    assert tree.reach == pytest.approx(0.7)
    summary = describe(tree)
    assert [j["type"] for j in summary["joints"]] == ["revolute", "prismatic"]
    assert summary["joints"][1]["parent"] == summary["joints"][0]["name"]
    assert summary["dof"] == 2 and summary["end_effectors"] == [tree.link_names[2]]


def test_reach_is_the_longest_path_not_a_search():
    # Ten 0.1 m links: the reach is exactly 1.0 m (a search from random poses falls short).
    assert reacher([0.1] * 10).reach == pytest.approx(1.0)
    assert reacher([0.2] * 30).reach == pytest.approx(6.0)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"parents": np.array([-1, 0, -1])}, "pre-order"),
        ({"parents": np.array([0, 0, 1])}, "root"),
        ({"joint_lower": np.array([2.0, 0.0, 0.0])}, "lower <= upper"),
        ({"origin_xyz": np.array([[0, 0, np.nan], [0, 0, 0], [0, 0, 0]])}, "finite origin_xyz"),
        ({"axis": np.array([[0, 0, 2.0], [1, 0, 0], [0, 0, 0]])}, "unit joint axis"),
        ({"joint_types": np.array([REVOLUTE, REVOLUTE, REVOLUTE])}, "end-effector leaf"),
        ({"joint_types": np.array([REVOLUTE, NONE, NONE])}, "expected a joint at inner"),
        ({"joint_types": np.array([REVOLUTE, CONTINUOUS, NONE])}, "-pi..pi"),
        ({"joint_upper": np.array([1.0, 0.3, 0.5])}, "limits 0..0"),
        ({"joint_types": np.array([7, 1, 0])}, "type code"),
        ({"origin_rotation": np.zeros((3, 3, 3))}, "rotation matrix"),
        ({"mimic_source": np.array([-1, 1, -1])}, "mimic node 1"),
        ({"joint_lower": np.array([-1.0, 0.0])}, "shape"),
        ({"auxiliary": np.array([False, True, False])}, "auxiliary flags on leaves"),
        ({"auxiliary": np.array([False, True])}, "one auxiliary flag per node"),
        ({"auxiliary": np.array([False, False, True])}, "not auxiliary"),
    ],
)
def test_validation_names_the_bad_value(change, message):
    with pytest.raises(ValueError, match=message):
        _spatial(**change)


def test_unbounded_prismatic_only():
    tree = _spatial(
        joint_lower=np.array([-1.0, -np.inf, 0.0]), joint_upper=np.array([1.0, np.inf, 0.0])
    )
    assert math.isinf(tree.reach) and describe(tree)["reach_m"] is None
    with pytest.raises(ValueError, match="finite joint_lower"):
        _spatial(joint_lower=np.array([-np.inf, 0.0, 0.0]))


def test_planar_tree_validation():
    with pytest.raises(ValueError, match="got -0.2 at link 2"):
        planar_tree([-1, 0, 1], [0.0, 0.3, -0.2], [-1, -1, 0], [1, 1, 0])
    with pytest.raises(ValueError, match="one value per node"):
        planar_tree([-1, 0, 1], [0.0, 0.3], [-1, -1, 0], [1, 1, 0])


def test_sample_reachers_ranges():
    trees = sample_reachers(4, 50, np.random.default_rng(0), (0.1, 0.4))
    lengths = np.stack([t.link_lengths[1:] for t in trees])
    assert lengths.shape == (50, 4)
    assert lengths.min() >= 0.1 and lengths.max() <= 0.4
    assert len({t.link_lengths.tobytes() for t in trees}) == 50


def test_arrays_are_read_only():
    tree = reacher([0.2, 0.2])
    with pytest.raises(ValueError):
        tree.origin_xyz[1, 0] = 1.0


def test_names_are_printed_safely():
    assert printable("arm\nfake line") == "arm\\nfake line"
    assert printable("plain_name") == "plain_name"
    assert "\x1b" not in printable("red\x1b[31m")


def test_the_primary_ee_is_the_first_aimed_one():
    # A reader that puts a loop's anchor leaf first in pre-order: the primary EE (planar
    # datasets, planar IK, the embeddings' reach) is the first leaf a user aims.
    gripper = sample_family("parallel_gripper", 0, 1, np.random.default_rng(0))[0]
    first, second = gripper.end_effectors[:2]
    auxiliary = np.zeros(gripper.n_nodes, dtype=bool)
    auxiliary[first] = True
    flipped = dataclasses.replace(gripper, auxiliary=auxiliary)
    assert gripper.primary_end_effector == first
    assert flipped.primary_end_effector == second and flipped.aimed[0] == 1
