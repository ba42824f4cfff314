"""IKFlow-style scores of a run's IK samples."""

import torch

from robot_embed import load_run
from robot_embed.config.ik import IKConfig
from robot_embed.evaluation.ik_samples import _distinct, score_samples
from robot_embed.evaluation.ik_seeds import reachable_targets
from robot_embed.kinematics.ik_setup import random_joint_positions
from robot_embed.robots import read_urdf
from robot_embed.robots.real import pybullet_data_path

KUKA = pybullet_data_path() / "kuka_iiwa/model.urdf"
TWO_JOINTS = pybullet_data_path() / "TwoJointRobot_wo_fixedJoints.urdf"


def test_scores_are_measured_on_the_samples(spatial_runs):
    run = load_run(spatial_runs / "mixture")
    r = score_samples(run, read_urdf(KUKA), 6, 0, 4, IKConfig())
    assert r["samples"] == 4
    assert 0 <= r["best_position_mm"] <= r["sample_position_mm"]
    assert r["inside_limits"] == 1.0  # every sample is moved by the descent inside the limits
    # A redundant arm: random starts find many solutions, four samples at most four.
    assert r["distinct_from_random"] > 4 >= r["distinct_from_samples"]


def test_one_solution_reached_from_many_starts_counts_once():
    """Full-pose targets of a planar two-joint arm have one solution each: every start
    that converges finds it; a redundant arm's random starts find many."""
    robot = read_urdf(TWO_JOINTS)
    group, targets = reachable_targets(robot, 4, seed=1)
    rng = torch.Generator().manual_seed(0)
    starts = random_joint_positions(group, torch.zeros(4 * 16, dtype=torch.long), rng)
    assert _distinct(group, targets, starts, 16, IKConfig()) == 1
    group, targets = reachable_targets(read_urdf(KUKA), 2, seed=1)
    starts = random_joint_positions(group, torch.zeros(2 * 16, dtype=torch.long), rng)
    assert _distinct(group, targets, starts, 16, IKConfig()) > 4
