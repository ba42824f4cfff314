"""LoadedRun on spatial runs: FK of every EE, learned IK, exact IK from learned seeds."""

import numpy as np
import pytest
import torch

from robot_embed import load_run
from robot_embed.batching.tree_batch import StructureTable
from robot_embed.config.ik import IKConfig
from robot_embed.errors import InputError
from robot_embed.evaluation.ik_samples import _repeat
from robot_embed.evaluation.ik_seeds import STARTS, compare_seeds, reachable_targets
from robot_embed.kinematics.ik import REFINE_SEED, solve_robots
from robot_embed.kinematics.ik_setup import random_joint_positions, residuals
from robot_embed.kinematics.table import forward_kinematics
from robot_embed.pretrained import default_run
from robot_embed.robots import read_urdf
from robot_embed.robots.real import pybullet_data_path

PANDA = pybullet_data_path() / "franka_panda/panda.urdf"
A1 = pybullet_data_path() / "a1/a1.urdf"
KUKA = pybullet_data_path() / "kuka_iiwa/model.urdf"


@pytest.fixture(scope="module")
def tree_run(spatial_runs):
    return load_run(spatial_runs / "tree")


def test_fk_gives_every_ee_of_real_robots_never_trained_on(tree_run):
    robots = [read_urdf(PANDA), read_urdf(A1)]
    q = torch.zeros(2, max(r.n_joints for r in robots))
    frames = tree_run.forward_kinematics(robots, q)
    assert frames.position.shape == (2, 4, 3) and frames.rotation.shape == (2, 4, 3, 3)
    assert torch.isfinite(frames.position).all()
    # Past a robot's EEs: zeros (the Panda has three).
    assert torch.equal(frames.position[0, 3], torch.zeros(3))
    r = frames.rotation[1]
    torch.testing.assert_close(r @ r.transpose(-1, -2), torch.eye(3).expand(4, 3, 3))


@pytest.mark.parametrize("path", [KUKA, A1])
def test_refined_ik_reaches_every_ee_to_a_micrometre(tree_run, path):
    robot = read_urdf(path)
    _, targets = reachable_targets(robot, 16, seed=2)
    count = targets.position.shape[0]
    position, rotation = targets.position.float(), targets.rotation.float()
    seed = tree_run.ik_seeds([robot] * count, position, rotation)
    result = solve_robots([robot] * count, position, rotation, seed=seed)
    assert bool((result.residual <= 1e-6).all()) and bool((result.angle_residual <= 1e-6).all())
    # The residual is measured, not reported: exact FK of the answer hits the targets.
    frames = forward_kinematics(robot, result.joint_positions[:, : robot.n_joints].double())
    reached = frames.position[:, list(robot.end_effectors)]
    assert float((reached - targets.position).norm(dim=-1).max()) <= 1e-6
    lower = torch.as_tensor(robot.joint_lower[robot.joint_nodes])
    upper = torch.as_tensor(robot.joint_upper[robot.joint_nodes])
    q = result.joint_positions[:, : robot.n_joints].double()
    assert bool(((q >= lower - 1e-9) & (q <= upper + 1e-9)).all())


def test_refinement_keeps_the_targets_double_precision(tree_run):
    """A robot without spare DOF reaches a double-precision target to 1e-8 only if the
    target is not rounded to float32 on the way (the network's input alone is)."""
    robot = read_urdf(pybullet_data_path() / "TwoJointRobot_wo_fixedJoints.urdf")
    _, targets = reachable_targets(robot, 16, seed=5)
    seed = tree_run.ik_seeds([robot] * 16, targets.position, targets.rotation)
    result = solve_robots([robot] * 16, targets.position, targets.rotation, seed=seed)
    assert float(result.residual.max()) <= 1e-8
    assert float(result.angle_residual.max()) <= 1e-8


def test_unrefined_ik_reports_its_own_residual(tree_run):
    robot = read_urdf(PANDA)
    _, targets = reachable_targets(robot, 8, seed=3)
    seed = tree_run.ik_seeds([robot] * 8, targets.position.float())
    result = solve_robots([robot] * 8, targets.position.float(), seed=seed, refine=False)
    assert bool((result.iterations == 0).all()) and bool((result.residual > 1e-6).any())


