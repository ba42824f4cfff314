"""The spatial pipeline of `robot-embed reproduce --preset spatial`: embeddings and
learned FK/IK of spatial robots, judged on the real robots of ``pybullet_data`` that no
run trained on.

generate (arms 3-7 joints, hands and legged bodies of 2-4 chains; and every real arm,
hand and legged robot, held out) → pretrain (structure and pose, FB) → multi-task
training (tree and MLP) → evaluation (in-family held-out robots, every real robot zero-
shot) → IK from learned vs random seeds → IK samples scored → fine-tuning on a real arm
(vs from scratch) → t-SNE of structure embeddings with the real robots among the random ones →
report. The ``spatial-long`` preset's tree run (``RUNS/train-tree``, with the references
it is compared to) is the one that ships: ``python scripts/ship.py RUN`` copies it into the
source tree as a release step.

Its stages run under the one driver, :func:`robot_embed.reproduce.reproduce`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from robot_embed.config.data import GenerateConfig
from robot_embed.config.ik import IKConfig
from robot_embed.config.training import RunConfig
from robot_embed.data.dataset import load_dataset, read_manifest
from robot_embed.data.generate import generate_dataset
from robot_embed.evaluation import figures
from robot_embed.evaluation.embeddings import tsne
from robot_embed.evaluation.ik_samples import score_samples
from robot_embed.evaluation.ik_seeds import STARTS, compare_seeds
from robot_embed.evaluation.metrics import ERRORS, evaluate_run, evaluate_runs, summaries
from robot_embed.evaluation.report import Block
from robot_embed.pretrained import REFERENCES, References
from robot_embed.reproduce.common import error_medians, train_planned
from robot_embed.reproduce.presets import Preset
from robot_embed.robots import KinematicTree, read_urdf
from robot_embed.robots.real import (
    JUDGED,
    REAL_ROBOTS,
    pybullet_data_path,
    real_robot_files,
    robot_label,
)
from robot_embed.runs import DESCENT_STEPS, load_run

#: The runs of :func:`plan`, in the order they are trained.
RUN_NAMES = ("pretrain-structure-fb", "pretrain-pose-fb", "train-tree", "train-mlp")
#: The real arm that fine-tuning adapts to.
FINETUNE_ROBOT = "kuka_iiwa/model.urdf"


def plan(preset: Preset, data: Path, runs: Path, seed: int, manifest: dict) -> dict[str, RunConfig]:
    """Every run by name, in the order they are trained."""
    nodes, ees = int(manifest["max_nodes"]), int(manifest["max_end_effectors"])
    common = {"data": str(data), "lr": preset.lr, "seed": seed, "eval_samples": 4000}
    out: dict[str, RunConfig] = {}
    for target, steps, batch in (
        ("structure", preset.structure_steps, preset.structure_batch),
        ("pose", preset.pose_steps, preset.pose_batch),
    ):
        encoder = preset.spatial_encoder("tree", target, nodes)
        out[f"pretrain-{target}-fb"] = RunConfig(
            stage="pretrain",
            task="fb",
            steps=steps,
            batch_size=batch,
            **{target: encoder},
            **common,
        )
    training = {
        "ik_loss": "both",
        "w_fk": 1.0,
        "w_ik": 1.0,
        "lr_schedule": "cosine",
        "max_end_effectors": ees,
        "batch_size": preset.mtl_batch,
    }
    out["train-tree"] = RunConfig(
        stage="train",
        structure=preset.spatial_encoder("tree", "structure", nodes),
        pose=preset.spatial_encoder("tree", "pose", nodes),
        structure_encoder_run=str(runs / "pretrain-structure-fb"),
        pose_encoder_run=str(runs / "pretrain-pose-fb"),
        steps=preset.mtl_steps,
        ik_hypotheses=preset.ik_hypotheses,
        **training,
        **common,
    )
    out["train-mlp"] = RunConfig(
        stage="train",
        structure=preset.spatial_encoder("mlp", "structure", nodes),
        pose=preset.spatial_encoder("mlp", "pose", nodes),
        steps=preset.baseline_steps,
        **training,
        **common,
    )
    return out


#: The summaries the spatial report keeps of each error.
GROUPS = ("overall", "by_family", "by_robot")


def _evaluate(runs: Path, data: Path, real: Path) -> dict:
    """Each run on in-family robots (seen and held out) and on every real robot zero-shot."""
    names = ("train-tree", "train-mlp")
    real_robots = {"real_robots": (real, "metrics_real.json")}
    return evaluate_runs({name: runs / name for name in names}, data, real_robots, GROUPS)


def judged_robots(
    data_dir: Path | None, per_family: dict[str, int]
) -> list[tuple[str, KinematicTree]]:
    """Held-out robots of the dataset (up to ``per_family[f]`` of family f, spread over
    its sizes: the dataset lists them by size; none without ``data_dir``), then every real
    arm, by label."""
    real = [(robot_label(p), read_urdf(p)) for p in real_robot_files(("arm",))]
    if data_dir is None:
        return real
    data = load_dataset(data_dir)
    held = data.structure_test.tolist()
    out = []
    for family, count in per_family.items():
        members = [
            t for t, f, h in zip(data.trees, data.families, held, strict=True) if f == family and h
        ]
        picked = members[:: max(1, len(members) // count)][:count] if count else []
        out += [(f"in-family {t.name}", t) for t in picked]
    return out + real


def _seeding(runs: Path, data_dir: Path, preset: Preset, seed: int) -> dict:
    run = load_run(runs / "train-tree", "cpu")
    return {
        name: compare_seeds(run, tree, preset.ik_targets, seed, IKConfig())
        for name, tree in judged_robots(data_dir, {"arm": 8})
    }


def _sampling(runs: Path, data_dir: Path, preset: Preset, seed: int) -> dict:
    """IKFlow's scores of the tree run's IK samples (all its hypotheses) per robot."""
    run = load_run(runs / "train-tree", "cpu")
    return {
        name: score_samples(run, tree, preset.sample_targets, seed, run.hypotheses, IKConfig())
        for name, tree in judged_robots(data_dir, {"arm": 5, "hand": 2, "legged": 2})
    }


def _finetune(out: Path, runs: Path, preset: Preset, seed: int, workers: int) -> dict:
    """Error on one real arm vs the number of its poses trained on: fine-tuned from the
    tree run, or trained from scratch with the same steps."""
    urdf = str(pybullet_data_path() / FINETUNE_ROBOT)
    test_dir = out / "finetune" / "test"
    generate_dataset(
        test_dir, GenerateConfig(urdf=(urdf,), poses_per_robot=2000, seed=seed + 7), workers
    )
    base = load_run(runs / "train-tree", "cpu").config
    results: dict = {}
    for count in preset.finetune_poses:
        data = out / "finetune" / f"data-{count}"
        generate_dataset(
            data, GenerateConfig(urdf=(urdf,), poses_per_robot=count, seed=seed + 3), workers
        )
        for mode in ("finetuned", "scratch"):
            config = replace(
                base,
                data=str(data),
                steps=preset.finetune_steps,
                structure_encoder_run=None,
                pose_encoder_run=None,
                init_run=str(runs / "train-tree") if mode == "finetuned" else None,
                data_id=None,
            )
            run = out / "finetune" / f"{mode}-{count}"
            train_planned(config, run, progress=False)
            metrics = evaluate_run(run, test_dir, "all", "all", run / "metrics_test.json")
            results.setdefault(mode, {})[str(count)] = summaries(metrics, ("overall",))["overall"]
    figures.plot_finetuning(results, out / "finetuning.png")
    return results


def _embeddings(
    out: Path, runs: Path, data_dir: Path, real_dir: Path, preset: Preset, seed: int
) -> dict:
    """Embed every robot (training and real), write the references the package ships, the
    t-SNE map, and each real robot's nearest training robots."""
    run = load_run(runs / "train-tree", "cpu")
    data, real = load_dataset(data_dir), load_dataset(real_dir)
    z, z_real = run.embed_structure(data.trees).numpy(), run.embed_structure(real.trees).numpy()
    references = References(
        names=[t.name for t in data.trees] + [t.name for t in real.trees],
        families=list(data.families) + [_kind(t.name) for t in real.trees],
        sources=["train"] * len(data.trees) + ["real"] * len(real.trees),
        embedding=np.concatenate([z, z_real]),
    )
    references.write(runs / "train-tree" / REFERENCES)
    # Every real robot on the map, among at most tsne_points random ones.
    rng = np.random.default_rng(seed)
    keep = max(preset.tsne_points - len(z_real), 0)
    random_rows = np.sort(rng.permutation(len(z))[:keep])
    rows = np.concatenate([random_rows, len(z) + np.arange(len(z_real))])
    _, points = tsne(references.embedding[rows], seed, max_points=rows.size)
    dof = np.asarray([t.n_joints for t in data.trees] + [t.n_joints for t in real.trees])
    names = [references.names[r] for r in rows]
    figures.plot_structure_map(
        points,
        np.asarray(references.families)[rows],
        dof[rows],
        rows >= len(z),
        names,
        out / "structure_map.png",
    )
    nearest = {
        name: references.nearest(row, "train", 3)
        for name, row in zip(references.names[len(z) :], z_real, strict=True)
    }
    return nearest


