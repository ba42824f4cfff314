import json

import numpy as np
import pytest
import torch

from robot_embed.config.models import EncoderConfig
from robot_embed.evaluation.ik_seeds import STARTS
from robot_embed.kinematics.loops import loop_residual
from robot_embed.kinematics.targets import random_targets
from robot_embed.reproduce import PRESETS, reproduce
from robot_embed.reproduce.closed import OPEN
from robot_embed.robots import linkages
from robot_embed.robots.real import JUDGED, real_robot_files, robot_label
from robot_embed.runs import load_run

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
    record = toy_reproduce / "stages.json"
    stages = json.loads(record.read_text())
    assert all(entry["done"] for entry in stages["stages"].values())
    del stages["stages"]["data figure"]  # rerun one stage: it is recorded last
    record.write_text(json.dumps(stages))
    report = reproduce("toy", toy_reproduce, seed=0, workers=1)
    out = capsys.readouterr().out
    assert "train-tree: done" in out and "skipped" in out and "] data figure\n" in out
    order = [line.split("] ")[1].split(":")[0] for line in out.splitlines() if line[:1] == "["]
    assert list(report["wall_seconds"]) == order  # the report lists them in pipeline order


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
    from robot_embed.reproduce import presets, spatial

    # One fine-tuning size, four IK targets per robot, the cheapest rung of the restart
    # ladder beside the default, fewer poses and steps for the IK descent, and the IK
    # stages on the in-family robots and two real arms: every stage and every key of the
    # report, in less time.
    small = dataclasses.replace(
        PRESETS["spatial-toy"], finetune_poses=(40,), ik_targets=4, sample_targets=4
    )
    judged = spatial.judged_robots

    def fewer(data_dir, per_family):
        robots = judged(data_dir, per_family)
        return [r for r in robots if r[0].startswith("in-family")] + IK_ARMS

    IK_ARMS[:] = [r for r in judged(None, {}) if r[0] in ("kuka_iiwa/model", "xarm/xarm6_robot")]
    with pytest.MonkeyPatch.context() as patch:
        patch.setitem(presets.PRESETS, "spatial-toy", small)
        patch.setattr(ik_seeds, "RESTART_LADDER", (0,))
        patch.setattr(spatial, "judged_robots", fewer)
        # Fewer descent poses than real robots' poses: some robot has no IK entry, and
        # the report says n/a for it.
        patch.setattr(metrics, "DESCENT_POSES", 64)
        patch.setattr(metrics, "DESCENT_STEPS", 10)
        out = tmp_path_factory.mktemp("spatial") / "toy"
        reproduce("spatial-toy", out, seed=0, workers=1)
    return out


#: The real arms of the spatial toy's IK stages.
IK_ARMS: list = []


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
    arms = {name for name, _ in IK_ARMS}
    assert len(arms) == 2 and arms <= set(report["seeding"])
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
    monkeypatch.setattr(metrics, "DESCENT_STEPS", 10)
    out = tmp_path / "closed"
    reproduce("closed-toy", out, seed=0, workers=1)
    report = json.loads((out / "report.json").read_text())
    assert set(report["evaluation"]) == {"graph", "tree", "mlp", OPEN}
    graph = report["evaluation"]["graph"]  # the one evaluation of every pipeline
    assert set(graph) == {"seen_robots", "heldout_robots"}
    families = set(graph["heldout_robots"]["by_family"]["fk_position_mm"])
    assert families and families <= {"four_bar", "parallel_gripper"}
    for entry in report["evaluation"].values():  # every IK answer closes, some moved
        overall = entry["heldout_robots"]["overall"]
        for key in ("ik_decoder", "ik"):
            assert overall[f"{key}_loops_closed"]["mean"] == 1
            assert 0 <= overall[f"{key}_inputs_moved"]["mean"] <= 1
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
    assert "loops closed (%)" in markdown and "inputs moved (%)" in markdown
    assert "aimed EEs (mm)" in markdown
    assert graph["heldout_robots"]["overall"]["fk_aimed_position_mm"]["median"] > 0
    # the learned IK answers a closed chain with its loops closed: the top answer after
    # the descent, and every sample of the pass alone
    run = load_run(out / "runs" / "train-tree", "cpu")
    bar = linkages.sample("four_bar", np.random.default_rng(0))  # a robot it never saw
    position = random_targets(bar, 3, seed=1)[0]
    answers = [
        run.inverse_kinematics([bar] * 3, position, descent_steps=2),
        run.sample_ik([bar] * 3, position, k=run.hypotheses, descent_steps=0).flatten(0, 1),
    ]
    for q in answers:
        assert float(loop_residual(bar, q.double()).max()) < 1e-9


def test_ik_stages_judge_held_out_robots_then_every_real_arm(spatial_dataset):
    from robot_embed.reproduce.spatial import judged_robots

    arms = [robot_label(p) for p in real_robot_files(("arm",))]
    robots = judged_robots(spatial_dataset, {"arm": 1, "hand": 0})
    assert [name for name, _ in robots[1:]] == arms and len(arms) > 5
    assert robots[0][0].startswith("in-family arm")
    assert [name for name, _ in judged_robots(None, {"arm": 1})] == arms
