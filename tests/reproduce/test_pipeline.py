import json

import pytest
import torch

from robot_embed.config.models import EncoderConfig
from robot_embed.evaluation.ik_seeds import STARTS
from robot_embed.reproduce import PRESETS, reproduce
from robot_embed.reproduce.closed import OPEN
from robot_embed.robots.real import JUDGED, real_robot_files, robot_label

FIGURES = [
    "data_distribution.png",
    "learning_curves.png",
    "tsne_embeddings.png",
    "sampled_poses.png",
    "ed_vs_fb.png",
    "ablation.png",
]


def test_every_figure_table_and_number(toy_reproduce):
    for name in FIGURES:
        assert (toy_reproduce / name).read_bytes()[:4] == b"\x89PNG"
    report = json.loads((toy_reproduce / "report.json").read_text())
    evaluation = report["evaluation"]
    assert set(evaluation) == {"train-tree", "train-mlp", "train-tree-large"}
    tree = evaluation["train-tree"]
    assert set(tree["unseen_joint_counts"]["fk_position_mm"]["by_joints"]) == {"5", "6"}
    assert "not_applicable" in evaluation["train-mlp"]["unseen_joint_counts"]
    assert tree["heldout_robots"]["structures"] == "test"
    scores = report["embeddings"]
    for key in ("structure/train-tree", "structure/pretrain-tree-ed", "ablation/3 round trips"):
        # A root readout is the first link's state: it predicts that link (the paper's
        # finding), and the map keeps neighbours.
        assert scores[key]["r2_first_link_length"] > 0.9
        assert scores[key]["tsne_trustworthiness"] > 0.9
    # A mean over the nodes (the downward-only ablation) tells the joint counts apart.
    assert scores["ablation/down"]["knn_accuracy_joints"] > 0.9
    # the MLP sees the zero padding: it tells joint counts apart perfectly (the paper's point)
    assert scores["structure/train-mlp"]["knn_accuracy_joints"] == 1.0
    assert "r2_ee_position" in scores["pose/train-mlp"]
    assert set(report["wall_seconds"]) >= {"generate", "train-tree", "embeddings and t-SNE"}
    assert report["versions"]["torch"] == torch.__version__  # the versions that made it
    markdown = (toy_reproduce / "report.md").read_text()
    html = (toy_reproduce / "report.html").read_text()
    for name in FIGURES:
        assert f"({name})" in markdown and f'src="{name}"' in html
    assert "| train-tree | unseen joint counts (5, 6) |" in markdown
    assert html.startswith("<!DOCTYPE html>") and "<table>" in html


def test_rerun_skips_finished_stages(toy_reproduce, capsys):
    stages = json.loads((toy_reproduce / "stages.json").read_text())
    assert all(entry["done"] for entry in stages["stages"].values())
    reproduce("toy", toy_reproduce, seed=0, workers=1)
    out = capsys.readouterr().out
    assert "train-tree: done" in out and "skipped" in out


def test_other_flags_refused(toy_reproduce):
    with pytest.raises(ValueError, match="preset toy and seed 0"):
        reproduce("toy", toy_reproduce, seed=1)


def test_every_preset_names_encoder_fields_that_exist():
    for preset in PRESETS.values():  # an override of a field EncoderConfig lacks fails here
        for overrides in (preset.encoder, preset.large_encoder):
            assert EncoderConfig(**dict(overrides)).hidden_dim == dict(overrides)["hidden_dim"]


@pytest.fixture(scope="module")
def spatial_toy(tmp_path_factory):
    import dataclasses

    from robot_embed.evaluation import ik_seeds, metrics
    from robot_embed.reproduce import presets

    # One fine-tuning size, four IK targets per robot, the cheapest rung of the restart
    # ladder beside the default and fewer poses for the IK descent: every stage and every
    # key of the report, in less time.
    small = dataclasses.replace(
        PRESETS["spatial-toy"], finetune_poses=(40,), ik_targets=4, sample_targets=4
    )
    with pytest.MonkeyPatch.context() as patch:
        patch.setitem(presets.PRESETS, "spatial-toy", small)
        patch.setattr(ik_seeds, "RESTART_LADDER", (0,))
        # Fewer descent poses than real robots' poses: some robot has no IK entry, and
        # the report says n/a for it.
        patch.setattr(metrics, "DESCENT_POSES", 64)
        out = tmp_path_factory.mktemp("spatial") / "toy"
        reproduce("spatial-toy", out, seed=0, workers=1)
    return out


