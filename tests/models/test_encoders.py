import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from robot_embed.batching import StructureTable
from robot_embed.models import EncoderConfig, ReconstructionModel, build_encoder, multitask_model
from robot_embed.models.heads import EETargets
from robot_embed.models.objectives import pick_blanks, reconstruction_nodes
from robot_embed.robots import reacher, sample_reachers

CONFIGS = [
    EncoderConfig(kind=kind, target=target)
    for kind in ("tree", "mlp")
    for target in ("structure", "pose", "pose_raw")
]


def _batch(target, fork=None):
    trees = [reacher([0.3, 0.2]), reacher([0.1, 0.2, 0.3, 0.4])] + ([fork] if fork else [])
    table = StructureTable(trees)
    structure = torch.tensor([0, 1, 1, 0])
    angles = torch.rand(4, 4) * 2 - 1
    return table.batch(structure, target, angles)


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c.kind}-{c.target}")
@pytest.mark.parametrize("task", ["ed", "fb"])
def test_every_component_builds_trains_and_round_trips(tmp_path, config, task):
    torch.manual_seed(0)
    model = ReconstructionModel(config, task)
    batch = _batch(config.target)
    blanks = pick_blanks(batch, config.target, torch.Generator().manual_seed(0))
    loss, metrics = model(batch, blanks)
    assert loss.ndim == 0 and loss.requires_grad and set(metrics) >= {"loss"}
    assert all(isinstance(v, float) for v in metrics.values())
    loss.backward()
    assert model.encoder.state_dict() and any(p.grad is not None for p in model.parameters())
    save_file(
        {k: v.contiguous() for k, v in model.state_dict().items()}, str(tmp_path / "m.safetensors")
    )
    again = ReconstructionModel(config, task)
    again.load_state_dict(load_file(str(tmp_path / "m.safetensors")))
    for key, value in model.state_dict().items():
        assert torch.equal(value, again.state_dict()[key])
    torch.testing.assert_close(model.embed(batch), again.embed(batch), rtol=0, atol=0)


def test_embeddings_vary_across_robots_after_training():
    """The earlier public code's embeddings barely varied (~1e-5); ours must not collapse."""
    torch.manual_seed(0)
    trees = sample_reachers(3, 32, np.random.default_rng(0))
    batch = StructureTable(trees).batch(torch.arange(32))
    model = ReconstructionModel(EncoderConfig(hidden_dim=16), "ed")
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        loss, _ = model(batch)
        first = first if first is not None else loss.item()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.5 * first
    z = model.embed(batch)
    assert z.std(dim=0).max() > 1e-2
    # The embedding carries the robot: nearby link lengths, nearby embeddings.
    lengths = torch.tensor(np.stack([t.link_lengths[1:] for t in trees]))
    assert torch.corrcoef(torch.stack([torch.pdist(z).double(), torch.pdist(lengths)]))[0, 1] > 0.3


def test_mlp_refuses_larger_robots():
    encoder = build_encoder(EncoderConfig(kind="mlp", max_nodes=3))
    with pytest.raises(ValueError, match="up to 3 nodes .* use a tree model"):
        encoder(_batch("structure"))


def test_tree_encoder_takes_any_size(fork):
    encoder = build_encoder(EncoderConfig(max_nodes=3))  # max_nodes only binds the MLP
    table = StructureTable([reacher([0.1] * 6), fork])
    assert encoder(table.batch(torch.tensor([0, 1]))).shape == (2, 8)


def test_reconstruction_nodes_and_blanks(fork):
    batch = _batch("structure", fork)
    assert not reconstruction_nodes(batch, "structure")[batch.flat.root].any()
    pose = _batch("pose", fork)
    assert not reconstruction_nodes(pose, "pose")[pose.flat.is_end_effector].any()
    blanks = pick_blanks(pose, "pose", torch.Generator().manual_seed(1))
    assert pose.flat.graph[blanks].tolist() == [0, 1, 2, 3]
    assert torch.all(pose.flat.joint_column[blanks] >= 0)


def test_multitask_forward(fork):
    torch.manual_seed(0)
    model = multitask_model(EncoderConfig(), EncoderConfig(target="pose"), (5.0, 0.5), "both")
    table = StructureTable([reacher([0.3, 0.2]), fork])
    structure = torch.tensor([0, 1, 1])
    angles = torch.rand(3, 3)
    poses = table.batch(structure, "pose", angles)
    unique, inverse = torch.unique(structure, return_inverse=True)
    ee = torch.cat([torch.rand(3, 2), torch.zeros(3, 1)], -1)  # the primary EE, z = 0
    targets = EETargets(ee, torch.eye(3).expand(3, 3, 3), torch.zeros(3, dtype=torch.bool))
    loss, metrics = model(
        table.batch(unique), inverse, poses, poses.flat.node_positions(angles), targets
    )
    assert set(metrics) == {"loss", "fk_mae_m", "ik_angle_mae_rad", "ik_ee_mae_m"}
    loss.backward()
    assert model.structure_encoder.project.weight.grad is not None
