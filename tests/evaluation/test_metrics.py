import math

import pytest
import torch

from robot_embed.evaluation.metrics import _by, aimed_slots, evaluate_run, summary
from robot_embed.models import EncoderConfig
from robot_embed.training import RunConfig, train


def _keys(value, depth=0):
    """The key structure of a metrics dict, without the names of robots and groups."""
    if not isinstance(value, dict):
        return type(value).__name__ if depth else None
    if depth >= 2:  # inside by_family / by_joints / by_robot: the group names vary
        return "groups"
    return {k: _keys(v, depth + 1) for k, v in value.items()}


@pytest.fixture(scope="module")
def planar_run(tmp_path_factory, tiny_dataset):
    out = tmp_path_factory.mktemp("metrics") / "planar"
    config = RunConfig(
        stage="train",
        data=str(tiny_dataset),
        structure=EncoderConfig(),
        pose=EncoderConfig(target="pose"),
        steps=3,
        batch_size=32,
        eval_samples=32,
    )
    train(config, out, progress=False)
    return out


def test_every_run_has_the_same_metric_keys(
    planar_run, tiny_dataset, spatial_runs, spatial_dataset
):
    planar = evaluate_run(planar_run, tiny_dataset, out=planar_run / "m.json")
    spatial = evaluate_run(spatial_runs / "tree", spatial_dataset, out=planar_run / "s.json")
    kinematic = {k for k in spatial if isinstance(spatial[k], dict)}
    assert {
        "fk_position_mm",
        "fk_rotation_deg",
        "ik_decoder_position_mm",
        "ik_position_mm",
    } <= kinematic
    for key in kinematic:
        assert (
            set(planar[key])
            == set(spatial[key])
            == {
                "overall",
                "by_family",
                "by_joints",
                "by_robot",
            }
        ), key
        assert set(planar[key]["overall"]) == set(spatial[key]["overall"]), key
    assert set(planar) == set(spatial)
    # Values where the model predicts them; None (never NaN) where it does not.
    assert planar["fk_position_mm"]["overall"]["median"] > 0
    assert planar["fk_rotation_deg"]["overall"]["median"] is None
    assert spatial["fk_rotation_deg"]["overall"]["median"] > 0
    assert set(planar["fk_position_mm"]["by_joints"]) == {"2", "3"}
    assert set(spatial["fk_position_mm"]["by_family"]) == {"arm", "hand", "legged"}
    text = (planar_run / "m.json").read_text() + (planar_run / "s.json").read_text()
    assert "NaN" not in text and "Infinity" not in text


def test_groups_match_a_loop_over_the_values():
    """The one-sort grouping gives what a plain loop over the values gives."""
    generator = torch.Generator().manual_seed(0)
    values = torch.rand(500, generator=generator, dtype=torch.float64)
    codes = torch.randint(0, 7, (500,), generator=generator)
    codes[codes == 3] = 4  # a code that never occurs has no group
    names = [f"robot{c}" for c in range(7)]
    grouped = _by(values, codes, names)
    assert set(grouped) == {names[c] for c in codes.tolist()}
    for c in set(codes.tolist()):
        assert grouped[names[c]] == summary(values[codes == c])


def test_summary_of_nothing_is_none_not_nan():
    assert summary(torch.empty(0)) == {"median": None, "p90": None, "mean": None}
    values = summary(torch.tensor([1.0, 2.0, 3.0, 4.0]))
    assert values["median"] == 2.0 and math.isclose(values["p90"], 3.7)


def test_a_second_evaluate_says_it_replaces_the_first(planar_run, tiny_dataset, caplog):
    target = planar_run / "twice.json"
    evaluate_run(planar_run, tiny_dataset, out=target)
    with caplog.at_level("WARNING", logger="robot_embed"):
        evaluate_run(planar_run, tiny_dataset, out=target)
    assert any(f"replacing {target}" in r.getMessage() for r in caplog.records)


def test_aimed_slots_leave_out_the_leaves_of_loop_anchors():
    import numpy as np

    from robot_embed.robots import linkages, reacher

    rng = np.random.default_rng(0)
    trees = [linkages.sample(f, rng) for f in ("four_bar", "parallel_gripper")]
    trees.append(reacher([0.2, 0.1]))  # a tree: its one EE aimed
    assert trees[0].ee_links == ("coupler_point", "rocker_end")
    assert aimed_slots(trees, 3).tolist() == [
        [True, False, False],
        [True, True, False],  # the fingertips, not the followers' anchors
        [True, False, False],
    ]
    assert aimed_slots(trees, 1).tolist() == [[True], [True], [True]]
