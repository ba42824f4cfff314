"""The closed-chain pipeline of `robot-embed reproduce --preset closed`: structure and pose
embeddings and learned FK/IK of closed chains, with and without messages along the loops.

generate (four-bars, five-bars, delta robots, Stewart platforms, Cassie-style legs,
parallel grippers; poses sampled on the actuated joints and assembled exactly) → three
multi-task runs on the same data and steps: the graph model (tree message passing plus
messages along the loop edges after each round trip), the tree model on the spanning tree
(loop edges ignored) and the MLP baseline → evaluation on held-out robots by family → a
four-bar's coupler curve, learned against exact → t-SNE of the structure embeddings with
serial arms beside the closed chains → report.

The models read a closed chain's pose as its actuated joints (the passive ones are masked:
the loops set them), so the learned FK is FK from the inputs, as the exact one is. Both
tree models' FK heads read each joint's own features (``fk_features``): a loop amplifies
every millimetre of learned link geometry, and with them the fit gets there sooner.

Its stages run under the one driver, :func:`robot_embed.reproduce.reproduce`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from robot_embed.config.data import GenerateConfig
from robot_embed.config.training import RunConfig
from robot_embed.data.dataset import load_dataset, read_manifest
from robot_embed.data.generate import generate_dataset
from robot_embed.evaluation import figures
from robot_embed.evaluation.embeddings import tsne
from robot_embed.evaluation.metrics import AIMED, evaluate_runs
from robot_embed.evaluation.report import Block
from robot_embed.kinematics.loops import assemble, passive, sweep
from robot_embed.kinematics.table import forward_kinematics
from robot_embed.reproduce.common import error_medians, millimetres, summary_entry, train_planned
from robot_embed.reproduce.presets import Preset
from robot_embed.robots.families import sample_family
from robot_embed.runs import load_run

#: The runs compared, in the order they are trained: (name, encoder kind, loop edges).
MODELS = (("graph", "tree", True), ("tree", "tree", False), ("mlp", "mlp", False))
#: The graph run evaluated with its loops left open.
OPEN = "graph, loops open"
#: Serial arms embedded beside the closed chains on the t-SNE map.
SERIAL_ARMS = 60
_HEADERS = [
    "FK pos (mm)", "aimed EEs (mm)", "FK rot (deg)", "IK pos (mm)", "rot (deg)",
    "IK+descent (mm)", "(deg)", "loops closed (%)", "inputs moved (%)",
]  # fmt: skip


def _columns(by_key: dict, *index: str) -> list[str]:
    """A report row's numbers (:data:`_HEADERS`): the error medians, with the FK position
    of the aimed EEs alone (the leaves of loop anchors left out) beside every leaf's, and
    the shares."""
    errors = error_medians(by_key, *index)
    aimed = millimetres(summary_entry(by_key, AIMED, *index).get("median"))
    return [errors[0], aimed, *errors[1:], *_shares(by_key, *index)]


def _shares(by_key: dict, *index: str) -> list[str]:
    """The shares of IK answers (after the descent) whose loops close, and whose inputs were
    moved to close them, as percentages."""
    means = [
        summary_entry(by_key, key, *index).get("mean")
        for key in ("ik_loops_closed", "ik_inputs_moved")
    ]
    return ["n/a" if mean is None else f"{100 * mean:.1f}" for mean in means]


def plan(preset: Preset, data: Path, seed: int, manifest: dict) -> dict[str, RunConfig]:
    """Every run by name, in the order they are trained: the same data, steps and batch."""
    nodes, ees = int(manifest["max_nodes"]), int(manifest["max_end_effectors"])
    return {
        f"train-{name}": RunConfig(
            stage="train",
            data=str(data),
            structure=preset.spatial_encoder(kind, "structure", nodes, loop_edges=loops),
            pose=preset.spatial_encoder(kind, "pose", nodes, loop_edges=loops),
            steps=preset.mtl_steps,
            batch_size=preset.mtl_batch,
            lr=preset.lr,
            lr_schedule="cosine",
            seed=seed,
            eval_samples=4000,
            ik_loss="both",
            max_end_effectors=ees,
            passive_head=True,
            fk_features=kind == "tree",
        )
        for name, kind, loops in MODELS
    }


def planned(preset: Preset, out: Path, seed: int) -> dict[str, RunConfig]:
    data = out / "data"
    return plan(preset, data, seed, read_manifest(data))


def _evaluate(runs: Path, data: Path) -> dict:
    """Each run on held-out robots (overall and by family) and on the seen robots' test
    poses; and the graph run with its loops left open (its passive joints the head's
    guess: what closing them on the learned kinematics buys)."""
    trained = {name: runs / f"train-{name}" for name, _, _ in MODELS}
    groups = ("overall", "by_family")
    results = evaluate_runs(trained, data, groups=groups)
    graph = {OPEN: runs / "train-graph"}
    return results | evaluate_runs(graph, data, groups=groups, close_loops=False)


def _coupler(out: Path, runs: Path, data_dir: Path) -> dict:
    """A held-out four-bar's coupler curve over a full crank turn: exact (the Newton
    assembly, warm-started along the turn: one branch), exact as the data assembles it
    (each crank angle reached from the rest pose,
    :func:`~robot_embed.kinematics.loops.from_rest`), and each tree model's FK of the
    crank angle alone. Returns each model's median and largest distance (mm) from the
    continuous curve, its largest from the data's, and how many of the crank angles the
    data's assembly puts on another branch (and how many it drops: they do not assemble
    from the rest pose)."""
    data = load_dataset(data_dir)
    held = [
        t
        for t, f, h in zip(data.trees, data.families, data.structure_test.tolist(), strict=True)
        if f == "four_bar" and h
    ]
    four_bar = (
        held or [t for t, f in zip(data.trees, data.families, strict=True) if f == "four_bar"]
    )[0]
    turn = torch.linspace(0, 2 * math.pi, 181, dtype=torch.float64)[:, None]
    ee = int(four_bar.end_effectors[0])
    exact = sweep(four_bar, turn)
    curve = forward_kinematics(four_bar, exact.joint_positions).position[:, ee, :2].numpy()
    from_rest = assemble(four_bar, turn)  # as the data is made (it drops what fails)
    made = from_rest.assembled.numpy()
    data_curve = forward_kinematics(four_bar, from_rest.joint_positions).position[:, ee, :2]
    data_curve = data_curve.numpy()[made]
    other_branch = int((np.linalg.norm(data_curve - curve[made], axis=1) > 1e-3).sum())
    learned: dict[str, np.ndarray] = {}
    errors: dict = {}
    compared = [(name, f"train-{name}", True) for name, _, _ in MODELS]
    for name, directory, close in [*compared, (OPEN, "train-graph", False)]:
        run = load_run(runs / directory, "cpu", close_loops=close)
        predicted = run.forward_kinematics([four_bar] * turn.shape[0], exact.joint_positions)
        learned[name] = predicted.position[:, 0, :2].double().numpy()
        distance = np.linalg.norm(learned[name] - curve, axis=1) * 1e3
        to_data = np.linalg.norm(learned[name][made] - data_curve, axis=1) * 1e3
        errors[name] = {
            "median_mm": float(np.median(distance)),
            "max_mm": float(distance.max()),
            "max_mm_data": float(to_data.max()) if to_data.size else None,
        }
    figures.plot_coupler_curve(curve, learned, four_bar.name, out / "coupler_curve.png", data_curve)
    return {
        "robot": four_bar.name,
        "other_branch": other_branch,
        "unassembled": int((~made).sum()),
        **errors,
    }


def _embeddings(out: Path, runs: Path, data_dir: Path, preset: Preset, seed: int) -> dict:
    """t-SNE of the graph run's structure embeddings: every closed chain and serial arms
    (3-7 joints, drawn as the spatial families draw them) beside them."""
    run = load_run(runs / "train-graph", "cpu")
    data = load_dataset(data_dir)
    rng = np.random.default_rng([seed, 5])
    arms = [a for n in (3, 5, 7) for a in sample_family("arm", n, SERIAL_ARMS // 3, rng)]
    robots = list(data.trees) + arms
    z = run.embed_structure(robots).numpy()
    families = np.asarray(list(data.families) + ["arm"] * len(arms))
    dof = np.asarray([int((~passive(t)).sum()) for t in robots])  # the inputs
    _, points = tsne(z, seed, max_points=len(robots))
    shown = np.zeros(len(robots), dtype=bool)
    figures.plot_structure_map(
        points, families, dof, shown, [t.name for t in robots], out / "structure_map.png",
        dof_label="inputs (actuated joints)",
    )  # fmt: skip
    centroids = {f: z[families == f].mean(0) for f in dict.fromkeys(families)}
    spread = float(np.mean([np.linalg.norm(z[families == f] - c, axis=1).mean()
                            for f, c in centroids.items()]))  # fmt: skip
    gaps = [
        float(np.linalg.norm(centroids[a] - centroids[b]))
        for a in centroids
        for b in centroids
        if a < b
    ]
    return {"within_family": spread, "between_families": float(np.mean(gaps))}


def stages(
    preset: Preset, out: Path, seed: int, workers: int
) -> list[tuple[str, Callable[[], object]]]:
    """The pipeline's stages in order."""
    data_dir, runs = out / "data", out / "runs"
    family = GenerateConfig(
        family="linkage",
        linkages=preset.linkages,
        robots_per_joint=preset.robots_per_size,
        poses_per_robot=preset.poses_per_robot,
        heldout_robot_fraction=0.2,
        seed=seed,
    )

    def train_run(name: str) -> None:
        train_planned(planned(preset, out, seed)[name], runs / name, progress=False)

    def curves() -> None:
        compared = {name: runs / f"train-{name}" for name, _, _ in MODELS}
        panels = [
            ("(a) FK position", "fk_mae_m", compared),
            ("(b) IK through FK", "ik_ee_mae_m", compared),
        ]
        figures.plot_learning_curves(panels, out / "learning_curves.png")

    return [
        ("generate closed-chain families", lambda: generate_dataset(data_dir, family, workers)),
        *((f"train-{n}", lambda n=n: train_run(f"train-{n}")) for n, _, _ in MODELS),
        ("evaluate", lambda: _evaluate(runs, data_dir)),
        ("coupler curve", lambda: _coupler(out, runs, data_dir)),
        ("embeddings and t-SNE", lambda: _embeddings(out, runs, data_dir, preset, seed)),
        ("learning curves", curves),
    ]