def test_descent_moves_the_decoders_answer_toward_the_targets():
    """On the shipped run: 0 steps is the decoder alone; the descent through the learned FK
    brings the EE (by exact FK) far closer to the targets and stays inside the limits."""
    run = load_run(default_run())
    robot = read_urdf(KUKA)
    _, targets = reachable_targets(robot, 32, seed=4)
    table, index = StructureTable([robot]), torch.zeros(32, dtype=torch.long)
    position, rotation = targets.position.float(), targets.rotation.float()
    width = robot.n_joints

    def exact_distance(q: torch.Tensor) -> float:
        reached = forward_kinematics(robot, q.double()).position[:, robot.end_effectors[0]]
        return float((reached - targets.position[:, 0]).norm(dim=-1).median())

    decoder = run.ik_answers(table, index, position, rotation, width, 0).joint_positions[:, 0]
    again = run.ik_answers(table, index, position, rotation, width, 0).joint_positions[:, 0]
    descended = run.ik_answers(table, index, position, rotation, width, 100).joint_positions[:, 0]
    assert torch.equal(decoder, again)
    assert exact_distance(descended) < 0.5 * exact_distance(decoder)
    lower = torch.as_tensor(robot.joint_lower[robot.joint_nodes]).float()
    upper = torch.as_tensor(robot.joint_upper[robot.joint_nodes]).float()
    assert bool(((descended >= lower - 1e-6) & (descended <= upper + 1e-6)).all())


@pytest.mark.parametrize(
    "targets",
    [
        torch.zeros(1, 2, 3),  # two EEs for a robot of four
        [[0.1, 0.2, 0.3]],  # a plain list, one EE
        torch.full((1, 4, 3), float("nan")),
        torch.full((1, 4, 3), float("inf")),
        torch.zeros(0, 4, 3),
        "feet",
    ],
)
def test_ik_targets_must_match_the_robots_ees(tree_run, targets):
    robot = read_urdf(A1)
    with pytest.raises(InputError, match="EE targets"):
        tree_run.inverse_kinematics([robot], targets)


def test_seeding_targets_are_not_among_the_solvers_random_candidates():
    """The refinement's random candidates must not hold the targets' own poses (a shared
    stream once solved every 'learned' kuka target in one LM iteration)."""
    robot = read_urdf(PANDA)
    group, targets = reachable_targets(robot, 64, seed=REFINE_SEED)
    rows = torch.zeros(64, dtype=torch.long)
    q = random_joint_positions(group, rows, torch.Generator().manual_seed(REFINE_SEED))
    candidates = group.fk(rows, q)[group.end_effectors].position
    gap = (candidates - targets.position).norm(dim=-1).amax(0)
    assert float(gap.min()) > 1e-3


def test_seeding_comparison_uses_the_same_targets_and_solver(tree_run):
    robot = read_urdf(PANDA)
    result = compare_seeds(tree_run, robot, 32, 0, IKConfig())
    for start in STARTS:
        entry = result[start]
        # reachable full poses of the Panda: 48 restarts solve every one from any start
        assert entry["solved"] == 1.0 and entry["mean_iterations"] > 0
        assert entry["seconds"] > 0 and np.isfinite(entry["targets_per_second"])


@pytest.fixture(scope="module")
def mixture_run(spatial_runs):
    return load_run(spatial_runs / "mixture")


def test_sample_ik_draws_every_hypothesis_best_scored_first(mixture_run, tree_run):
    robot = read_urdf(KUKA)
    _, targets = reachable_targets(robot, 8, seed=3)
    robots = [robot] * 8
    samples = mixture_run.sample_ik(robots, targets.position, targets.rotation, 4, 0)
    assert samples.shape == (8, 4, robot.n_joints)
    # Distinct configurations, not one answer repeated.
    assert float((samples[:, 1:] - samples[:, :1]).abs().amax()) > 1e-3
    one_shot = mixture_run.inverse_kinematics(
        robots, targets.position, targets.rotation, descent_steps=0
    )
    torch.testing.assert_close(samples[:, 0], one_shot)
    torch.testing.assert_close(
        mixture_run.sample_ik(robots, targets.position, targets.rotation, 2, 0), samples[:, :2]
    )
    for run, k in ((mixture_run, 5), (tree_run, 2), (mixture_run, 0)):
        with pytest.raises(InputError, match="IK hypothes"):
            run.sample_ik(robots, targets.position, targets.rotation, k=k)


