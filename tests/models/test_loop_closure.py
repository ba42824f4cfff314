"""Closing a closed chain's loops on learned kinematics: on the exact joint parameters it
is the exact assembly, for every family, from a guess a few degrees off."""

import numpy as np
import pytest
import torch

from robot_embed.batching import StructureTable
from robot_embed.batching.tree_batch import spatial_pose_features
from robot_embed.config.robots import LINKAGES
from robot_embed.kinematics.loops import random_poses
from robot_embed.models.heads import IDENTITY6, columns6
from robot_embed.models.loop_closure import close_loops, loop_residual
from robot_embed.robots import linkages, parse_mjcf, reacher
from tests.conftest import TENDON_TERMS

POSES = 12


@pytest.fixture(scope="module")
def chains():
    """Two robots of every closed-chain family, a leg whose couplings have linear terms
    (:data:`~tests.conftest.TENDON_TERMS`) and a serial arm, POSES assembled poses each,
    as a flat float64 batch: (flat, the exact joint parameters, the true pose features)."""
    rng = np.random.default_rng(3)
    trees = [linkages.sample(f, rng) for f in LINKAGES for _ in range(2)]
    trees += [parse_mjcf(TENDON_TERMS, "terms", ()), reacher([0.3, 0.2])]
    width = max(t.n_joints for t in trees)
    q = torch.zeros(len(trees) * POSES, width, dtype=torch.float64)
    for i, tree in enumerate(trees[:-1]):
        q[i * POSES : (i + 1) * POSES, : tree.n_joints] = random_poses(tree, POSES, i)[0]
    structure = torch.arange(len(trees)).repeat_interleave(POSES)
    flat = StructureTable(trees).batch(structure, "pose_spatial", q, torch.float64).flat
    exact = torch.cat(
        [
            columns6(flat.origin_rotation) - torch.tensor(IDENTITY6, dtype=torch.float64),
            flat.axis,
            flat.origin_xyz,
        ],
        -1,
    )
    true = spatial_pose_features(flat.node_positions(q), flat.rotates, flat.slides)
    return flat, exact, true


def test_on_the_exact_parameters_the_loops_close_at_the_true_passive_joints(chains):
    flat, exact, true = chains
    assert float(loop_residual(exact, true, flat).max()) < 1e-12
    noise = torch.randn(flat.num_nodes, generator=torch.Generator().manual_seed(0))
    positions = torch.where(flat.slides, true[:, 2], torch.atan2(true[:, 0], true[:, 1]))
    off = torch.where(flat.passive, 0.05 * noise.double(), 0.0)  # about 3 degrees
    guess = spatial_pose_features(positions + off, flat.rotates, flat.slides)
    assert float(loop_residual(exact, guess, flat).max()) > 1e-2
    closed = close_loops(exact, guess, flat)
    assert float(loop_residual(exact, closed, flat).max()) < 1e-9
    # every passive joint (mimic ones too) where the exact assembly has it, in all but the
    # odd pose (a Stewart platform has several assemblies near some poses); the rest as given
    miss = torch.zeros(flat.num_graphs, dtype=torch.bool)
    far = (closed - true).abs().amax(-1) > 1e-8
    miss[flat.graph[far & flat.passive]] = True
    assert float(miss.double().mean()) < 0.03
    assert torch.equal(closed[~flat.passive], guess[~flat.passive])


def test_closing_is_differentiable_and_a_tree_passes_through(chains):
    flat, exact, true = chains
    parameters = exact.clone().requires_grad_(True)
    closed = close_loops(parameters, true, flat, steps=2)
    closed[flat.passive].sum().backward()
    assert parameters.grad is not None and bool(parameters.grad.abs().sum() > 0)
    arm = StructureTable([reacher([0.3, 0.2])]).batch(torch.zeros(3, dtype=torch.long)).flat
    joints = torch.randn(arm.num_nodes, 3)
    assert close_loops(torch.zeros(arm.num_nodes, 12), joints, arm) is joints
