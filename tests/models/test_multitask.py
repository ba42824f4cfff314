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
    joints = model._passive_joints(nodes, poses)
    passive = poses.flat.passive
    assert int(passive.sum()) == 4  # the leg's ankle, toe and two rod joints
    assert torch.equal(joints[~passive], poses.x[~passive])
    assert not torch.equal(joints[passive], poses.x[passive])
    assert torch.allclose(joints[passive, :2].norm(dim=-1), torch.ones(4), atol=1e-5)
    # a batch of trees alone is passed through untouched
    trees = StructureTable([arm]).batch(torch.zeros(1, dtype=torch.long), "pose_spatial", q[:1, :2])
    assert torch.equal(model._passive_joints(nodes[:3], trees), trees.x)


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
