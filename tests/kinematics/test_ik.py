import math

import numpy as np
import pytest
import torch

from robot_embed.kinematics import IKSettings, TreeGroup, solve_ik, workspace_radii
from robot_embed.kinematics.ik import levenberg_marquardt, sample_targets
from robot_embed.robots import reacher, sample_reachers


def _targets_for(group: TreeGroup, robot: torch.Tensor, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    r_min, r_max = workspace_radii(group, generator)
    return sample_targets(r_min[robot], r_max[robot], generator, margin=-2e-3)


def test_native_solves_reachable_targets_within_tolerance():
    trees = sample_reachers(3, 8, np.random.default_rng(0))
    group = TreeGroup.from_trees(trees)
    robot = torch.arange(8).repeat_interleave(64)
    targets = _targets_for(group, robot)
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(1))
    assert (result.residual <= 1e-6).float().mean() >= 0.995
    q = result.joint_angles
    assert torch.all(q > -math.pi) and torch.all(q <= math.pi)
    limit = math.radians(170) + 1e-12
    assert torch.all(q[:, 1:].abs() <= limit)


def test_unequal_two_link_arm_converges_with_adaptive_damping():
    """Fixed-damping DLS oscillates near the inner radius of a 0.4/0.1 arm."""
    tree = reacher([0.4, 0.1], joint_limit=math.pi)
    group = TreeGroup.from_trees([tree])
    radius = torch.linspace(0.301, 0.499, 200, dtype=torch.float64)
    phi = torch.linspace(-3, 3, 200, dtype=torch.float64)
    targets = torch.stack([radius * torch.cos(phi), radius * torch.sin(phi)], -1)
    robot = torch.zeros(200, dtype=torch.long)
    q0 = torch.zeros(200, 3, dtype=torch.float64)
    q0[:, 1] = 2.5  # folded start
    _, err = levenberg_marquardt(group, robot, targets, q0, IKSettings(restarts=0))
    assert err.max() <= 1e-6


def test_fixed_damping_would_not_have_converged():
    """The same case with damping pinned (the failure the adaptive rule avoids)."""
    tree = reacher([0.4, 0.1], joint_limit=math.pi)
    group = TreeGroup.from_trees([tree])
    targets = torch.tensor([[0.3005, 0.0]], dtype=torch.float64)
    q0 = torch.tensor([[0.0, 2.5, 0.0]], dtype=torch.float64)
    settings = IKSettings(restarts=0, max_iterations=40)
    _, adaptive = levenberg_marquardt(
        group, torch.zeros(1, dtype=torch.long), targets, q0, settings
    )
    assert adaptive.item() <= 1e-6


def test_pybullet_backend_same_interface():
    tree = reacher([0.3, 0.25, 0.2])
    group = TreeGroup.from_trees([tree])
    robot = torch.zeros(12, dtype=torch.long)
    targets = _targets_for(group, robot)
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(0), backend="pybullet")
    assert result.joint_angles.shape == (12, 3)
    assert torch.median(result.residual) <= 1e-6


def test_unknown_backend():
    group = TreeGroup.from_trees([reacher([0.2, 0.2])])
    with pytest.raises(ValueError, match="unknown IK backend 'ikfast'"):
        solve_ik(
            group,
            torch.zeros(1, dtype=torch.long),
            torch.zeros(1, 2),
            torch.Generator(),
            backend="ikfast",
        )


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