def test_spatial_pipeline_reports_every_real_robot(spatial_toy):
    report = json.loads((spatial_toy / "report.json").read_text())
    judged = [robot_label(p) for p in real_robot_files(JUDGED)]
    assert report["real_robots"] == judged and len(judged) > 20
    tree = report["evaluation"]["train-tree"]
    assert set(tree["real_robots"]["by_robot"]["fk_position_mm"]) == set(judged)
    # IK is scored from the decoder alone and after the descent through the learned FK.
    assert {"ik_position_mm", "ik_decoder_position_mm"} <= set(tree["real_robots"]["overall"])
    families = set(tree["heldout_robots"]["by_family"]["fk_position_mm"])
    assert families and families <= {"arm", "hand", "legged"}
    arms = {robot_label(p) for p in real_robot_files(("arm",))}
    assert arms <= set(report["seeding"])
    for result in report["seeding"].values():
        assert set(result) == set(STARTS)
        assert all(result[start]["solved"] >= 0.9 for start in STARTS)  # exact LM, 48 restarts
    # The toy tree run's 4 IK hypotheses, scored on every real arm.
    assert arms <= set(report["sampling"])
    assert all(r["samples"] == 4 for r in report["sampling"].values())
    assert "IK samples (4 per target)" in (spatial_toy / "report.md").read_text()
    assert set(report["finetune"]) == {"finetuned", "scratch"}
    assert set(report["nearest"]) == set(judged)
    for name in ("structure_map.png", "finetuning.png", "learning_curves.png"):
        assert (spatial_toy / name).read_bytes()[:4] == b"\x89PNG"
    markdown = (spatial_toy / "report.md").read_text()
    assert "| kuka_iiwa/model | arm |" in markdown
    # 64 descent poses miss some real robot: its IK is absent, and the report was written.
    assert set(tree["real_robots"]["by_robot"]["ik_position_mm"]) < set(judged)


def test_spatial_rerun_skips_finished_stages(spatial_toy, capsys):
    reproduce("spatial-toy", spatial_toy, seed=0, workers=1)
    out = capsys.readouterr().out
    assert "train-tree: done" in out and "[12/12]" in out


def test_closed_chain_pipeline_compares_graph_tree_and_mlp(tmp_path, monkeypatch):
    import dataclasses

    from robot_embed.evaluation import metrics
    from robot_embed.reproduce import presets

    # two families: the four-bar the coupler curve needs, and a robot with two loops
    small = dataclasses.replace(
        PRESETS["closed-toy"], robots_per_size=10, poses_per_robot=8, mtl_steps=4,
        linkages=("four_bar", "parallel_gripper"),
    )  # fmt: skip
    monkeypatch.setitem(presets.PRESETS, "closed-toy", small)
    monkeypatch.setattr(metrics, "DESCENT_POSES", 64)  # what is checked needs no more
    out = tmp_path / "closed"
    reproduce("closed-toy", out, seed=0, workers=1)
    report = json.loads((out / "report.json").read_text())
    assert set(report["evaluation"]) == {"graph", "tree", "mlp", OPEN}
    graph = report["evaluation"]["graph"]  # the one evaluation of every pipeline
    assert set(graph) == {"seen_robots", "heldout_robots"}
    families = set(graph["heldout_robots"]["by_family"]["fk_position_mm"])
    assert families and families <= {"four_bar", "parallel_gripper"}
    assert report["runs"]["train-graph"]["structure"]["loop_edges"] is True
    assert report["runs"]["train-tree"]["structure"]["loop_edges"] is False
    # both tree models read each joint's own features; the MLP has no such head
    assert [report["runs"][f"train-{n}"]["fk_features"] for n in ("graph", "tree", "mlp")] == [
        True,
        True,
        False,
    ]
    coupler = report["coupler"]
    assert coupler["other_branch"] + coupler["unassembled"] <= 181
    for name in ("graph", "tree", "mlp", OPEN):
        assert coupler[name]["median_mm"] > 0
        assert 0 <= coupler[name]["max_mm_data"] < 10_000  # mm: a four-bar is not 10 m long
        if coupler["other_branch"] == 0:  # then the data's curve is the continuous one
            assert coupler[name]["max_mm_data"] == pytest.approx(coupler[name]["max_mm"])
    # the graph run closes the loops on its learned kinematics; left open, it answers else
    assert report["coupler"][OPEN]["median_mm"] != report["coupler"]["graph"]["median_mm"]
    assert (out / "runs" / "train-graph" / "metrics_heldout_loops_open.json").exists()
    for figure in ("coupler_curve.png", "structure_map.png", "learning_curves.png"):
        assert (out / figure).read_bytes()[:4] == b"\x89PNG"
    markdown = (out / "report.md").read_text()
    assert "A four-bar's coupler curve" in markdown and "Held-out robots by family" in markdown
