import numpy as np
import pytest
import torch

from robot_embed.batching.tree_batch import StructureTable
from robot_embed.config.models import EncoderConfig
from robot_embed.data import load_dataset
from robot_embed.errors import InputError
from robot_embed.kinematics.fk import batch_first, compose
from robot_embed.kinematics.table import flat_forward_kinematics
from robot_embed.models.heads import (
    columns6,
    joint_transforms,
    relative_frames,
    rotation_from_6d,
    skew,
    winners,
)
from robot_embed.models.multitask import multitask_model
from robot_embed.robots import read_urdf
from robot_embed.robots.families import random_arm, random_hand, random_legged
from robot_embed.training.loop import Samples
from tests.conftest import pybullet_data_path, random_positions, spatial_config


def _exact_parameters(flat) -> torch.Tensor:
    """The parameters that make :func:`joint_transforms` each joint's exact transform."""
    identity6 = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=flat.axis.dtype)
    return torch.cat([columns6(flat.origin_rotation) - identity6, flat.axis, flat.origin_xyz], -1)


def test_the_fk_head_form_holds_every_joint_exactly():
    """With the right parameters the head's form is exact FK (revolute, continuous,
    prismatic, fixed; chains and trees), so its error is the network's, not the form's."""
    rng = np.random.default_rng(1)
    robots = [
        read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf"),
        read_urdf(pybullet_data_path() / "a1/a1.urdf"),
        read_urdf(pybullet_data_path() / "cartpole.urdf"),
        read_urdf(pybullet_data_path() / "r2d2.urdf"),
        *(random_arm(n, rng, f"arm{n}") for n in (3, 7)),
        random_hand(4, rng, "hand"),
        random_legged(4, rng, "legged"),
    ]
    table = StructureTable(robots)
    structure = torch.arange(len(robots)).repeat_interleave(16)
    width = max(r.n_joints for r in robots)
    q = torch.zeros(structure.numel(), width, dtype=torch.float64)
    for i, robot in enumerate(robots):
        rows = structure == i
        q[rows, : robot.n_joints] = random_positions(robot, int(rows.sum()), rng)
    batch = table.batch(structure, "pose_spatial", q, torch.float64)
    flat = batch.flat
    assert bool(flat.slides.any()) and bool(flat.wraps.any()), "prismatic and continuous joints"
    rotation, translation = joint_transforms(_exact_parameters(flat), batch.x)
    frames = batch_first(*compose(rotation.permute(1, 2, 0), translation.T, flat.layout))
    exact = flat_forward_kinematics(flat, flat.node_positions(q))
    assert torch.allclose(frames.position, exact.position, atol=1e-12)
    assert torch.allclose(frames.rotation, exact.rotation, atol=1e-12)
    local_r, local_t = relative_frames(exact, flat.parent)
    assert torch.allclose(local_r, rotation, atol=1e-12)
    assert torch.allclose(local_t, translation, atol=1e-12)


def test_skew_is_the_cross_product():
    a, b = torch.randn(2, 32, 3, dtype=torch.float64)
    assert torch.allclose((skew(a) @ b[..., None])[..., 0], torch.linalg.cross(a, b))


def test_rotation_from_6d_is_a_rotation_and_inverts_columns6():
    values = torch.randn(64, 6, dtype=torch.float64)
    r = rotation_from_6d(values)
    assert torch.allclose(r @ r.transpose(-1, -2), torch.eye(3, dtype=r.dtype).expand_as(r))
    assert torch.allclose(torch.linalg.det(r), torch.ones(64, dtype=r.dtype))
    assert torch.allclose(rotation_from_6d(columns6(r)), r)


@pytest.mark.parametrize(("kind", "hypotheses"), [("tree", 1), ("tree", 4), ("mlp", 1)])
def test_every_parameter_learns_from_the_multitask_loss(spatial_dataset, kind, hypotheses):
    """No weight is left without a gradient (DDP runs without find_unused_parameters)."""
    config = spatial_config(spatial_dataset, kind)
    data = load_dataset(spatial_dataset)
    model = multitask_model(config.structure, config.pose, (1.0, 1.0), "both", 4, hypotheses)
    samples = Samples(config, data, StructureTable(data.trees))
    loss, metrics = model(*samples.inputs(samples.train[:64], 0, torch.device("cpu")))
    loss.backward()
    assert torch.isfinite(loss)
    assert {"fk_mae_m", "ik_ee_mae_m", "ik_latent_mae"} <= set(metrics)
    silent = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert not silent


def test_the_mlp_refuses_robots_with_more_end_effectors_than_slots(spatial_dataset):
    config = spatial_config(spatial_dataset, "mlp")
    model = multitask_model(config.structure, config.pose, (1.0, 1.0), "both", 1)
    hand = random_hand(3, np.random.default_rng(0), "hand")
    table = StructureTable([hand])
    batch = table.batch(
        torch.zeros(2, dtype=torch.long), "pose_spatial", torch.zeros(2, hand.n_joints)
    )
    z = torch.zeros(2, config.structure.embedding_dim)
    with pytest.raises(InputError, match="up to 1 end effectors"):
        model.forward_kinematics(z, None, torch.zeros(0, dtype=torch.long), batch)


def test_both_encoders_need_the_same_features():
    spatial = EncoderConfig(target="pose", features="spatial")
    with pytest.raises(InputError, match="the same node features"):
        multitask_model(EncoderConfig(), spatial, (1.0, 1.0), "both")


def test_the_winner_of_each_tree_is_its_nearest_hypothesis(spatial_dataset):
    """Winner-take-all picks, per tree, the hypothesis of least summed joint error, and
    only joint nodes count."""
    data = load_dataset(spatial_dataset)
    batch = StructureTable(data.trees).batch(torch.tensor([0, 1]), "structure_spatial")
    joints = batch.flat.joint_column >= 0
    difference = torch.ones(3, batch.flat.num_nodes)
    first = batch.flat.graph == 0
    difference[2, first & joints] = 0.0  # tree 0: hypothesis 2 is exact
    difference[1, ~first & joints] = 0.5  # tree 1: hypothesis 1 is nearer
    difference[0, ~joints] = -100.0  # fixed nodes do not count
    assert winners(difference, batch, joints).tolist() == [2, 1]


def test_hypotheses_need_a_tree_model(spatial_dataset):
    config = spatial_config(spatial_dataset, "mlp")
    with pytest.raises(InputError, match="tree model"):
        multitask_model(config.structure, config.pose, (1.0, 1.0), "both", 4, 8)
    with pytest.raises(InputError, match="spatial tree model"):
        spatial_config(spatial_dataset, "mlp", ik_hypotheses=8)
