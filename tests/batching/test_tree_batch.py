import torch

from robot_embed.batching import StructureTable
from robot_embed.robots import reacher


def test_exact_batched_indices(fork):
    chain = reacher([0.3, 0.2])  # 3 nodes
    table = StructureTable([chain, fork])  # fork: 5 nodes
    batch = table.batch(torch.tensor([1, 0, 1]))
    assert batch.flat.num_graphs == 3 and batch.flat.num_nodes == 13
    assert batch.flat.graph.tolist() == [0] * 5 + [1] * 3 + [2] * 5
    assert batch.flat.root.tolist() == [0, 5, 8]
    assert batch.flat.local.tolist() == [0, 1, 2, 3, 4, 0, 1, 2, 0, 1, 2, 3, 4]
    assert batch.flat.parent.tolist() == [-1, 0, 1, 2, 1, -1, 5, 6, -1, 8, 9, 10, 9]
    # Level order: trees by height (forks first), then by the parent's row above.
    assert [lvl.nodes.tolist() for lvl in batch.flat.layout.levels] == [
        [0, 8, 5],
        [1, 9, 6],
        [2, 4, 10, 12, 7],
        [3, 11],
    ]
    assert batch.flat.layout.position.tolist() == [0, 3, 6, 11, 7, 2, 5, 10, 1, 4, 8, 12, 9]
    assert [lvl.parent_row.tolist() for lvl in batch.flat.layout.levels] == [
        [],
        [0, 1, 2],
        [0, 0, 1, 1, 2],
        [0, 2],
    ]
    assert [lvl.chain for lvl in batch.flat.layout.levels] == [False, True, False, False]
    assert [lvl.n_children.flatten().tolist() for lvl in batch.flat.layout.levels] == [
        [1, 1, 1],
        [2, 2, 1],
        [1, 0, 1, 0, 0],
        [0, 0],
    ]
    assert [lvl.receivers.tolist() for lvl in batch.flat.layout.levels] == [
        [],
        [0, 1, 2],
        [0, 1, 2],
        [0, 2],
    ]
    assert batch.flat.layout.levels[2].slot.tolist() == [0, 0, 1, 1, 2]
    assert batch.flat.layout.levels[2].rank.tolist() == [0, 1, 0, 1, 0]
    levels = batch.to_levels(batch.x)
    starts = batch.flat.layout.starts
    assert starts == [0, 3, 6, 11]
    assert torch.equal(levels[starts[2] : starts[3]], batch.x[batch.flat.layout.levels[2].nodes])
    assert torch.equal(batch.from_levels(levels), batch.x)
    assert batch.flat.layout.levels[2].siblings.flatten().tolist() == [2, 2, 2, 2, 1]
    roots = batch.merge_roots(levels[: batch.flat.num_graphs])
    assert torch.equal(roots, batch.x[batch.flat.root])
    assert batch.primary_ee.tolist() == [3, 7, 11]
    assert batch.flat.joint_column.tolist() == [0, 1, 2, -1, -1, 0, 1, -1, 0, 1, 2, -1, -1]
    assert batch.x.shape == (13, 2)
    assert batch.x[:5, 1].tolist() == [0, 0, 0, 1, 1]  # is_EE


def test_pose_features_and_padding(fork):
    table = StructureTable([reacher([0.3, 0.2]), fork])
    angles = torch.tensor([[0.5, -0.25, 0.0], [1.0, 2.0, 3.0]])
    batch = table.batch(torch.tensor([0, 1]), "pose", angles)
    q = torch.atan2(batch.x[:, 0], batch.x[:, 1])
    torch.testing.assert_close(q, torch.tensor([0.5, -0.25, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0]))
    padded = batch.to_padded(batch.x)
    assert padded.shape == (2, 5, 2) and torch.all(padded[0, 3:] == 0)
    assert torch.equal(batch.from_padded(padded), batch.x)
    torch.testing.assert_close(batch.flat.joint_positions(q, 3), angles)
