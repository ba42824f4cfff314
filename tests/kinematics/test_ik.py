import math

import numpy as np
import pytest
import torch

from robot_embed.config.ik import IKConfig
from robot_embed.kinematics import TreeGroup
from robot_embed.kinematics.ik import solve_ik, solver_type
from robot_embed.kinematics.ik_setup import IKTargets, random_joint_positions, rotation_error
from robot_embed.kinematics.planar_ik import PlanarSolver, sample_targets, workspace_radii
from robot_embed.kinematics.spatial_ik import SpatialSolver, cholesky_solve
from robot_embed.kinematics.table import tree_groups
from robot_embed.robots import reacher, read_urdf, sample_family, sample_reachers
from tests.conftest import pybullet_data_path


def _targets_for(group: TreeGroup, robot: torch.Tensor, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    r_min, r_max = workspace_radii(group, generator)
    return sample_targets(r_min[robot], r_max[robot], generator, margin=-2e-3)


def _reachable(
    group: TreeGroup, robot: torch.Tensor, orientation: bool, seed: int = 0
) -> IKTargets:
    """Targets from FK of random joint positions inside the limits (reachable)."""
    q = random_joint_positions(group, robot, torch.Generator().manual_seed(seed))
    frames = group.fk(robot, q)[group.end_effectors]
    return IKTargets(frames.position, group.end_effectors, frames.rotation if orientation else None)


def test_native_solves_reachable_planar_targets_within_tolerance():
    trees = sample_reachers(3, 8, np.random.default_rng(0))
    group = TreeGroup.from_trees(trees)
    robot = torch.arange(8).repeat_interleave(64)
    targets = _targets_for(group, robot)
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(1))
    assert (result.residual <= 1e-6).float().mean() >= 0.995
    q = result.joint_angles
    assert torch.all(q > -math.pi) and torch.all(q <= math.pi)
    assert torch.all(q[:, 1:].abs() <= math.radians(170) + 1e-12)


def test_unequal_two_link_arm_converges_from_a_folded_start():
    """Fixed-damping DLS oscillates near the inner radius of a 0.4/0.1 arm."""
    tree = reacher([0.4, 0.1], joint_limit=math.pi)
    group = TreeGroup.from_trees([tree])
    radius = torch.linspace(0.301, 0.499, 200, dtype=torch.float64)
    phi = torch.linspace(-3, 3, 200, dtype=torch.float64)
    targets = torch.stack([radius * torch.cos(phi), radius * torch.sin(phi)], -1)
    robot = torch.zeros(200, dtype=torch.long)
    q0 = torch.zeros(200, 2, dtype=torch.float64)
    q0[:, 1] = 2.5  # folded start
    for restarts, solved in ((0, 198), (2, 200)):  # a stalled sample starts again
        settings = IKConfig(restarts=restarts)
        result = solve_ik(
            group, robot, targets, torch.Generator(), settings, seed=q0, seeds_only=True
        )
        assert int((result.residual <= 1e-6).sum()) >= solved


def test_no_target_gives_an_empty_answer():
    planar = TreeGroup.from_trees(sample_reachers(3, 2, np.random.default_rng(0)))
    kuka = TreeGroup.from_trees([read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")])
    none = torch.zeros(0, dtype=torch.long)
    for group, targets in (
        (planar, torch.zeros(0, 2, dtype=torch.float64)),
        (kuka, IKTargets(torch.zeros(0, 1, 3, dtype=torch.float64), kuka.end_effectors)),
    ):
        result = solve_ik(group, none, targets, torch.Generator())
        assert result.joint_positions.shape == (0, group.n_joints) and result.residual.numel() == 0


def test_one_link_reacher_targets_lie_on_its_circle():
    group = TreeGroup.from_trees([reacher([0.25])])
    robot = torch.zeros(64, dtype=torch.long)
    generator = torch.Generator().manual_seed(0)
    r_min, r_max = workspace_radii(group, generator)
    targets = sample_targets(r_min[robot], r_max[robot], generator)
    np.testing.assert_allclose(torch.linalg.vector_norm(targets, dim=-1), 0.25, atol=1e-9)
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(0))
    assert (result.residual <= 1e-6).all()


@pytest.mark.parametrize("orientation", [False, True])
def test_spatial_ik_on_kuka_respects_limits(orientation):
    tree = read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")
    group = TreeGroup.from_trees([tree])
    robot = torch.zeros(256, dtype=torch.long)
    targets = _reachable(group, robot, orientation)
    settings = IKConfig()
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(1), settings)
    assert result.solved(settings).double().mean() >= 0.99
    q = result.joint_positions
    lower, upper = group.lower[0, group.joint_nodes], group.upper[0, group.joint_nodes]
    assert torch.all(q >= lower) and torch.all(q <= upper)
    # The residuals are this library's FK of the answer, not the solver's own numbers.
    frames = group.fk(robot, q)[group.end_effectors]
    error = torch.linalg.vector_norm(frames.position - targets.position, dim=-1).amax(-1)
    torch.testing.assert_close(error, result.residual)
    if orientation:
        _, angle = rotation_error(targets.rotation, frames.rotation)
        torch.testing.assert_close(angle.amax(-1), result.angle_residual)


