import pytest
import torch

from robot_embed.batching import StructureTable
from robot_embed.models import EncoderConfig, TreeEncoder, TreeMessagePassing
from robot_embed.models.message_passing import AGGREGATIONS
from robot_embed.robots import KinematicTree, reacher


def _trees(fork):
    return [reacher([0.3, 0.2]), fork, reacher([0.1, 0.2, 0.3, 0.4])]


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
@pytest.mark.parametrize("direction", ["down", "up"])
def test_batched_equals_tree_by_tree(fork, aggregation, direction):
    torch.manual_seed(0)
    trees = _trees(fork)
    layer = TreeMessagePassing(6, direction, aggregation)
    table = StructureTable(trees)
    order = torch.tensor([2, 0, 1, 1])
    batch = table.batch(order)
    h = torch.randn(batch.num_nodes, 6)
    out = layer(h, batch)
    for b, s in enumerate(order.tolist()):
        single = table.batch(torch.tensor([s]))
        rows = batch.graph == b
        torch.testing.assert_close(out[rows], layer(h[rows], single), atol=1e-6, rtol=1e-5)


def test_messages_travel_the_whole_tree_in_one_pass(fork):
    """Changing a leaf's state changes the root after one upward pass, and vice versa."""
    torch.manual_seed(0)
    table = StructureTable([fork])
    batch = table.batch(torch.tensor([0]))
    h = torch.randn(5, 4)
    bumped = h.clone()
    bumped[3] += 10.0
    up = TreeMessagePassing(4, "up", "sum")
    assert not torch.equal(up(h, batch)[0], up(bumped, batch)[0])
    down = TreeMessagePassing(4, "down")
    rooted = h.clone()
    rooted[0] += 10.0
    assert not torch.equal(down(h, batch)[3], down(rooted, batch)[3])


@pytest.mark.parametrize("aggregation", ["sum", "mean", "max"])
def test_sibling_order_does_not_change_symmetric_aggregation(aggregation):
    def star(lengths):
        return KinematicTree(
            parents=torch.tensor([-1, 0, 0, 0]).numpy(),
            link_lengths=torch.tensor([0.0, *lengths], dtype=torch.float64).numpy(),
            joint_lower=torch.zeros(4).numpy(),
            joint_upper=torch.zeros(4).numpy(),
        )

    torch.manual_seed(0)
    config = EncoderConfig(aggregation=aggregation, hidden_dim=6)
    encoder = TreeEncoder(config)
    table = StructureTable([star([0.1, 0.2, 0.3]), star([0.3, 0.1, 0.2])])
    z = encoder(table.batch(torch.tensor([0, 1])))
    torch.testing.assert_close(z[0], z[1])


def test_gradcheck_float64(fork):
    torch.manual_seed(0)
    table = StructureTable(_trees(fork))
    batch = table.batch(torch.tensor([0, 1, 2]), dtype=torch.float64)
    for aggregation in ("mean", "gru"):
        layer = TreeMessagePassing(3, "up", aggregation).double()
        down = TreeMessagePassing(3, "down").double()
        h = torch.randn(batch.num_nodes, 3, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda x, up=layer, dn=down: up(dn(x, batch), batch), (h,))


def test_unknown_aggregation_lists_choices():
    with pytest.raises(
        ValueError, match="unknown aggregation 'median'; expected one of sum, mean, max, gru"
    ):
        TreeMessagePassing(4, "up", "median")


def test_down_only_needs_mean_readout():
    with pytest.raises(ValueError, match="--readout mean"):
        EncoderConfig(schedule="down")
    EncoderConfig(schedule="down", readout="mean")
