"""The ``embedding`` method: design search in a learned structure-embedding space.

- **The space.** The library's tree structure encoder (spatial node features, the paper's
  downward–upward message passing) and a tree decoder, trained as an encoder–decoder (the
  paper's ED pretraining) on designs drawn from the design space: the decoder turns an
  embedding and a joint count back into a design's parameters (per node: the offset, the
  twist as cos/sin and the type gene). Training reads no target and runs no IK, so it
  spends no exact evaluation; its seconds count in the method's time.
- **The surrogate.** A reach predictor, an MLP from an embedding and its joint count to
  the reached fraction, fit to every exact evaluation so far; beside it, the decoded
  design's size, exact and differentiable through the decoder.
- **The search.** One population per joint count, scored in turn. After the first (random
  designs, encoded), each round starts from the best embeddings found for that joint count,
  perturbed, and takes Adam steps up the surrogate's objective (predicted reach minus
  ``size_weight`` × size); the results are decoded and scored exactly before they count.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor, nn

from robot_embed.batching import StructureTable
from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.config.design import DesignConfig
from robot_embed.config.models import EncoderConfig
from robot_embed.design.space import PER_JOINT, Design, decode, sample, sizes
from robot_embed.models.encoders import TreeDecoder, TreeEncoder
from robot_embed.models.message_passing import mlp

if TYPE_CHECKING:
    from robot_embed.design.scoring import ExactScorer

#: The embedding: its width and the encoder's hidden width (tree message passing, 2 rounds).
EMBEDDING = EncoderConfig(
    target="structure", features="spatial", embedding_dim=16, hidden_dim=32, rounds=2
)
#: Per node out of the decoder: offset (3, in units of max_link), cos and sin of the
#: twist, the type gene (the flange node: its offset only).
NODE_OUT = 6
#: Encoder–decoder training: designs drawn, steps, batch.
TRAIN_DESIGNS, TRAIN_STEPS, TRAIN_BATCH = 1024, 500, 256
#: The reach predictor's Adam steps after each exact batch (each on at most FIT_BATCH
#: scored embeddings per DOF), and the search's steps.
FIT_STEPS, FIT_BATCH, ASCENT_STEPS = 40, 512, 20
#: Step size and starting noise, both in units of the embeddings' spread.
ASCENT_LR, NOISE = 0.05, 0.3


def _targets(config: DesignConfig, designs: list[Design]) -> Tensor:
    """(N, 6) what the decoder should give each node of ``designs`` (nodes in order)."""
    rows = []
    for design in designs:
        p = torch.as_tensor(design.parameters)
        joints = p[: PER_JOINT * design.dof].view(design.dof, PER_JOINT)
        out = torch.zeros(design.dof + 1, NODE_OUT, dtype=torch.float64)
        out[:-1, :3] = joints[:, :3] / config.max_link
        out[-1, :3] = p[PER_JOINT * design.dof :] / config.max_link
        out[:-1, 3], out[:-1, 4] = torch.cos(joints[:, 3]), torch.sin(joints[:, 3])
        out[:-1, 5] = joints[:, 4]
        rows.append(out)
    return torch.cat(rows).float()


class DesignSpace(nn.Module):
    """Encoder and decoder between designs of ``config`` and embeddings."""

    def __init__(self, config: DesignConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = TreeEncoder(EMBEDDING)
        self.decoder = TreeDecoder(EMBEDDING, NODE_OUT)
        # One template per joint count gives the decoder its chain (topology only).
        rng = np.random.default_rng(0)
        self.templates = {d: sample(config, rng, 1, d)[0] for d in config.dof}
        self._chains = StructureTable([decode(config, t) for t in self.templates.values()])

    def batch(self, designs: list[Design]) -> TreeBatch:
        table = StructureTable([decode(self.config, d) for d in designs])
        return table.batch(torch.arange(len(designs)), "structure_spatial")

    def chains(self, dof: int, count: int) -> TreeBatch:
        """``count`` chains of ``dof`` joints (the decoder's topology)."""
        row = list(self.templates).index(dof)
        return self._chains.batch(torch.full((count,), row), "structure_spatial")

    def encode(self, designs: list[Design]) -> Tensor:
        return self.encoder(self.batch(designs))

    def parameters_of(self, z: Tensor, dof: int) -> Tensor:
        """(B, D) embeddings → (B, 5 dof + 3) design parameters, within the bounds;
        differentiable in ``z``."""
        out = self.decoder(z, self.chains(dof, z.shape[0])).view(z.shape[0], dof + 1, NODE_OUT)
        offsets = self.config.max_link * torch.tanh(out[..., :3])
        twist = torch.atan2(out[:, :-1, 4], out[:, :-1, 3])
        gene = torch.tanh(out[:, :-1, 5])
        joints = torch.cat([offsets[:, :-1], twist[..., None], gene[..., None]], -1)
        return torch.cat([joints.flatten(1), offsets[:, -1]], 1)

    def designs(self, z: Tensor, dof: int) -> list[Design]:
        """The designs that embeddings ``z`` (B, D) decode to."""
        return [Design(dof, p) for p in self.parameters_of(z, dof).double().numpy()]

    def fit(self, rng: np.random.Generator) -> None:
        """The encoder–decoder on designs drawn from the space (no IK, no targets)."""
        designs = sample(self.config, rng, TRAIN_DESIGNS)
        table = StructureTable([decode(self.config, d) for d in designs])
        wanted = _targets(self.config, designs)  # rows: the table's nodes
        optimizer = torch.optim.Adam(self.parameters(), lr=3e-3)
        generator = torch.Generator().manual_seed(int(rng.integers(2**31)))
        for _ in range(TRAIN_STEPS):
            index = torch.randint(len(designs), (TRAIN_BATCH,), generator=generator)
            batch = table.batch(index, "structure_spatial")
            error = (self.decoder(self.encoder(batch), batch) - wanted[batch.flat.source]).square()
            error[batch.flat.is_end_effector, 3:] = 0.0  # the flange has an offset only
            optimizer.zero_grad(set_to_none=True)
            error.mean().backward()
            optimizer.step()
        self.requires_grad_(False)


class ReachPredictor(nn.Module):
    """Reached fraction from an embedding and its joint count (one-hot over the range)."""

    def __init__(self, dofs: tuple[int, ...]) -> None:
        super().__init__()
        self.dofs = dofs
        self.net = mlp([EMBEDDING.embedding_dim + len(dofs), 64, 64, 1])

    def forward(self, z: Tensor, dof: int) -> Tensor:
        hot = z.new_zeros((z.shape[0], len(self.dofs)))
        hot[:, self.dofs.index(dof)] = 1.0
        return torch.sigmoid(self.net(torch.cat([z, hot], -1)))[:, 0]


def embedding_search(
    config: DesignConfig, scorer: ExactScorer, rng: np.random.Generator
) -> Iterator[int]:
    with torch.random.fork_rng():  # seeded weights, the caller's torch RNG untouched
        torch.manual_seed(int(rng.integers(2**31)))
        space = DesignSpace(config)
        predictor = ReachPredictor(config.dof)
    space.fit(rng)
    fitter = torch.optim.Adam(predictor.parameters(), lr=3e-3)
    generator = torch.Generator().manual_seed(config.seed)
    seen: dict[int, Seen] = {}
    while True:
        for dof in config.dof:
            if dof in seen:
                z, designs = _propose(config, space, predictor, dof, seen[dof], rng)
            else:  # the first round: random designs, encoded and decoded
                with torch.no_grad():
                    z = space.encode(sample(config, rng, config.population, dof))
                    designs = space.designs(z, dof)
            scored = scorer.score(designs)
            yield len(scorer.history)
            if len(scored) < len(designs):
                return
            batch = Seen(
                z[: len(scored)],
                torch.as_tensor([r.reached for r in scored], dtype=torch.float32),
                torch.as_tensor([r.score for r in scored]),
            )
            seen[dof] = seen[dof].extend(batch) if dof in seen else batch
            _fit(predictor, fitter, seen, generator)


@dataclass(frozen=True)
class Seen:
    """The exactly scored embeddings of one DOF: z (M, D), reached (M,), score (M,)."""

    z: Tensor
    reached: Tensor
    score: Tensor

    def extend(self, other: Seen) -> Seen:
        return Seen(
            torch.cat([self.z, other.z]),
            torch.cat([self.reached, other.reached]),
            torch.cat([self.score, other.score]),
        )


def _fit(
    predictor: ReachPredictor,
    fitter: torch.optim.Optimizer,
    seen: dict[int, Seen],
    generator: torch.Generator,
) -> None:
    """``FIT_STEPS`` Adam steps of the reach predictor's squared error, each on at most
    ``FIT_BATCH`` scored embeddings of every DOF (a constant cost per round)."""
    for _ in range(FIT_STEPS):
        loss = torch.zeros(())
        for dof, rows in seen.items():
            count = rows.z.shape[0]
            pick = (
                torch.arange(count)
                if count <= FIT_BATCH
                else torch.randperm(count, generator=generator)[:FIT_BATCH]
            )
            loss = loss + (predictor(rows.z[pick], dof) - rows.reached[pick]).square().sum()
        fitter.zero_grad(set_to_none=True)
        loss.backward()
        fitter.step()


def _propose(
    config: DesignConfig,
    space: DesignSpace,
    predictor: ReachPredictor,
    dof: int,
    seen: Seen,
    rng: np.random.Generator,
) -> tuple[Tensor, list[Design]]:
    """Embeddings climbed from the best seen for ``dof``, and their decoded designs."""
    known = seen.z
    spread = known.std(0).clamp(min=1e-3)
    best = torch.argsort(seen.score, descending=True, stable=True)[: config.population]
    starts = known[best.repeat(math.ceil(config.population / len(best)))[: config.population]]
    noise = torch.as_tensor(rng.standard_normal(starts.shape), dtype=starts.dtype)
    z = (starts + NOISE * spread * noise).requires_grad_()
    ascent = torch.optim.Adam([z], lr=ASCENT_LR * float(spread.mean()))
    for _ in range(ASCENT_STEPS):
        metres = sizes(config, dof, space.parameters_of(z, dof).double())
        objective = predictor(z, dof).double() - config.size_weight * metres
        ascent.zero_grad(set_to_none=True)
        (-objective.sum()).backward()
        ascent.step()
    with torch.no_grad():
        return z.detach(), space.designs(z, dof)