def test_several_robots_and_end_effectors_in_one_batch():
    rng = np.random.default_rng(0)
    for trees in (sample_family("arm", 5, 4, rng), sample_family("legged", 4, 3, rng)):
        for members, group in tree_groups(trees):
            robot = torch.arange(len(members)).repeat_interleave(32)
            targets = _reachable(group, robot, orientation=False)
            settings = IKConfig(restarts=10)
            result = solve_ik(group, robot, targets, torch.Generator().manual_seed(2), settings)
            assert result.solved(settings).double().mean() >= 0.95


def test_mimic_joints_follow_their_source():
    panda = read_urdf(pybullet_data_path() / "franka_panda/panda.urdf")
    group = TreeGroup.from_trees([panda])
    robot = torch.zeros(64, dtype=torch.long)
    targets = _reachable(group, robot, orientation=False)
    settings = IKConfig(restarts=10)
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(3), settings)
    assert result.solved(settings).double().mean() >= 0.9


def test_learned_seeds_are_refined_and_an_exact_seed_takes_no_step():
    tree = read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")
    group = TreeGroup.from_trees([tree])
    robot = torch.zeros(32, dtype=torch.long)
    truth = random_joint_positions(group, robot, torch.Generator().manual_seed(0))
    frames = group.fk(robot, truth)[group.end_effectors]
    targets = IKTargets(frames.position, group.end_effectors, frames.rotation)
    exact = solve_ik(group, robot, targets, torch.Generator(), seed=truth)
    assert torch.all(exact.iterations == 0) and torch.equal(exact.joint_positions, truth)
    near = solve_ik(group, robot, targets, torch.Generator(), seed=truth + 0.05)
    assert near.solved(IKConfig()).all() and near.iterations.double().mean() < 10
    with pytest.raises(ValueError, match="seeds of shape"):
        solve_ik(group, robot, targets, torch.Generator(), seed=truth[:, :3])
    # Several seeds per target: the exact one wins wherever it is among them.
    others = random_joint_positions(group, robot.repeat(3), torch.Generator().manual_seed(9))
    seeds = others.view(3, 32, -1).transpose(0, 1).clone()
    where = torch.arange(32) % 3
    seeds[torch.arange(32), where] = truth
    many = solve_ik(group, robot, targets, torch.Generator(), seed=seeds)
    assert torch.all(many.iterations == 0) and torch.equal(many.joint_positions, truth)


