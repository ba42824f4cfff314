"""Where exact IK's wall time goes: the hard targets and how often a start converges."""

import math

from robot_embed.config.ik import IKConfig
from robot_embed.evaluation import ik_seeds
from robot_embed.robots import read_urdf
from robot_embed.robots.real import pybullet_data_path
from robot_embed.runs import load_run


def test_hard_targets_counts_the_slow_ones_and_single_start_success(spatial_runs, monkeypatch):
    run, kuka = (
        load_run(spatial_runs / "mixture"),
        read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf"),
    )
    none = ik_seeds.hard_targets(run, kuka, 6, 0, IKConfig())
    assert none["hard"] == 0 and math.isnan(none["converge_from_model"])
    assert none["loop_iterations"] >= none["median_iterations"] > 0
    monkeypatch.setattr(ik_seeds, "HARD_ITERATIONS", 0)  # every target is hard
    every = ik_seeds.hard_targets(run, kuka, 6, 0, IKConfig())
    assert every["hard"] == 6
    # 24 single random starts on reachable KUKA poses: some converge, not all
    assert 0 < every["converge_from_random"] < 1
    # a share of the 6 x k model starts, and the same share again: the starts are seeded
    share = every["converge_from_model"] * 6 * run.hypotheses
    assert abs(share - round(share)) < 1e-9
    assert ik_seeds.hard_targets(run, kuka, 6, 0, IKConfig()) == every