#: The stages whose work returns results: their key in the report and their file.
SAVED = {
    "evaluate": ("evaluation", "evaluation.json"),
    "coupler curve": ("coupler", "coupler.json"),
    "embeddings and t-SNE": ("embeddings", "embeddings.json"),
}


def extra(preset: Preset, out: Path) -> dict:
    """Nothing beyond the shared header and the stages' results."""
    return {}


def blocks(report: dict) -> list[Block]:
    """The closed-chain report: errors by model and family, the coupler curve, the map."""
    # the models in the pipeline's order (a report rebuilt from evaluation.json reads its
    # keys sorted)
    order = [*(name for name, _, _ in MODELS), OPEN]
    ev = {name: report["evaluation"][name] for name in order}
    overall = [
        [n, robots, *_columns(e[key]["overall"])]
        for key, robots in (
            ("heldout_robots", "held-out robots"),
            ("seen_robots", "seen robots, test poses"),
        )
        for n, e in ev.items()
    ]
    by_family = [
        [family, name, *_columns(held, family)]
        for family in ev["graph"]["heldout_robots"]["by_family"]["fk_position_mm"]
        for name, e in ev.items()
        for held in [e["heldout_robots"]["by_family"]]
    ]
    coupler = report["coupler"]
    curve = [
        [name, f"{e['median_mm']:.1f}", f"{e['max_mm']:.1f}", millimetres(e.get("max_mm_data"))]
        for name in order
        if isinstance(e := coupler.get(name), dict)
    ]
    # a coupler.json of a release before the data's curve has no branch count
    branches = [] if "other_branch" not in coupler else [(
        "p",
        f"From the rest pose (as the data is assembled), {coupler['other_branch']} of the "
        f"turn's 181 crank angles assemble on another branch than the sweep's and "
        f"{coupler.get('unassembled', 'n/a')} not at all.",
    )]  # fmt: skip
    emb = report["embeddings"]
    wall, data = report["wall_seconds"], report["dataset"]
    summary = (
        f"Seed {report['seed']}; {data['n_structures']:,} closed-chain robots of six families, "
        f"{data['n_poses']:,} assembled poses; every model trained on the same data, steps and "
        f"batch; {sum(wall.values()) / 60:.1f} min in all."
    )
    return [
        ("h1", f"robot-embed closed-chain report ({report['preset']} preset)"),
        ("p", summary),
        ("h2", "FK and IK of every end effector (medians)"),
        (
            "p",
            "FK: the model's EE pose from the actuated joints alone against the exact one, "
            "over every leaf of the tree (a loop's anchor on a rod or rocker is one) and over "
            "the aimed EEs alone (a four-bar's coupler point, a platform's centre, a foot). "
            "IK: the exact FK of the model's joint positions against the target pose, its "
            "passive joints assembled exactly from its inputs; loops closed: the share of "
            "those answers (after the descent) whose loops the exact Newton closes; inputs "
            "moved: the share whose inputs no assembly reaches, moved (towards the decoder's "
            "answer, or from the rest pose towards them) until the loops close. graph: "
            "tree message passing plus messages along the loops, and the passive joints "
            "closing the loops on the learned kinematics; graph, loops open: the same model "
            "with the passive joints its head's guess; tree: the spanning tree alone (loop "
            "edges ignored); mlp: the baseline.",
        ),
        ("table", ["model", "robots", *_HEADERS], overall),
        ("h3", "Held-out robots by family"),
        ("table", ["family", "model", *_HEADERS], by_family),
        ("h2", "A four-bar's coupler curve"),
        (
            "img",
            "coupler_curve.png",
            f"The coupler point of held-out {coupler['robot']} over a full crank turn: exact "
            "(Newton assembly along the turn), exact as the data assembles it (each angle "
            "from the rest pose) and learned from the crank angle.",
        ),
        *branches,
        (
            "table",
            ["model", "median (mm)", "largest (mm)", "largest from the data's (mm)"],
            curve,
        ),
        ("h2", "Structure embeddings"),
        (
            "img",
            "structure_map.png",
            "t-SNE of the graph run's structure embeddings: the closed-chain families and "
            f"{SERIAL_ARMS} serial arms (3, 5, 7 joints) beside them, by family and by inputs.",
        ),
        (
            "p",
            f"Mean distance to the family's centroid {emb['within_family']:.3f}; mean distance "
            f"between family centroids {emb['between_families']:.3f}.",
        ),
        ("img", "learning_curves.png", "Learning curves of the three runs."),
        ("h2", "Wall time per stage"),
        ("table", ["stage", "seconds"], [[k, f"{v:.1f}"] for k, v in wall.items()]),
        ("h2", "Versions"),
        ("table", ["package", "version"], [[k, v] for k, v in report["versions"].items()]),
    ]
