"""The multi-task models: which one a config builds, and the spatial one on closed chains
(the passive joints it predicts)."""

import pytest
import torch

from robot_embed.batching import StructureTable
from robot_embed.config.models import EncoderConfig
from robot_embed.models.multitask import (
    MultiTaskModel,
    PaperMultiTask,
    SlotMultiTask,
    TreeMultiTask,
    multitask_model,
)
from robot_embed.robots import linkages, reacher
from robot_embed.robots.mjcf import parse_mjcf


def _model() -> MultiTaskModel:
    torch.manual_seed(0)
    structure = EncoderConfig(features="spatial", hidden_dim=8, loop_edges=True)
    pose = EncoderConfig(features="spatial", target="pose", hidden_dim=8, loop_edges=True)
    return multitask_model(structure, pose, (1.0, 1.0), "both", 4, passive_head=True)


def test_passive_joints_are_predicted_and_every_other_joint_kept():
    model = _model()
    leg = parse_mjcf(linkages.biped_leg(0.5, 0.5, 0.1, 0.15), "leg", ["ee"])
    arm = reacher([0.3, 0.2])
    table = StructureTable([leg, arm])
    index = torch.arange(2)
    q = torch.zeros(2, leg.n_joints)
    q[:, :2] = 0.4
    poses = table.batch(index, "pose_spatial", q)
    structure = table.batch(index, "structure_spatial")
    _, nodes = model.structure_encoder.encode(structure)
    joints, states = model._passive_joints(nodes, poses)
    assert states is not None and len(states) == len(joints)
    passive = poses.flat.passive
    assert int(passive.sum()) == 4  # the leg's ankle, toe and two rod joints
    assert torch.equal(joints[~passive], poses.x[~passive])
    assert not torch.equal(joints[passive], poses.x[passive])
    assert torch.allclose(joints[passive, :2].norm(dim=-1), torch.ones(4), atol=1e-5)
    # a batch of trees alone is passed through untouched
    trees = StructureTable([arm]).batch(torch.zeros(1, dtype=torch.long), "pose_spatial", q[:1, :2])
    assert torch.equal(model._passive_joints(nodes[:3], trees)[0], trees.x)


def test_a_closed_chain_without_actuators_masks_the_joints_its_solver_solves():
    """With no actuator to name the inputs, the model masks the passive joints the exact
    FK picks by rank, not none of them."""
    import re

    from robot_embed.kinematics.loops import passive

    text = re.sub(
        r"<actuator>.*?</actuator>", "", linkages.biped_leg(0.5, 0.5, 0.1, 0.15), flags=re.S
    )
    leg = parse_mjcf(text, "leg", ["ee"])
    assert leg.actuated is None
    one, q = torch.zeros(1, dtype=torch.long), torch.zeros(1, leg.n_joints)
    masked = StructureTable([leg]).batch(one, "pose_spatial", q).flat
    chosen = passive(leg)
    assert 0 < chosen.sum() < leg.n_joints
    assert torch.equal(masked.passive[torch.as_tensor(leg.joint_nodes)], torch.as_tensor(chosen))


def test_the_encoders_config_picks_one_of_three_models_and_the_base_builds_none():
    spatial = {"features": "spatial"}
    setups = [
        (EncoderConfig(), EncoderConfig(target="pose"), PaperMultiTask),
        (EncoderConfig(**spatial), EncoderConfig(target="pose", **spatial), TreeMultiTask),
        (
            EncoderConfig(kind="mlp", **spatial),
            EncoderConfig(kind="mlp", target="pose", **spatial),
            SlotMultiTask,
        ),
    ]
    for structure, pose, kind in setups:
        assert type(multitask_model(structure, pose, (1.0, 1.0), "both", 2)) is kind
    with pytest.raises(TypeError, match="abstract"):
        MultiTaskModel(EncoderConfig(), EncoderConfig(target="pose"), (1.0, 1.0), "both")