def test_pybullet_backend_same_interface():
    tree = reacher([0.3, 0.25, 0.2])
    group = TreeGroup.from_trees([tree])
    robot = torch.zeros(12, dtype=torch.long)
    targets = _targets_for(group, robot)
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(0), backend="pybullet")
    assert result.joint_angles.shape == (12, 3)
    assert torch.median(result.residual) <= 1e-6
    kuka = TreeGroup.from_trees([read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")])
    robot = torch.zeros(8, dtype=torch.long)
    spatial = _reachable(kuka, robot, orientation=True)
    result = solve_ik(kuka, robot, spatial, torch.Generator().manual_seed(0), backend="pybullet")
    assert torch.median(result.residual) <= 1e-6 and torch.median(result.angle_residual) <= 1e-6


def test_pybullet_backend_refuses_what_it_cannot_do():
    panda = TreeGroup.from_trees([read_urdf(pybullet_data_path() / "franka_panda/panda.urdf")])
    robot = torch.zeros(2, dtype=torch.long)
    with pytest.raises(ValueError, match="mimic"):
        solve_ik(
            panda, robot, _reachable(panda, robot, False), torch.Generator(), backend="pybullet"
        )


def test_unknown_backend_and_bad_targets():
    group = TreeGroup.from_trees([reacher([0.2, 0.2])])
    robot = torch.zeros(1, dtype=torch.long)
    with pytest.raises(ValueError, match="unknown IK backend 'ikfast'"):
        solve_ik(group, robot, torch.zeros(1, 2), torch.Generator(), backend="ikfast")
    with pytest.raises(ValueError, match="planar targets of shape"):
        solve_ik(group, robot, torch.zeros(1, 3), torch.Generator())
    with pytest.raises(ValueError, match="finite IK targets"):
        IKTargets(torch.full((1, 1, 3), math.nan), torch.tensor([2]))
    with pytest.raises(ValueError, match="tolerance > 0"):
        IKConfig(tolerance=math.nan)
    for bad in ({"max_iterations": 0}, {"restarts": -1}, {"initial_damping": math.inf}):
        with pytest.raises(ValueError, match=next(iter(bad)).replace("_", "-")):
            IKConfig(**bad)


def test_workspace_radii_of_two_link_arm():
    tree = reacher([0.4, 0.1], joint_limit=math.pi)
    r_min, r_max = workspace_radii(TreeGroup.from_trees([tree]), torch.Generator().manual_seed(0))
    assert r_min.item() == pytest.approx(0.3, abs=1e-6)
    assert r_max.item() == pytest.approx(0.5, abs=1e-6)


def test_targets_uniform_by_area():
    generator = torch.Generator().manual_seed(0)
    n = 200_000
    t = sample_targets(
        torch.full((n,), 0.2, dtype=torch.float64),
        torch.full((n,), 0.6, dtype=torch.float64),
        generator,
        margin=0.0,
    )
    r = torch.linalg.vector_norm(t, dim=-1)
    # Uniform by area: P(r < 0.4) = (0.4² − 0.2²) / (0.6² − 0.2²) = 0.375.
    assert (r < 0.4).double().mean().item() == pytest.approx(0.375, abs=0.005)
    assert r.min() >= 0.2 and r.max() <= 0.6


def test_branching_tree_ik_reaches_primary(fork):
    group = TreeGroup.from_trees([fork])
    robot = torch.zeros(64, dtype=torch.long)
    targets = _targets_for(group, robot)
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(0))
    assert (result.residual <= 1e-6).float().mean() >= 0.95


def test_rotation_error_at_every_angle():
    axis = torch.nn.functional.normalize(torch.randn(64, 3, dtype=torch.float64), dim=-1)
    angle = torch.linspace(0.0, math.pi, 64, dtype=torch.float64)
    from scipy.spatial.transform import Rotation

    turned = torch.tensor(Rotation.from_rotvec((axis * angle[:, None]).numpy()).as_matrix())
    omega, measured = rotation_error(turned, torch.eye(3, dtype=torch.float64).expand(64, 3, 3))
    torch.testing.assert_close(measured, angle, atol=1e-7, rtol=0)
    # Away from π the vector is the axis times the angle (at π either sign is right).
    torch.testing.assert_close(omega[:-1], axis[:-1] * angle[:-1, None], atol=1e-6, rtol=0)


def test_elementwise_cholesky_solves():
    a = torch.randn(6, 6, 5, dtype=torch.float64)
    spd = torch.einsum("ikb,jkb->ijb", a, a) + 0.1 * torch.eye(6, dtype=torch.float64)[..., None]
    b = torch.randn(6, 5, dtype=torch.float64)
    x = cholesky_solve(spd, b)
    expected = torch.linalg.solve(spd.permute(2, 0, 1), b.T[..., None])[..., 0].T
    torch.testing.assert_close(x, expected, atol=1e-10, rtol=0)


def test_planar_trees_take_the_planar_kernel_for_targets_in_their_plane_only():
    group = TreeGroup.from_trees(sample_reachers(3, 2, np.random.default_rng(0)))
    in_plane = torch.tensor([[[0.2, 0.1, 0.0]]], dtype=torch.float64)
    assert solver_type(group, IKTargets(in_plane, group.end_effectors)) is PlanarSolver
    above = in_plane + torch.tensor([0.0, 0.0, 0.05], dtype=torch.float64)
    assert solver_type(group, IKTargets(above, group.end_effectors)) is SpatialSolver
    kuka = TreeGroup.from_trees([read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")])
    assert solver_type(kuka, IKTargets(in_plane, kuka.end_effectors)) is SpatialSolver
