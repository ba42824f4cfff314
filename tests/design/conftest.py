import pytest

from robot_embed.design import embedding


@pytest.fixture(autouse=True)
def small_design_space_training(monkeypatch):
    """The embedding method's encoder-decoder trained on a few designs for a few steps:
    what the search tests check does not depend on how well it reconstructs."""
    monkeypatch.setattr(embedding, "TRAIN_DESIGNS", 64)
    monkeypatch.setattr(embedding, "TRAIN_STEPS", 10)