def _kind(label: str) -> str:
    """The kind (arm, hand, legged) of a real robot by its label."""
    root = pybullet_data_path()
    for kind, files in REAL_ROBOTS.items():
        if any(robot_label(root / f) == label for f in files):
            return kind
    return "real"


#: The stages whose work returns results: their key in the report and the file they are
#: kept in.
SAVED = {
    "evaluate": ("evaluation", "evaluation.json"),
    "IK from learned seeds": ("seeding", "ik_seeds.json"),
    "IK samples": ("sampling", "ik_samples.json"),
    "fine-tuning on a real arm": ("finetune", "finetune.json"),
    "embeddings and t-SNE": ("nearest", "nearest.json"),
}


def planned(preset: Preset, out: Path, seed: int) -> dict[str, RunConfig]:
    """The runs of the pipeline in ``out``, planned once its dataset (its tree sizes)
    exists."""
    data = out / "data"
    return plan(preset, data, out / "runs", seed, read_manifest(data))


def stages(
    preset: Preset, out: Path, seed: int, workers: int
) -> list[tuple[str, Callable[[], object]]]:
    """The pipeline's stages in order, each a name and its work (the work of a stage in
    :data:`SAVED` returns its results)."""
    data_dir, real_dir, runs = out / "data", out / "data_real", out / "runs"
    family = GenerateConfig(
        family="spatial",
        robots_per_joint=preset.robots_per_size,
        poses_per_robot=preset.poses_per_robot,
        seed=seed,
    )
    real = GenerateConfig(
        urdf=tuple(str(p) for p in real_robot_files(JUDGED)),
        poses_per_robot=preset.real_poses,
        seed=seed + 1,
    )

    def train_run(name: str) -> None:
        train_planned(planned(preset, out, seed)[name], runs / name, progress=False)

    def curves() -> None:
        compared = {"tree": runs / "train-tree", "MLP": runs / "train-mlp"}
        panels = [
            ("(a) FK position", "fk_mae_m", compared),
            ("(b) IK through FK", "ik_ee_mae_m", compared),
        ]
        figures.plot_learning_curves(panels, out / "learning_curves.png")

    work: list[tuple[str, Callable[[], object]]] = [
        ("generate spatial families", lambda: generate_dataset(data_dir, family, workers)),
        ("generate real robots (held out)", lambda: generate_dataset(real_dir, real, workers)),
        *((name, lambda n=name: train_run(n)) for name in RUN_NAMES),
        ("evaluate", lambda: _evaluate(runs, data_dir, real_dir)),
        ("IK from learned seeds", lambda: _seeding(runs, data_dir, preset, seed)),
        ("IK samples", lambda: _sampling(runs, data_dir, preset, seed)),
        ("fine-tuning on a real arm", lambda: _finetune(out, runs, preset, seed, workers)),
        (
            "embeddings and t-SNE",
            lambda: _embeddings(out, runs, data_dir, real_dir, preset, seed),
        ),
        ("learning curves", curves),
    ]
    return work


