"""Closing a closed chain's loops on learned kinematics: on the exact joint parameters it
is the exact assembly, for every family, from a guess a few degrees off."""

import numpy as np
import pytest
import torch

from robot_embed.batching import StructureTable
from robot_embed.batching.tree_batch import spatial_pose_features
from robot_embed.config.robots import LINKAGES
from robot_embed.kinematics.loops import random_poses
from robot_embed.kinematics.table import LOOP_KINDS
from robot_embed.models.heads import IDENTITY6, columns6, compose_links, joint_transforms
from robot_embed.models.loop_closure import close_loops, loop_residual, loop_rows
from robot_embed.robots import linkages, parse_mjcf, reacher
from robot_embed.robots.tree import LOOP_ROWS
from tests.conftest import TENDON_TERMS

POSES = 12


@pytest.fixture(scope="module")
def chains():
    """Two robots of every closed-chain family, a five-bar whose cranks a quadratic couples
    (a frame loop and a coupling), a leg whose loops are all couplings with linear terms
    (:data:`~tests.conftest.TENDON_TERMS`) and a serial arm, POSES assembled poses each,
    as a flat float64 batch: (flat, the exact joint parameters, the true pose features)."""
    rng = np.random.default_rng(3)
    trees = [linkages.sample(f, rng) for f in LINKAGES for _ in range(2)]
    coupled = linkages.five_bar(0.2, 0.3, 0.15).replace(
        "</equality>",
        '<joint joint1="right_crank" joint2="left_crank" polycoef="0.1 0.5 0.3 0 0"/></equality>',
    )
    trees.append(parse_mjcf(coupled, "coupled", ["ee"], actuated=["left_crank"]))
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
    guess = _guess(flat, true)  # about 3 degrees off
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


def _guess(flat, true, spread: float = 0.05):
    """The true pose features with every passive joint about ``spread`` rad off."""
    noise = torch.randn(flat.num_nodes, generator=torch.Generator().manual_seed(0))
    positions = torch.where(flat.slides, true[:, 2], torch.atan2(true[:, 0], true[:, 1]))
    off = torch.where(flat.passive, spread * noise.double(), 0.0)
    return spatial_pose_features(positions + off, flat.rotates, flat.slides)


def test_a_prior_holds_the_guess_by_its_weight(chains):
    """No weight is the closure as it was; a weight far above the loops' stiffness leaves
    the guess where it was; one between closes part of the way, the couplings (exact, the
    structure's own) all the way. A tree whose loops are all couplings (no learned rows to
    weigh a guess against) closes them under any weight."""
    flat, exact, true = chains
    guess = _guess(flat, true)
    free = close_loops(exact, guess, flat)
    zero = close_loops(exact, guess, flat, prior=torch.zeros(flat.num_nodes))
    assert torch.allclose(zero, free, atol=1e-9)
    held = close_loops(exact, guess, flat, prior=torch.full((flat.num_nodes,), 1e6))
    frames, _, _ = compose_links(*joint_transforms(exact, guess), flat)
    learned = loop_rows(frames, exact, guess, flat)[1].any(1)  # trees with a frame loop
    own = (flat.mimic_source < 0) & learned[flat.graph]  # (a mimic follows its source)
    assert float((held - guess)[own].abs().max()) < 1e-4
    couplings_only = ~learned & (loop_residual(exact, guess, flat) > 1e-6)  # TENDON_TERMS
    assert bool(couplings_only.any())
    assert float(loop_residual(exact, held, flat)[couplings_only].max()) < 1e-9
    some = close_loops(exact, guess, flat, prior=torch.full((flat.num_nodes,), 1e-3))
    open_, shut = loop_residual(exact, guess, flat), loop_residual(exact, free, flat)
    part = loop_residual(exact, some, flat)
    loops = open_ > 1e-6
    assert bool((part[loops] < open_[loops]).all()) and bool((part[loops] > shut[loops]).any())
    frames, _, _ = compose_links(*joint_transforms(exact, some), flat)
    rows, frame = loop_rows(frames, exact, some, flat)
    coupled = (rows != 0) & ~frame & learned[:, None]  # couplings beside frame loops
    assert bool(coupled.any()) and float(rows[coupled].abs().max()) < 1e-4


def test_loop_rows_mark_the_frame_loops_rows(chains):
    """The frame loops' rows: 3 per connect, 6 per weld, none for a coupling or the
    padding; zero on the exact parameters at the true pose, not at a guess."""
    flat, exact, true = chains
    frames, _, _ = compose_links(*joint_transforms(exact, true), flat)
    rows, frame = loop_rows(frames, exact, true, flat)
    kinds = [LOOP_KINDS[k] for k in flat.loops.kind.tolist()]
    expected = sum(LOOP_ROWS[k] for k in kinds if k != "joint")
    assert int(frame.sum()) == expected > 0
    assert float(rows.abs().max()) < 1e-12
    # other link geometry at the true pose: every frame loop's row misses (generically),
    # the couplings' (no geometry in them) and the padding stay 0
    bent = exact.clone()
    bent[:, 9:] += 0.01 * torch.randn(flat.num_nodes, 3, generator=torch.Generator().manual_seed(1))
    frames, _, _ = compose_links(*joint_transforms(bent, true), flat)
    rows, _ = loop_rows(frames, bent, true, flat)
    assert torch.equal(rows.abs() > 1e-9, frame)
    guess = _guess(flat, true)
    frames, _, _ = compose_links(*joint_transforms(exact, guess), flat)
    rows, _ = loop_rows(frames, exact, guess, flat)
    assert float(rows[frame].abs().max()) > 1e-3
    arm = StructureTable([reacher([0.3, 0.2])]).batch(torch.zeros(3, dtype=torch.long)).flat
    zeros = torch.zeros(arm.num_nodes, 12)
    frames, _, _ = compose_links(*joint_transforms(zeros, torch.zeros(arm.num_nodes, 3)), arm)
    assert loop_rows(frames, zeros, torch.zeros(arm.num_nodes, 3), arm)[0].shape == (3, 0)