LEG = linkages.biped_leg(0.5, 0.5, 0.1, 0.15)


def _leg_batch(model: MultiTaskModel, xml: str = LEG):
    """A closed chain (a Cassie-style leg) and a serial arm: structure batch, pose batch,
    true node positions and the EE targets of two assembled poses of each."""
    from robot_embed.kinematics.loops import random_poses
    from robot_embed.kinematics.table import forward_kinematics
    from robot_embed.models.heads import EETargets

    leg = parse_mjcf(xml, "chain", ["ee"] if xml == LEG else ["right_tip", "left_tip"])
    arm = reacher([0.3, 0.2])
    table = StructureTable([leg, arm])
    index = torch.tensor([0, 0, 1, 1])
    q = torch.zeros(4, leg.n_joints, dtype=torch.float64)
    q[:2] = random_poses(leg, 2, 0)[0]
    q[2:, :2] = torch.tensor([[0.3, -0.4], [1.0, 0.2]])
    poses = table.batch(index, "pose_spatial", q.float())
    structure = table.batch(torch.arange(2), "structure_spatial")
    robots = [leg, leg, arm, arm]
    ees = []
    for i, tree in enumerate(robots):
        frame = forward_kinematics(tree, q[i : i + 1, : tree.n_joints])
        ees.append((frame.position[0, tree.end_effectors], frame.rotation[0, tree.end_effectors]))
    position = torch.cat([p for p, _ in ees]).float()
    rotation = torch.cat([r for _, r in ees]).float()
    targets = EETargets(position, rotation, torch.ones(len(position), dtype=torch.bool))
    return structure, index, poses, poses.flat.node_positions(q).float(), targets


@pytest.mark.parametrize("xml", [LEG, linkages.parallel_gripper(0.05, 0.015, 0.03)])
def test_a_closed_chain_trains_on_its_true_passive_joints_and_every_axis(xml):
    """The learned transforms compose the true passive joints in training (the head's
    guess is scored on its own; a gripper's mimic joint as it follows its source), and
    every moving joint's raw axis is scored."""
    model = _model()
    structure, index, poses, true, targets = _leg_batch(model, xml)
    _, metrics = model(structure, index, poses, true, targets)
    assert metrics["passive_mae"] > 0 and metrics["axis_mae"] > 0
    # a passive head that guessed the truth changes the loss by its own term alone; the
    # likelihood of its error scale falls, the loops' scale's (at the true pose) stays, and
    # neither is in the loss logged
    flat = poses.flat
    from robot_embed.batching.tree_batch import spatial_pose_features

    exact = spatial_pose_features(true, flat.rotates, flat.slides)
    guess = model._passive_joints
    model._passive_joints = lambda nodes, batch: (
        torch.where(flat.passive[:, None], exact, batch.x),
        guess(nodes, batch)[1],
    )
    _, perfect = model(structure, index, poses, true, targets)
    assert perfect["passive_mae"] < 1e-6
    assert perfect["loop_spread"] == pytest.approx(metrics["loop_spread"], rel=1e-6)
    assert perfect["passive_spread"] < metrics["passive_spread"]
    assert perfect["loss"] == pytest.approx(metrics["loss"] - metrics["passive_mae"], rel=1e-5)


