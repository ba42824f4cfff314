import numpy as np
import pytest
import torch

from robot_embed.kinematics.table import forward_kinematics
from robot_embed.robots.families import FAMILY_SAMPLERS, reframe, sample_family


@pytest.mark.parametrize(("family", "size"), [("arm", 7), ("hand", 4), ("legged", 4)])
def test_reframing_keeps_every_link_where_it_was(family, size):
    tree = FAMILY_SAMPLERS[family](size, np.random.default_rng(0), "robot")
    other = reframe(tree, np.random.default_rng(1), share=1.0)
    assert not np.allclose(other.axis, tree.axis), "the frames should change"
    q = torch.rand(16, tree.n_joints, dtype=torch.float64) * 2 - 1
    before, after = forward_kinematics(tree, q), forward_kinematics(other, q)
    torch.testing.assert_close(after.position, before.position, atol=1e-12, rtol=0)
    np.testing.assert_allclose(np.linalg.norm(other.axis[tree.movable], axis=1), 1.0)


def test_families_cover_many_axis_directions():
    arms = sample_family("arm", 6, 20, np.random.default_rng(0))
    axes = np.concatenate([t.axis[t.movable] for t in arms])
    aligned = np.round(axes[np.abs(axes).max(1) > 0.999]).astype(int)
    assert len({tuple(a) for a in aligned}) == 6  # ±x, ±y, ±z