def extra(preset: Preset, out: Path) -> dict:
    """What the report holds beyond the shared header and the stages' results."""
    return {"real_robots": [robot_label(p) for p in real_robot_files(JUDGED)]}


_ERROR_HEADERS = [
    "FK pos (mm)",
    "FK rot (deg)",
    "IK decoder pos (mm)",
    "rot (deg)",
    "IK + descent pos (mm)",
    "rot (deg)",
]


def _seed_row(name: str, result: dict) -> list[str]:
    cells = [name]
    for start in STARTS:
        r = result[start]
        cells += [f"{r['solved']:.1%}", f"{r['mean_iterations']:.1f}", f"{r['seconds']:.2f}"]
    best = result["random"]
    cells += [f"{best['best_solved']:.1%}", f"{best['best_seconds']:.2f}"]
    return cells + [f"{result[start]['random_at_equal_time']:.1%}" for start in STARTS[1:]]


def _sample_row(name: str, r: dict) -> list[str]:
    return [
        name,
        f"{r['sample_position_mm']:.1f}",
        f"{r['sample_rotation_deg']:.1f}",
        f"{r['best_position_mm']:.1f}",
        f"{r['best_rotation_deg']:.1f}",
        f"{r['inside_limits']:.1%}",
        f"{r['distinct_from_samples']:.0f}",
        f"{r['distinct_from_random']:.0f}",
        f"{r['seconds'] * 1e3:.0f}",
    ]