def test_a_model_that_knows_the_loops_closes_them_when_it_predicts():
    from robot_embed.models.heads import IDENTITY6, columns6
    from robot_embed.models.loop_closure import loop_residual

    model = _model()
    structure, index, poses, _, _ = _leg_batch(model)
    flat = poses.flat
    # learned joints that are the exact ones: the loops can close on them
    exact = torch.cat(
        [columns6(flat.origin_rotation) - torch.tensor(IDENTITY6), flat.axis, flat.origin_xyz], -1
    ).float()

    class Exact(torch.nn.Module):
        def forward(self, states: torch.Tensor) -> torch.Tensor:
            return exact

    class Scale(torch.nn.Module):  # a log error scale, the same for every row
        def __init__(self, value: float) -> None:
            super().__init__()
            self.value = value

        def forward(self, states: torch.Tensor) -> torch.Tensor:
            return torch.full((len(states), 1), self.value)

    model.fk_head = Exact()
    model.passive_spread = Scale(-3.0)  # the head's guess about 0.05 rad off
    model.loop_spread = Scale(-12.0)  # the loops to 6 micrometres
    z, nodes = model.embed_structures(structure)
    node_map = poses.rows_in(structure, index)
    model.train()
    guessed = model.node_frames(z[index], nodes, node_map, poses)
    model.eval()
    closed = model.node_frames(z[index], nodes, node_map, poses)
    # the learned kinematics' own loops: open as guessed, closed when predicting
    assert float(loop_residual(guessed.parameters, guessed.joints, poses.flat)[:2].max()) > 1e-3
    assert float(loop_residual(closed.parameters, closed.joints, poses.flat)[:2].max()) < 1e-5
    arm = poses.flat.graph >= 2  # the serial arm is the same either way
    assert torch.equal(closed.frames.position[arm], guessed.frames.position[arm])
    # loops as uncertain as the guess is sure leave the guess nearly as it was
    model.loop_spread = Scale(3.0)
    held = model.node_frames(z[index], nodes, node_map, poses)
    moved = (closed.joints - guessed.joints)[flat.passive].abs().max()
    assert (held.joints - guessed.joints)[flat.passive].abs().max() < 1e-3 * moved
    model.closes_loops = False  # as load_run(close_loops=False) leaves it
    assert torch.equal(model.node_frames(z[index], nodes, node_map, poses).joints, guessed.joints)


def test_the_fk_head_reads_each_joints_own_features_through_a_linear_path():
    """With ``fk_features`` the joint parameters are linear in the joint's own features:
    the linear path set to that map (the head's MLP silenced) gives exact FK of the true
    pose for every node of a mixed batch; without it the head has no such path."""
    from robot_embed.batching.tree_batch import spatial_pose_features, spatial_structure_features
    from robot_embed.models.heads import IDENTITY6, columns6

    structure_config = EncoderConfig(features="spatial", hidden_dim=8, loop_edges=True)
    pose_config = EncoderConfig(features="spatial", target="pose", hidden_dim=8, loop_edges=True)
    plain = multitask_model(structure_config, pose_config, (1.0, 1.0), "both", passive_head=True)
    assert plain.fk_linear is None
    torch.manual_seed(0)
    model = multitask_model(
        structure_config, pose_config, (1.0, 1.0), "both", passive_head=True, fk_features=True
    )
    structure, index, poses, true, targets = _leg_batch(model)
    flat = poses.flat
    truth = spatial_pose_features(true, flat.rotates, flat.slides)
    model._passive_joints = lambda nodes, batch: (
        torch.where(flat.passive[:, None], truth, batch.x),
        None,
    )
    model.closes_loops = False
    own = spatial_structure_features(flat, torch.float64)
    exact = torch.cat(
        [columns6(flat.origin_rotation) - torch.tensor(IDENTITY6), flat.axis, flat.origin_xyz], -1
    )
    inputs = torch.cat([own, torch.ones(len(own), 1, dtype=torch.float64)], -1)
    solution = torch.linalg.lstsq(inputs, exact, driver="gelsd").solution  # exact: it exists
    with torch.no_grad():
        model.fk_linear.weight.copy_(solution[:-1].T)
        model.fk_linear.bias.copy_(solution[-1])
        model.fk_head[-1].weight.zero_()
        model.fk_head[-1].bias.zero_()
    with torch.no_grad():
        z, nodes = model.embed_structures(structure)
        position, rotation = model.forward_kinematics(
            z[index], nodes, poses.rows_in(structure, index), poses
        )
    assert torch.allclose(position, targets.position, atol=1e-4)
    assert torch.allclose(rotation, targets.rotation, atol=1e-4)
