"""The paper's pipeline of `robot-embed reproduce`: its experiments end to end.

generate → pretrain (structure and pose; ED and FB; tree and MLP) → message-passing
ablation → multi-task training (tree, MLP, and a larger tree) → evaluation (seen robots,
held-out robots, unseen joint counts) → embedding scores and t-SNE → figures → report.

Every stage leaves its results on disk and is recorded in ``DIR/stages.json`` with its
wall time; run the same command again after an interruption and finished stages are
skipped, runs continue from their checkpoints and the dataset from its shards.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from robot_embed.batching.tree_batch import StructureTable
from robot_embed.config.data import GenerateConfig
from robot_embed.config.models import EncoderConfig
from robot_embed.config.training import RunConfig
from robot_embed.data.dataset import RobotDataset, load_dataset
from robot_embed.data.generate import generate_dataset
from robot_embed.evaluation import embeddings as emb
from robot_embed.evaluation import figures
from robot_embed.evaluation.metrics import evaluate_runs
from robot_embed.evaluation.report import Block
from robot_embed.reproduce.common import train_planned
from robot_embed.reproduce.presets import Preset
from robot_embed.runs import load_run

LINK, ANGLE = "first link length (m)", "first joint angle (rad)"
ABLATION = {
    "down": ("down", 1),
    "1 round trip": ("down-up", 1),
    "2 round trips": ("down-up", 2),
    "3 round trips": ("down-up", 3),
}


def _encoder(kind: str, target: str, max_nodes: int, **changes: object) -> EncoderConfig:
    return replace(EncoderConfig(kind=kind, target=target, max_nodes=max_nodes), **changes)


def planned(preset: Preset, out: Path, seed: int) -> dict[str, RunConfig]:
    """Every run of the pipeline in ``out`` by name, in the order they are trained."""
    runs, max_nodes = out / "runs", max(preset.joints) + 1
    common = {"data": str(out / "data"), "lr": preset.lr, "seed": seed}
    plan: dict[str, RunConfig] = {}
    for target, steps, batch in (
        ("structure", preset.structure_steps, preset.structure_batch),
        ("pose", preset.pose_steps, preset.pose_batch),
    ):
        for kind in ("tree", "mlp"):
            for task in ("ed", "fb"):
                encoder = _encoder(kind, target, max_nodes)
                plan[f"pretrain-{target}-{kind}-{task}"] = RunConfig(
                    stage="pretrain",
                    task=task,
                    steps=steps,
                    batch_size=batch,
                    eval_samples=5000,
                    **common,
                    **{target: encoder},
                )
    for label, (schedule, rounds) in ABLATION.items():
        if label == "2 round trips":
            continue  # the main tree FB structure run
        readout = "mean" if schedule == "down" else "root"
        encoder = _encoder(
            "tree", "structure", max_nodes, schedule=schedule, rounds=rounds, readout=readout
        )
        plan[f"ablation-{schedule}-{rounds}"] = RunConfig(
            stage="pretrain",
            structure=encoder,
            task="fb",
            steps=preset.structure_steps,
            batch_size=preset.structure_batch,
            **common,
        )
    for kind in ("tree", "mlp"):
        plan[f"train-{kind}"] = RunConfig(
            stage="train",
            structure=_encoder(kind, "structure", max_nodes),
            pose=_encoder(kind, "pose", max_nodes),
            structure_encoder_run=str(runs / f"pretrain-structure-{kind}-fb"),
            pose_encoder_run=str(runs / f"pretrain-pose-{kind}-fb"),
            steps=preset.mtl_steps,
            batch_size=preset.mtl_batch,
            eval_samples=5000,
            **common,
        )
    wide = dict(preset.large_encoder)
    plan["train-tree-large"] = RunConfig(
        stage="train",
        structure=_encoder("tree", "structure", max_nodes, **wide),
        pose=_encoder("tree", "pose", max_nodes, **wide),
        ik_loss="ee",
        w_fk=1.0,
        w_ik=1.0,
        lr_schedule="cosine",
        steps=preset.large_steps,
        batch_size=preset.mtl_batch,
        eval_samples=5000,
        **common,
    )
    return plan


def ablation_run(runs: Path, label: str) -> Path:
    schedule, rounds = ABLATION[label]
    if label == "2 round trips":
        return runs / "pretrain-structure-tree-fb"
    return runs / f"ablation-{schedule}-{rounds}"


def _evaluate(runs: Path, data: Path, unseen: Path) -> dict:
    """FK/IK errors of the multi-task runs: seen robots, held-out robots, new joint counts."""
    names = ("train-tree", "train-mlp", "train-tree-large")
    unseen_counts = {"unseen_joint_counts": (unseen, "metrics_unseen.json")}
    return evaluate_runs({name: runs / name for name in names}, data, unseen_counts)


def _embedding_study(out: Path, runs: Path, data: RobotDataset, seed: int, preset: Preset) -> dict:
    """Scores, t-SNE maps and the figures built on them."""
    table = StructureTable(data.trees)
    scores: dict = {}
    maps: dict[str, emb.TsneMap] = {}

    def study(key: str, run_dir: Path, which: str) -> None:
        run = load_run(run_dir, device="cpu")
        scores[key], maps[key] = emb.study(
            run, data, table, which, seed, preset.tsne_points, preset.probe_poses
        )

    for kind in ("tree", "mlp"):
        study(f"structure/train-{kind}", runs / f"train-{kind}", "structure")
        study(f"pose/train-{kind}", runs / f"train-{kind}", "pose")
        for task in ("ed", "fb"):
            study(
                f"structure/pretrain-{kind}-{task}",
                runs / f"pretrain-structure-{kind}-{task}",
                "structure",
            )
            study(f"pose/pretrain-{kind}-{task}", runs / f"pretrain-pose-{kind}-{task}", "pose")
    for label in ABLATION:
        study(f"ablation/{label}", ablation_run(runs, label), "structure")

    def column(key: str, title: str, feature: str) -> tuple:
        m = maps[key]
        return (title, m.points, m.joints, m.first_feature, feature)

    figures.plot_tsne_grid(
        [
            column("structure/train-tree", "(a-1) structure, tree", LINK),
            column("structure/train-mlp", "(a-2) structure, MLP", LINK),
            column("pose/train-tree", "(b-1) pose, tree", ANGLE),
            column("pose/train-mlp", "(b-2) pose, MLP", ANGLE),
        ],
        out / "tsne_embeddings.png",
    )
    figures.plot_tsne_grid(
        [
            column("structure/pretrain-tree-ed", "(a) ED, structure", LINK),
            column("structure/pretrain-tree-fb", "(b) FB, structure", LINK),
            column("pose/pretrain-tree-ed", "(c) ED, pose", ANGLE),
            column("pose/pretrain-tree-fb", "(d) FB, pose", ANGLE),
        ],
        out / "ed_vs_fb.png",
    )
    figures.plot_tsne_grid(
        [
            column(f"ablation/{label}", f"({chr(97 + i)}) {label}", LINK)
            for i, label in enumerate(ABLATION)
        ],
        out / "ablation.png",
    )
    # Poses at both ends of the pose-embedding cluster's long axis (paper Fig. 8).
    probes = emb.probe_poses(data, preset.probe_poses, seed)[0]
    ends = figures.cluster_ends(maps["pose/train-tree"], data, probes)
    figures.plot_sampled_poses(ends, out / "sampled_poses.png")
    return scores


def _learning_curves(out: Path, runs: Path) -> None:
    def pair(stem: str) -> dict[str, Path]:
        return {
            f"{kind} {task.upper()}": runs / f"{stem}-{kind}-{task}"
            for kind in ("tree", "mlp")
            for task in ("ed", "fb")
        }

    mtl = {
        "tree": runs / "train-tree",
        "MLP": runs / "train-mlp",
        "tree (large)": runs / "train-tree-large",
    }
    figures.plot_learning_curves(
        [
            ("(a) structure pretraining", "loss", pair("pretrain-structure")),
            ("(b) pose pretraining", "loss", pair("pretrain-pose")),
            ("(c) multi-task: FK", "fk_mae_m", mtl),
            ("(d) multi-task: IK (angles)", "ik_angle_mae_rad", mtl),
            ("(e) multi-task: IK (EE through FK)", "ik_ee_mae_m", mtl),
        ],
        out / "learning_curves.png",
    )


#: The stages whose work returns results: their key in the report and the file they are
#: kept in.
SAVED = {
    "evaluate": ("evaluation", "evaluation.json"),
    "embeddings and t-SNE": ("embeddings", "embeddings.json"),
}


def stages(
    preset: Preset, out: Path, seed: int, workers: int
) -> list[tuple[str, Callable[[], object]]]:
    """The pipeline's stages in order, each a name and its work (the work of a stage in
    :data:`SAVED` returns its results)."""
    data_dir, unseen_dir, runs = out / "data", out / "data_unseen", out / "runs"
    generate = GenerateConfig(
        joints=preset.joints,
        robots_per_joint=preset.robots_per_size,
        poses_per_robot=preset.poses_per_robot,
        seed=seed,
    )
    unseen = GenerateConfig(
        joints=preset.unseen_joints,
        robots_per_joint=preset.unseen_robots,
        poses_per_robot=preset.unseen_poses,
        seed=seed + 1,
        heldout_robot_fraction=0.0,
    )
    loaded: list[RobotDataset] = []

    def data() -> RobotDataset:
        """The dataset, loaded once it exists and then kept."""
        if not loaded:
            loaded.append(load_dataset(data_dir))
        return loaded[0]

    def train_run(name: str, config: RunConfig) -> None:
        train_planned(config, runs / name, data=data())

    return [
        ("generate", lambda: generate_dataset(data_dir, generate, workers)),
        ("generate unseen joint counts", lambda: generate_dataset(unseen_dir, unseen, workers)),
        (
            "data figure",
            lambda: figures.plot_data_distribution(data(), out / "data_distribution.png"),
        ),
        *(
            (name, lambda n=name, c=config: train_run(n, c))
            for name, config in planned(preset, out, seed).items()
        ),
        ("evaluate", lambda: _evaluate(runs, data_dir, unseen_dir)),
        ("embeddings and t-SNE", lambda: _embedding_study(out, runs, data(), seed, preset)),
        ("learning curves", lambda: _learning_curves(out, runs)),
    ]


def extra(preset: Preset, out: Path) -> dict:
    """What the report holds beyond the shared header and the stages' results."""
    return {}


