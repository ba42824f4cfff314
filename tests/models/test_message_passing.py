import pytest
import torch

from robot_embed.batching import StructureTable
from robot_embed.config.models import AGGREGATIONS
from robot_embed.models import EncoderConfig, TreeEncoder, TreeMessagePassing
from robot_embed.robots import planar_tree, reacher


def _run(layer, h, batch):
    """A layer on node states in node order."""
    return batch.from_levels(layer(batch.to_levels(h).t().contiguous(), batch).t())


def _trees(fork):
    return [reacher([0.3, 0.2]), fork, reacher([0.1, 0.2, 0.3, 0.4])]


def _reference(layer, h, parents):
    """The same pass, one node at a time in pre-order (down) or reverse pre-order (up)."""
    rows = list(h)
    if layer.direction == "down":
        for node, parent in enumerate(parents):
            if parent >= 0:
                rows[node] = layer._update(rows[node][None], layer.message(rows[parent][None]))[0]
        return torch.stack(rows)
    for node in reversed(range(len(rows))):
        children = [c for c, p in enumerate(parents) if p == node]
        if not children:
            continue
        messages = torch.stack([layer.message(rows[c][None])[0] for c in children])
        if layer.aggregation == "gru":
            m = layer.child_gru(messages[None])[0][0, -1]
        else:
            m = {"sum": messages.sum(0), "mean": messages.mean(0), "max": messages.amax(0)}[
                layer.aggregation
            ]
        rows[node] = layer._update(rows[node][None], m[None])[0]
    return torch.stack(rows)


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
@pytest.mark.parametrize("direction", ["down", "up"])
def test_batched_equals_tree_by_tree(fork, aggregation, direction):
    """A batch mixing chains (sliced levels) and a branching tree (gathered levels) gives
    what a node-by-node pass over each tree gives."""
    torch.manual_seed(0)
    trees = _trees(fork)
    layer = TreeMessagePassing(6, direction, aggregation)
    table = StructureTable(trees)
    order = torch.tensor([2, 0, 1, 1])
    batch = table.batch(order)
    assert batch.flat.layout.levels[1].chain and not batch.flat.layout.levels[2].chain
    h = torch.randn(batch.flat.num_nodes, 6)
    out = _run(layer, h, batch)
    for b, s in enumerate(order.tolist()):
        rows = batch.flat.graph == b
        expected = _reference(layer, h[rows], trees[s].parents.tolist())
        torch.testing.assert_close(out[rows], expected, atol=1e-6, rtol=1e-5)
        single = table.batch(torch.tensor([s]))
        torch.testing.assert_close(_run(layer, h[rows], single), expected, atol=1e-6, rtol=1e-5)


def test_messages_travel_the_whole_tree_in_one_pass(fork):
    """Changing a leaf's state changes the root after one upward pass, and vice versa."""
    torch.manual_seed(0)
    table = StructureTable([fork])
    batch = table.batch(torch.tensor([0]))
    h = torch.randn(5, 4)
    bumped = h.clone()
    bumped[3] += 10.0
    up = TreeMessagePassing(4, "up", "sum")
    assert not torch.equal(_run(up, h, batch)[0], _run(up, bumped, batch)[0])
    down = TreeMessagePassing(4, "down")
    rooted = h.clone()
    rooted[0] += 10.0
    assert not torch.equal(_run(down, h, batch)[3], _run(down, rooted, batch)[3])