def spatial_blocks(report: dict) -> list[Block]:
    """The spatial report: errors per run and kind of robot, per real robot, IK seeding,
    fine-tuning, embeddings, wall time."""
    ev = report["evaluation"]
    rows = []
    for name, entry in ev.items():
        for where, label in (
            ("seen_robots", "seen robots, test poses"),
            ("heldout_robots", "held-out robots"),
            ("real_robots", "real robots (zero-shot)"),
        ):
            m = entry[where]
            medians = (
                ["n/a"] * len(ERRORS) if "not_applicable" in m else error_medians(m["overall"])
            )
            rows.append([name, label, *medians])
    tree = ev["train-tree"]
    real = tree["real_robots"]["by_robot"]
    per_robot = [[r, _kind(r), *error_medians(real, r)] for r in real["fk_position_mm"]]
    held = tree["heldout_robots"]["by_family"]
    families = [[f, *error_medians(held, f)] for f in held["fk_position_mm"]]
    seeding = [_seed_row(name, r) for name, r in report["seeding"].items()]
    sampling = [_sample_row(name, r) for name, r in report["sampling"].items()]
    k = next(iter(report["sampling"].values()))["samples"] if sampling else 1
    finetune = [
        [mode, count, *error_medians(m)]
        for mode, by_count in report["finetune"].items()
        for count, m in by_count.items()
    ]
    nearest = [
        [robot, ", ".join(f"{name} ({d:.2f})" for name, d in near)]
        for robot, near in report["nearest"].items()
    ]
    wall, data = report["wall_seconds"], report["dataset"]
    summary = (
        f"Seed {report['seed']}; {data['n_structures']:,} random robots (arms, hands, legged), "
        f"{data['n_poses']:,} poses; {len(report['real_robots'])} real robots held out of all "
        f"training; {sum(wall.values()) / 60:.1f} min in all."
    )
    seed_headers = ["robots"]
    for start in STARTS:
        seed_headers += [f"{start}: solved", "iterations", "s"]
    seed_headers += ["random, most restarts: solved", "s"]
    seed_headers += [f"random within {start}'s time" for start in STARTS[1:]]
    return [
        ("h1", f"robot-embed spatial report ({report['preset']} preset)"),
        ("p", summary),
        ("h2", "FK and IK of every end effector (medians)"),
        (
            "p",
            "FK: the model's EE pose against the exact one. IK: the exact FK of the model's "
            "joint positions against the target pose (position and orientation given), from "
            f"the IK decoder alone and after {DESCENT_STEPS} steps of gradient descent on the "
            "joint positions through the model's own FK (no exact kinematics).",
        ),
        ("table", ["model", "robots", *_ERROR_HEADERS], rows),
        ("h3", "Held-out robots of the training families"),
        ("table", ["family", *_ERROR_HEADERS], families),
        ("h3", "Every real robot, zero-shot (tree model)"),
        ("table", ["robot", "kind", *_ERROR_HEADERS], per_robot),
        ("h2", "Exact IK from learned seeds"),
        (
            "p",
            "The same full-pose targets and the same LM solver (1e-6 m, 1e-6 rad), from random "
            "starts, from the IK decoder's answer, or from it after the descent through the "
            "learned FK ('learned'); wall time includes the network.",
        ),
        ("table", seed_headers, seeding),
        ("h2", f"IK samples ({k} per target)"),
        (
            "p",
            "The tree run's IK hypotheses for full-pose targets, each moved by the descent "
            "through the model's own FK, scored as IKFlow scores "
            "samples: each sample's worst-EE error by exact FK (median), the best of the "
            f"{k} (least mm + degrees), the share inside the joint limits, the distinct exact "
            "solutions that LM reaches from the samples against those from 64 random starts, "
            "and the sampling's time for all targets.",
        ),
        (
            "table",
            ["robot", "mm", "°", "best mm", "best °", "in limits", "distinct", "random", "ms"],
            sampling,
        ),
        ("h2", "Fine-tuning on a real arm"),
        (
            "img",
            "finetuning.png",
            f"Errors on {FINETUNE_ROBOT} against the number of its poses trained on.",
        ),
        ("table", ["start", "poses", *_ERROR_HEADERS], finetune),
        ("h2", "Structure embeddings"),
        (
            "img",
            "structure_map.png",
            "t-SNE of structure embeddings: random robots by family and by DOF, "
            "real robots labelled.",
        ),
        ("h3", "Nearest training robots of each real robot"),
        ("table", ["real robot", "nearest (distance)"], nearest),
        ("img", "learning_curves.png", "Learning curves of the multi-task runs."),
        ("h2", "Wall time per stage"),
        ("table", ["stage", "seconds"], [[k, f"{v:.1f}"] for k, v in wall.items()]),
        ("h2", "Versions"),
        ("table", ["package", "version"], [[k, v] for k, v in report["versions"].items()]),
    ]


blocks = spatial_blocks