#: The metrics the planar report quotes: the EE's FK error and the one-shot IK's.
FK, IK = "fk_position_mm", "ik_decoder_position_mm"


def _mm(metrics: dict, key: str, stat: str = "median") -> str:
    if "not_applicable" in metrics:
        return "n/a"
    return f"{metrics[key]['overall'][stat]:.1f}"


def _f(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _error_table(evaluation: dict) -> Block:
    rows = []
    for name, entry in evaluation.items():
        for where, label in (
            ("seen_robots", "seen robots, test poses"),
            ("heldout_robots", "held-out robots"),
            ("unseen_joint_counts", "unseen joint counts (5, 6)"),
        ):
            m = entry[where]
            rows.append(
                [
                    name,
                    label,
                    _mm(m, FK),
                    _mm(m, FK, "p90"),
                    _mm(m, IK),
                    _mm(m, IK, "p90"),
                    "n/a"
                    if "not_applicable" in m
                    else _f(m["ik_decoder_joint_error"]["overall"]["mean"]),
                ]
            )
    headers = [
        "model",
        "robots",
        "FK median (mm)",
        "FK p90 (mm)",
        "IK median (mm)",
        "IK p90 (mm)",
        "IK angle MAE (rad)",
    ]
    return ("table", headers, rows)


def _joint_table(evaluation: dict) -> Block:
    rows = []
    for name, entry in evaluation.items():
        for where in ("seen_robots", "unseen_joint_counts"):
            m = entry[where]
            if "not_applicable" in m:
                continue
            for joints, fk in m[FK]["by_joints"].items():
                ik = m[IK]["by_joints"][joints]
                rows.append([name, joints, f"{fk['median']:.1f}", f"{ik['median']:.1f}"])
    return ("table", ["model", "joints", "FK median (mm)", "IK median (mm)"], rows)


def _score_table(scores: dict, prefix: str, columns: list[str]) -> Block:
    rows = []
    for key, values in scores.items():
        if key.startswith(prefix):
            rows.append([key[len(prefix) :]] + [_f(values.get(c)) for c in columns])
    return ("table", ["embedding", *columns], rows)


def _readings(report: dict) -> dict[str, str]:
    """One-line readings of each figure, from the numbers."""
    ev, sc = report["evaluation"], report["embeddings"]
    tree, mlp = ev["train-tree"]["seen_robots"], ev["train-mlp"]["seen_robots"]
    large = ev["train-tree-large"]
    s_tree, s_mlp = sc["structure/train-tree"], sc["structure/train-mlp"]
    p_tree, p_mlp = sc["pose/train-tree"], sc["pose/train-mlp"]
    ed, fb = sc["structure/pretrain-tree-ed"], sc["structure/pretrain-tree-fb"]
    ablation = {k.split("/", 1)[1]: v for k, v in sc.items() if k.startswith("ablation/")}
    best = max(ablation, key=lambda k: ablation[k]["knn_accuracy_joints"])
    return {
        "curves": (
            f"Paper config after training: FK median {_mm(tree, FK)} mm (tree) vs "
            f"{_mm(mlp, FK)} mm (MLP); IK median {_mm(tree, IK)} mm vs "
            f"{_mm(mlp, IK)} mm; the larger tree reaches FK "
            f"{_mm(large['seen_robots'], FK)} mm and IK "
            f"{_mm(large['seen_robots'], IK)} mm."
        ),
        "tsne": (
            "Joint count from the structure embedding by 5-NN: "
            f"{s_tree['knn_accuracy_joints']:.2f} (tree) vs "
            f"{s_mlp['knn_accuracy_joints']:.2f} (MLP); first-link R² "
            f"{s_tree['r2_first_link_length']:.2f} vs {s_mlp['r2_first_link_length']:.2f}; pose "
            f"embeddings give the first angle with R² {p_tree['r2_first_angle_sincos']:.2f} vs "
            f"{p_mlp['r2_first_angle_sincos']:.2f}."
        ),
        "poses": "Arms drawn from the two ends of the tree pose-embedding cluster's long axis.",
        "edfb": (
            f"Structure embeddings, ED vs FB: joint-count kNN {ed['knn_accuracy_joints']:.2f} vs "
            f"{fb['knn_accuracy_joints']:.2f}, first-link R² {ed['r2_first_link_length']:.2f} vs "
            f"{fb['r2_first_link_length']:.2f}."
        ),
        "ablation": (
            "Joint-count kNN by schedule: "
            + ", ".join(f"{k} {v['knn_accuracy_joints']:.2f}" for k, v in ablation.items())
            + f"; best: {best}."
        ),
    }


def blocks(report: dict) -> list[Block]:
    read = _readings(report)
    dataset = report["dataset"]
    structure_cols = [
        "knn_accuracy_joints",
        "r2_first_link_length",
        "r2_total_reach",
        "tsne_trustworthiness",
        "spread",
    ]
    pose_cols = ["r2_first_angle_sincos", "r2_ee_position", "tsne_trustworthiness", "spread"]
    wall = report["wall_seconds"]
    return [
        ("h1", f"robot-embed reproduce report ({report['preset']} preset)"),
        (
            "p",
            f"Seed {report['seed']}; {dataset['n_structures']:,} robots, "
            f"{dataset['n_poses']:,} poses; total wall time {sum(wall.values()) / 60:.1f} min.",
        ),
        ("h2", "Data"),
        (
            "img",
            "data_distribution.png",
            "First vs second node feature by joint count (paper Fig. 5).",
        ),
        ("h2", "Learning curves"),
        ("img", "learning_curves.png", read["curves"]),
        ("h2", "Forward and inverse kinematics errors"),
        (
            "p",
            "FK: |predicted EE − true EE|. IK: |FK(predicted angles) − target| with the exact FK.",
        ),
        _error_table(report["evaluation"]),
        ("h3", "Per joint count"),
        _joint_table(report["evaluation"]),
        ("h2", "Embeddings"),
        ("img", "tsne_embeddings.png", read["tsne"]),
        ("h3", "Structure embeddings"),
        _score_table(report["embeddings"], "structure/", structure_cols),
        ("h3", "Pose embeddings"),
        _score_table(report["embeddings"], "pose/", pose_cols),
        ("h2", "Sampled poses"),
        ("img", "sampled_poses.png", read["poses"]),
        ("h2", "ED vs FB"),
        ("img", "ed_vs_fb.png", read["edfb"]),
        ("h2", "Message-passing ablation"),
        ("img", "ablation.png", read["ablation"]),
        _score_table(report["embeddings"], "ablation/", structure_cols),
        ("h2", "Wall time per stage"),
        ("table", ["stage", "seconds"], [[k, f"{v:.1f}"] for k, v in wall.items()]),
        ("h2", "Versions"),
        ("table", ["package", "version"], [[k, v] for k, v in report["versions"].items()]),
        ("p", "Every run's full configuration is in report.json under `runs`."),
    ]
