import numpy as np
import torch

from robot_embed.config.design import DesignConfig
from robot_embed.design import embedding
from robot_embed.design.embedding import DesignSpace, ReachPredictor, Seen, _propose
from robot_embed.design.space import sample, sizes

CONFIG = DesignConfig(dof=(3, 4))


def test_the_decoder_gives_back_the_designs_it_was_trained_on(monkeypatch):
    monkeypatch.setattr(embedding, "TRAIN_DESIGNS", 512)
    monkeypatch.setattr(embedding, "TRAIN_STEPS", 300)
    torch.manual_seed(0)
    space = DesignSpace(CONFIG)
    space.fit(np.random.default_rng(0))
    designs = sample(CONFIG, np.random.default_rng(1), 32, 3)
    with torch.no_grad():
        decoded = space.parameters_of(space.encode(designs), 3).double().numpy()
    wanted = np.stack([d.parameters for d in designs])
    offsets = [0, 1, 2, 5, 6, 7, 10, 11, 12, 15, 16, 17]
    error = np.abs(decoded - wanted)[:, offsets].mean()
    assert error < 0.8 * np.abs(wanted[:, offsets]).mean()  # untrained: about 1.0x
    assert all(d.parameters.shape == (18,) for d in space.designs(torch.zeros(2, 16), 3))


def test_proposals_climb_the_surrogates_objective():
    torch.manual_seed(0)
    space, predictor = DesignSpace(CONFIG), ReachPredictor(CONFIG.dof)
    space.requires_grad_(False)
    zs = torch.randn(40, embedding.EMBEDDING.embedding_dim)
    scores = torch.rand(40, dtype=torch.float64)

    def objective(z: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            metres = sizes(CONFIG, 4, space.parameters_of(z, 4).double())
            return predictor(z, 4).double() - CONFIG.size_weight * metres

    best = zs[torch.argsort(scores, descending=True)[: CONFIG.population]]
    seen = Seen(zs, scores.float(), scores)
    z, designs = _propose(CONFIG, space, predictor, 4, seen, np.random.default_rng(0))
    assert len(designs) == CONFIG.population and all(d.dof == 4 for d in designs)
    assert objective(z).mean() > objective(best).mean()
