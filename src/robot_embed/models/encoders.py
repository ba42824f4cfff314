"""Encoders from trees to embeddings and decoders back, tree-based and the MLP baseline."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.config.models import EncoderConfig
from robot_embed.errors import InputError
from robot_embed.models.message_passing import TreeSchedule, columns, mlp

__all__ = [
    "EncoderConfig",
    "MLPDecoder",
    "MLPEncoder",
    "TreeDecoder",
    "TreeEncoder",
    "build_decoder",
    "build_encoder",
]


def _graph_mean(h: Tensor, batch: TreeBatch) -> Tensor:
    out = h.new_zeros((batch.flat.num_graphs, h.shape[-1]))
    index = batch.flat.graph[:, None].expand_as(h)
    return out.scatter_reduce(0, index, h, reduce="mean", include_self=False)


class TreeEncoder(nn.Module):
    """Node features → input projection → message-passing schedule → readout → embedding.

    For fill-in-the-blank, ``blank`` (N,) marks nodes whose features are hidden: their
    input is a learned mask vector instead.

    ``in_features`` overrides the width of ``batch.x`` (an encoder of other node inputs,
    such as IK targets laid on a structure).

    Shapes: batch.x (N, F) → (B, D); :meth:`encode` also returns the node states (N, H).
    """

    def __init__(self, config: EncoderConfig, in_features: int | None = None) -> None:
        super().__init__()
        self.config = config
        hidden = config.hidden_dim
        self.project = nn.Linear(in_features or config.n_features, hidden)
        # Learned by fill-in-the-blank alone (which turns it on): frozen elsewhere, every
        # trainable parameter gets a gradient, as DDP expects.
        self.mask_token = nn.Parameter(torch.zeros(hidden), requires_grad=False)
        self.schedule = TreeSchedule(
            hidden,
            config.schedule,
            config.rounds,
            config.aggregation,
            config.update,
            config.loop_edges,
        )
        self.readout = nn.Linear(hidden, config.embedding_dim)

    def _levels(self, batch: TreeBatch, blank: Tensor | None = None) -> Tensor:
        """Final node states, feature-major (H, N) in level order."""
        h = columns(self.project, batch.to_levels(batch.x))
        if blank is not None:
            h = torch.where(batch.to_levels(blank)[None, :], self.mask_token[:, None], h)
        return self.schedule(h, batch)

    def _readout(self, levels: Tensor, batch: TreeBatch) -> Tensor:
        if self.config.readout == "root":  # level 0: the roots
            return batch.merge_roots(self.readout(levels[:, : batch.flat.num_graphs].t()))
        return self.readout(_graph_mean(batch.from_levels(levels.t()), batch))

    def forward(self, batch: TreeBatch, blank: Tensor | None = None) -> Tensor:
        return self._readout(self._levels(batch, blank), batch)  # (B, D)

    def encode(self, batch: TreeBatch) -> tuple[Tensor, Tensor]:
        """(embedding (B, D), final node states (N, H) in node order)."""
        levels = self._levels(batch)
        return self._readout(levels, batch), batch.from_levels(levels.t())


class TreeDecoder(nn.Module):
    """Embedding → broadcast over a tree of known topology → message passing → features.

    Each node starts from [z, is_EE, is_root, depth / 8, context]: the topology is given
    (and, with ``context`` features per node, what each node is: the spatial decoder reads
    its structure features), the features are reconstructed in the batch's node order
    (pre-order within each tree).

    Shapes: z (B, D), context (N, C) → (N, F_out).
    """

    def __init__(self, config: EncoderConfig, out_features: int, context: int = 0) -> None:
        super().__init__()
        hidden = config.hidden_dim
        self.project = nn.Linear(config.embedding_dim + 3 + context, hidden)
        self.schedule = TreeSchedule(
            hidden, "down-up", config.rounds, config.aggregation, config.update, config.loop_edges
        )
        self.out = nn.Linear(hidden, out_features)

    def forward(self, z: Tensor, batch: TreeBatch, context: Tensor | None = None) -> Tensor:
        is_root = (batch.flat.parent < 0).to(z.dtype)
        position = torch.stack(
            [batch.flat.is_end_effector.to(z.dtype), is_root, batch.flat.depth.to(z.dtype) / 8.0],
            -1,
        )
        data = position if context is None else torch.cat([position, context], -1)
        graph = batch.flat.graph[batch.flat.layout.order]
        h = columns(self.project, torch.cat([z[graph], batch.to_levels(data)], -1))
        return batch.from_levels(self.out(self.schedule(h, batch).t()))


def _check_width(batch: TreeBatch, max_nodes: int) -> None:
    largest = int(batch.flat.local.max()) + 1 if batch.flat.num_nodes else 0
    if largest > max_nodes:
        raise InputError(
            f"the MLP baseline was built for robots of up to {max_nodes} nodes "
            f"({max_nodes - 1} joints on a chain); this batch has one with {largest}: "
            "use a tree model for larger robots"
        )


class MLPEncoder(nn.Module):
    """The paper's baseline: node features zero-padded to ``max_nodes``, flattened, MLP.

    Each node slot also carries a presence flag and a blank flag (for fill-in-the-blank).

    Shapes: batch.x (N, F) → (B, D).
    """

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.config = config
        width = config.max_nodes * (config.n_features + 2)
        self.net = mlp([width, config.hidden_dim, config.hidden_dim, config.embedding_dim])

    def forward(self, batch: TreeBatch, blank: Tensor | None = None) -> Tensor:
        _check_width(batch, self.config.max_nodes)
        x = batch.x
        flag = torch.zeros_like(x[:, :1]) if blank is None else blank[:, None].to(x.dtype)
        x = torch.where(flag > 0, torch.zeros_like(x), x)
        nodes = torch.cat([x, torch.ones_like(flag), flag], dim=-1)
        return self.net(batch.to_padded(nodes, self.config.max_nodes).flatten(1))


class MLPDecoder(nn.Module):
    """Embedding → MLP → features of every padded node slot. Shapes: (B, D) → (N, F_out)."""

    def __init__(self, config: EncoderConfig, out_features: int) -> None:
        super().__init__()
        self.max_nodes, self.out_features = config.max_nodes, out_features
        self.net = mlp(
            [
                config.embedding_dim,
                config.hidden_dim,
                config.hidden_dim,
                config.max_nodes * out_features,
            ]
        )

    def forward(self, z: Tensor, batch: TreeBatch, context: Tensor | None = None) -> Tensor:
        _check_width(batch, self.max_nodes)
        padded = self.net(z).view(-1, self.max_nodes, self.out_features)
        return batch.from_padded(padded)


def build_encoder(config: EncoderConfig) -> nn.Module:
    return TreeEncoder(config) if config.kind == "tree" else MLPEncoder(config)


def build_decoder(
    config: EncoderConfig, out_features: int | None = None, context: int = 0
) -> nn.Module:
    """The decoder of ``config``'s kind; ``context`` node features feed the tree decoder
    (the MLP decoder knows each slot by its position)."""
    features = out_features or config.n_features
    if config.kind == "tree":
        return TreeDecoder(config, features, context)
    return MLPDecoder(config, features)