@pytest.mark.parametrize("aggregation", ["sum", "mean", "max"])
def test_sibling_order_does_not_change_symmetric_aggregation(aggregation):
    def star(lengths):
        return planar_tree(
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
        h = torch.randn(batch.flat.num_nodes, 3, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(
            lambda x, up=layer, dn=down: _run(up, _run(dn, x, batch), batch), (h,)
        )


def test_unknown_aggregation_lists_choices():
    with pytest.raises(
        ValueError, match="unknown aggregation 'median'; expected one of sum, mean, max, gru"
    ):
        TreeMessagePassing(4, "up", "median")


def test_down_only_needs_mean_readout():
    with pytest.raises(ValueError, match="--readout mean"):
        EncoderConfig(schedule="down")
    EncoderConfig(schedule="down", readout="mean")


@pytest.mark.parametrize("aggregation", ["sum", "mean"])
@pytest.mark.parametrize("direction", ["down", "up"])
def test_fused_pass_matches_module_by_module_with_gradients(fork, aggregation, direction):
    """The one-node pass gives the module-by-module pass's output and the same gradients
    for the states and every weight, over chains and a branching tree together."""
    torch.manual_seed(0)
    layer = TreeMessagePassing(5, direction, aggregation).double()
    assert layer.fused
    table = StructureTable(_trees(fork))
    batch = table.batch(torch.tensor([1, 2, 0, 1, 2]), dtype=torch.float64)
    h = torch.randn(5, batch.flat.num_nodes, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(5, batch.flat.num_nodes, dtype=torch.float64)

    def run(fused: bool) -> tuple[torch.Tensor, list[torch.Tensor]]:
        layer.zero_grad()
        h.grad = None
        if fused:
            out = layer(h, batch)
        else:
            sizes = batch.flat.layout.sizes
            out = torch.cat(layer._by_level(list(h.t().split(sizes)), batch)).t()
        (out * weight).sum().backward()
        return out.detach(), [h.grad.clone()] + [p.grad.clone() for p in layer.parameters()]

    out, grads = run(fused=True)
    expected, expected_grads = run(fused=False)
    torch.testing.assert_close(out, expected)
    for got, want in zip(grads, expected_grads, strict=True):
        torch.testing.assert_close(got, want)


def test_fused_pass_gradcheck_weights(fork):
    """gradcheck of the hand-written backward in every input, weights included."""
    torch.manual_seed(0)
    table = StructureTable(_trees(fork))
    batch = table.batch(torch.tensor([0, 1, 2, 1]), dtype=torch.float64)
    for direction, aggregation in (("down", "mean"), ("up", "mean"), ("up", "sum")):
        layer = TreeMessagePassing(3, direction, aggregation).double()
        params = [p.detach().clone().requires_grad_() for p in layer.parameters()]
        names = [n for n, _ in layer.named_parameters()]
        h = torch.randn(3, batch.flat.num_nodes, dtype=torch.float64, requires_grad=True)

        def run(x, *weights, layer=layer, names=names):
            state = dict(zip(names, weights, strict=True))
            return torch.func.functional_call(layer, state, (x, batch))

        assert torch.autograd.gradcheck(run, (h, *params))


def test_loop_exchange_joins_a_loops_two_ends_and_leaves_trees_alone(fork):
    from robot_embed.models.message_passing import LoopExchange
    from robot_embed.robots import linkages
    from robot_embed.robots.mjcf import parse_mjcf

    torch.manual_seed(0)
    four_bar = parse_mjcf(linkages.four_bar(0.06, 0.3, 0.25, 0.3), "four_bar")
    trees = [reacher([0.3, 0.2]), four_bar, fork]
    batch = StructureTable(trees).batch(torch.arange(3), "structure_spatial")
    layer = LoopExchange(4)
    h = torch.randn(batch.flat.num_nodes, 4)
    out = _run(layer, h, batch)
    ends = set(batch.flat.loop_edges.flatten().tolist())
    changed = set(torch.nonzero((out - h).abs().sum(-1) > 0).squeeze(-1).tolist())
    assert changed == ends and len(ends) == 2  # the coupler's and the rocker's nodes
    assert all(batch.flat.graph[n] == 1 for n in ends)
    tree_only = StructureTable([fork]).batch(torch.arange(1), "structure_spatial")
    h = torch.randn(tree_only.flat.num_nodes, 4)
    assert torch.equal(_run(layer, h, tree_only), h)


def test_a_closed_chains_pose_features_are_its_inputs():
    from robot_embed.robots import linkages
    from robot_embed.robots.mjcf import parse_mjcf

    leg = parse_mjcf(linkages.biped_leg(0.5, 0.5, 0.1, 0.15), "leg", ["ee"])
    table = StructureTable([leg])
    q = torch.full((1, leg.n_joints), 0.3)
    features = table.batch(torch.zeros(1, dtype=torch.long), "pose_spatial", q).x
    passive_nodes = torch.as_tensor(leg.movable & ~leg.actuated_nodes)
    actuated_nodes = torch.as_tensor(leg.actuated_nodes)
    assert torch.allclose(features[passive_nodes, 0], torch.zeros(4))  # sin 0: masked
    assert torch.allclose(features[actuated_nodes, 0], torch.sin(torch.tensor(0.3)))


def test_an_encoder_with_loop_edges_has_an_exchange_per_round():
    config = EncoderConfig(rounds=2, loop_edges=True, features="spatial")
    steps = [type(s).__name__ for s in TreeEncoder(config).schedule.steps]
    assert steps == ["TreeMessagePassing", "TreeMessagePassing", "LoopExchange"] * 2