def test_every_sample_descends_in_one_batch_as_the_top_one_does_alone():
    """Copy i of a target takes hypothesis i: the top sample moved with the others is the
    one-shot answer moved alone; the shipped run's samples end nearer by exact FK and
    inside the limits."""
    run, robot = load_run(default_run()), read_urdf(KUKA)
    group, targets = reachable_targets(robot, 8, seed=3)
    robots, steps = [robot] * 8, 20
    raw = run.sample_ik(robots, targets.position, targets.rotation, 4, 0)
    moved = run.sample_ik(robots, targets.position, targets.rotation, 4, steps)
    alone = run.inverse_kinematics(robots, targets.position, targets.rotation, descent_steps=steps)
    # Equal up to Adam's epsilon against a loss averaged over 32 samples instead of 8; a
    # wrong hypothesis would be radians off.
    torch.testing.assert_close(moved[:, 0], alone, atol=2e-3, rtol=0)
    assert float((moved[:, 1:] - moved[:, :1]).abs().amax()) > 0.1  # not one hypothesis

    def error(q: torch.Tensor) -> torch.Tensor:
        index = torch.zeros(32, dtype=torch.long)
        return residuals(group, index, q.flatten(0, 1).double(), _repeat(targets, 4))[0]

    assert float(error(moved).median()) < 0.5 * float(error(raw).median())
    lower, upper = group.lower[0, group.joint_nodes], group.upper[0, group.joint_nodes]
    assert bool(((moved >= lower - 1e-6) & (moved <= upper + 1e-6)).all())
    with pytest.raises(InputError, match="descent_steps"):
        run.sample_ik(robots, targets.position, targets.rotation, 4, -1)


@pytest.mark.parametrize("init", ["model", "random"])
def test_every_start_is_refined_to_a_micrometre(mixture_run, init):
    robot = read_urdf(KUKA)
    _, targets = reachable_targets(robot, 16, seed=4)
    robots, position, rotation = [robot] * 16, targets.position, targets.rotation

    def solve(steps: int) -> torch.Tensor:
        seed = mixture_run.ik_seeds(robots, position, rotation, steps) if init == "model" else None
        result = solve_robots(robots, position, rotation, seed=seed)
        assert bool(result.solved(IKConfig()).all())
        return result.joint_positions

    # A fixed answer for fixed input: the seeds and the solver's random starts are seeded.
    torch.testing.assert_close(solve(3), solve(3), rtol=0, atol=0)


def test_random_starts_have_no_unrefined_answer(mixture_run):
    robot = read_urdf(KUKA)
    _, targets = reachable_targets(robot, 2, seed=4)
    with pytest.raises(InputError, match="pass seed="):
        solve_robots([robot] * 2, targets.position, refine=False)
    with pytest.raises(InputError, match="--init"):
        IKConfig(init="learned")


def test_a_robot_larger_than_any_trained_on_is_warned_about_once(tree_run, caplog):
    import logging

    from robot_embed.robots.families import sample_family

    largest = tree_run.config.structure.max_nodes
    big = next(
        t
        for n in range(4, 9)
        for t in sample_family("legged", n, 1, np.random.default_rng(n))
        if t.n_nodes > largest
    )
    with caplog.at_level(logging.WARNING, logger="robot_embed"):
        tree_run.embed_structure([big])
        tree_run.embed_structure([big, big])
    lines = [r.getMessage() for r in caplog.records if "extrapolation" in r.getMessage()]
    assert len(lines) == 1 and f"up to {largest}" in lines[0]
