"""`robot-embed`: a thin command-line layer over the Python API.

Bad input never shows a traceback: it is one line on stderr naming the problem and the
fix, and exit code 2.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import click

from robot_embed import __version__
from robot_embed.errors import InputError

if TYPE_CHECKING:
    from robot_embed.models.encoders import EncoderConfig


def _parse_joints(text: str) -> tuple[int, ...]:
    """'2-4' → (2, 3, 4); '2,4' → (2, 4); '3' → (3,)."""
    try:
        if "-" in text:
            low, high = (int(v) for v in text.split("-", 1))
            values = tuple(range(low, high + 1))
        else:
            values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(
            f"--joints: expected a range like 2-4 or a list like 2,3,4 (got {text!r})"
        ) from None
    if not values or min(values) < 1:
        raise InputError(f"--joints: expected joint counts >= 1 (got {text!r})")
    return values


def _parse_range(text: str, flag: str) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in text.split(":"))
    except ValueError:
        raise InputError(
            f"{flag}: expected LOW:HIGH in metres, like 0.1:0.4 (got {text!r})"
        ) from None
    return low, high


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="robot-embed")
def cli() -> None:
    """Learn embeddings of robot kinematic structures and motions with tree GNNs.

    The pipeline: `generate` a dataset of planar arms, `pretrain` structure and pose
    encoders, `train` them on forward and inverse kinematics, `evaluate` and `visualize`
    the runs; `reproduce` runs all of it and writes a report.
    """


@cli.command()
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Dataset directory to create (or to finish, after an interrupted run).",
)
@click.option(
    "--preset",
    type=click.Choice(["quick", "paper"]),
    default="quick",
    show_default=True,
    help="quick: 200 robots per joint count x 500 poses; paper: 1000 x 10,000.",
)
@click.option(
    "--joints",
    default="2-4",
    show_default=True,
    help="Joint counts: a range (2-4) or a list (2,3,4).",
)
@click.option(
    "--robots-per-joint",
    type=int,
    default=None,
    help="Robots per joint count [default: from --preset].",
)
@click.option(
    "--poses-per-robot",
    type=int,
    default=None,
    help="Kept poses per robot [default: from --preset].",
)
@click.option(
    "--link-length",
    default="0.1:0.4",
    show_default=True,
    help="Link lengths are drawn from U(LOW, HIGH) metres.",
)
@click.option(
    "--joint-limit",
    type=float,
    default=170.0,
    show_default=True,
    help="Limit of every joint but the base (unlimited), in +/- degrees.",
)
@click.option(
    "--ik",
    type=click.Choice(["native", "pybullet"]),
    default="native",
    show_default=True,
    help="IK backend: batched Levenberg-Marquardt, or PyBullet as in the paper.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of everything random.")
@click.option(
    "--workers",
    type=int,
    default=None,
    help="Processes; the data are byte-identical for any value [default: CPU count].",
)
@click.option(
    "--test-fraction",
    type=float,
    default=0.2,
    show_default=True,
    help="Fraction of each robot's poses in the test split (the paper's 8:2).",
)
@click.option(
    "--heldout-robot-fraction",
    type=float,
    default=0.1,
    show_default=True,
    help="Fraction of robots held out of training entirely (split_structure=test).",
)
@click.option(
    "--tolerance",
    type=float,
    default=1e-6,
    show_default=True,
    help="Keep a pose only if |FK(q) - target| is within this many metres.",
)
@click.option(
    "--capsule-radius",
    type=float,
    default=0.01,
    show_default=True,
    help="Radius of the link capsules for the self-collision filter, metres.",
)
def generate(
    out: Path,
    preset: str,
    joints: str,
    robots_per_joint: int | None,
    poses_per_robot: int | None,
    link_length: str,
    joint_limit: float,
    ik: str,
    seed: int,
    workers: int | None,
    test_fraction: float,
    heldout_robot_fraction: float,
    tolerance: float,
    capsule_radius: float,
) -> None:
    """Generate planar reacher arms and their IK poses (paper §IV-A).

    Targets are uniform by area over each arm's workspace; a pose is kept only if its FK
    is within --tolerance of the target, it respects the joint limits and no two
    non-adjacent links collide. Run it again with the same flags to resume.
    """
    from tqdm import tqdm

    from robot_embed.data.generate import (
        PRESETS,
        GenerateConfig,
        check_output_dir,
        cpu_count,
        generate_dataset,
        plan_shards,
    )

    sizes = PRESETS[preset]
    config = GenerateConfig(
        joints=_parse_joints(joints),
        robots_per_joint=robots_per_joint or sizes["robots_per_joint"],
        poses_per_robot=poses_per_robot or sizes["poses_per_robot"],
        link_length=_parse_range(link_length, "--link-length"),
        joint_limit_deg=joint_limit,
        ik=ik,
        seed=seed,
        test_fraction=test_fraction,
        heldout_robot_fraction=heldout_robot_fraction,
        tolerance=tolerance,
        capsule_radius=capsule_radius,
    )
    check_output_dir(out, config)  # refuse before any progress is drawn
    with tqdm(total=len(plan_shards(config)), desc="generate", unit="shard") as bar:
        poses = 0

        def progress(shards: int, rows: int) -> None:
            nonlocal poses
            poses += rows
            bar.update(shards)
            bar.set_postfix(poses=poses)

        manifest = generate_dataset(out, config, workers or cpu_count(), progress)
    click.echo(
        f"wrote {manifest['n_poses']:,} poses of {manifest['n_structures']:,} robots to {out}"
    )


@cli.command()
@click.argument("urdf", type=click.Path(dir_okay=False, path_type=Path))
def inspect(urdf: Path) -> None:
    """Print a robot's tree (one line per joint) and its reach."""
    import torch

    from robot_embed.kinematics import TreeGroup, workspace_radii
    from robot_embed.robots import read_urdf

    tree = read_urdf(urdf)
    kind = "chain" if tree.is_chain else "tree"
    click.echo(
        f"{tree.name}: {tree.n_joints} joints, {len(tree.end_effectors)} end effector(s), {kind}"
    )
    click.echo(f"{'node':<10} {'parent':<10} {'link (m)':>9} {'limits (deg)':>18}")
    for i in range(tree.n_nodes):
        parent = "-" if i == 0 else tree.joint_name(int(tree.parents[i]))
        if tree.is_end_effector[i]:
            limits = "end effector"
        elif tree.joint_lower[i] <= -math.pi and tree.joint_upper[i] >= math.pi:
            limits = "unlimited"
        else:
            low, high = math.degrees(tree.joint_lower[i]), math.degrees(tree.joint_upper[i])
            limits = f"{low:+.1f}..{high:+.1f}"
        click.echo(
            f"{tree.joint_name(i):<10} {parent:<10} {tree.link_lengths[i]:>9.4f} {limits:>18}"
        )
    r_min, r_max = workspace_radii(TreeGroup.from_trees([tree]), torch.Generator().manual_seed(0))
    click.echo(f"reach: {float(r_min[0]):.4f} .. {float(r_max[0]):.4f} m from the base")


@cli.group()
def visualize() -> None:
    """Draw the paper's figures from a dataset or from runs."""


@visualize.command("data")
@click.option(
    "--data",
    "data_dir",
    type=click.Path(path_type=Path),
    required=True,
    help="Dataset directory made by `robot-embed generate`.",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="PNG file to write.",
)
@click.option(
    "--max-points",
    type=int,
    default=20_000,
    show_default=True,
    help="Poses drawn at most (a random subset).",
)
def visualize_data(data_dir: Path, out: Path, max_points: int) -> None:
    """The data-distribution figure: first vs second node feature, by joint count."""
    from robot_embed.data import load_dataset
    from robot_embed.evaluation.figures import plot_data_distribution

    plot_data_distribution(load_dataset(data_dir), out, max_points=max_points)
    click.echo(f"wrote {out}")


@visualize.command("curves")
@click.option(
    "--run",
    "runs",
    multiple=True,
    required=True,
    metavar="LABEL=RUN",
    help="A run to draw, with its legend label (repeat the option).",
)
@click.option(
    "--metric",
    default="loss",
    show_default=True,
    help="Metric of metrics.csv (loss, fk_mae_m, ik_angle_mae_rad, ...).",
)
@click.option("--split", type=click.Choice(["test", "train"]), default="test", show_default=True)
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True)
def visualize_curves(runs: tuple[str, ...], metric: str, split: str, out: Path) -> None:
    """Learning curves of runs on one axis (the paper's Fig. 6 panels)."""
    from robot_embed.evaluation.figures import plot_learning_curves

    labelled = {}
    for item in runs:
        label, sep, path = item.partition("=")
        if not sep or not Path(path, "metrics.csv").is_file():
            raise InputError(f"--run expects LABEL=RUN with a run directory (got {item!r})")
        labelled[label] = Path(path)
    plot_learning_curves([(metric, metric, labelled)], out, split)
    click.echo(f"wrote {out}")


@visualize.command("tsne")
@click.option(
    "--run",
    "runs",
    multiple=True,
    required=True,
    type=click.Path(path_type=Path),
    help="Run whose embeddings to map; repeat for side-by-side columns (ED vs FB, ablations).",
)
@click.option("--data", "data_dir", type=click.Path(path_type=Path), required=True)
@click.option(
    "--which",
    type=click.Choice(["structure", "pose"]),
    default="structure",
    show_default=True,
    help="Structure or pose embeddings.",
)
@click.option("--points", type=int, default=2000, show_default=True, help="Points per map.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True)
def visualize_tsne(
    runs: tuple[Path, ...], data_dir: Path, which: str, points: int, seed: int, out: Path
) -> None:
    """t-SNE (openTSNE) of embeddings, by joint count and by the first node's feature."""
    from robot_embed.batching import StructureTable
    from robot_embed.data import load_dataset
    from robot_embed.evaluation.embeddings import study
    from robot_embed.evaluation.figures import plot_tsne_grid
    from robot_embed.runs import load_run

    data = load_dataset(data_dir)
    table = StructureTable(data.trees)
    feature = "first link length (m)" if which == "structure" else "first joint angle (rad)"
    columns = []
    for run_dir in runs:
        scores, m = study(load_run(run_dir, "cpu"), data, table, which, seed, points, points)
        columns.append((run_dir.name, m.points, m.joints, m.first_feature, feature))
        shown = ", ".join(f"{k} {v:.3f}" for k, v in scores.items())
        click.echo(f"{run_dir}: {shown}")
    plot_tsne_grid(columns, out)
    click.echo(f"wrote {out}")


@visualize.command("poses")
@click.option("--run", "run_dir", type=click.Path(path_type=Path), required=True)
@click.option("--data", "data_dir", type=click.Path(path_type=Path), required=True)
@click.option("--points", type=int, default=2000, show_default=True, help="Poses mapped.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True)
def visualize_poses(run_dir: Path, data_dir: Path, points: int, seed: int, out: Path) -> None:
    """Arms sampled from both ends of the pose-embedding cluster (paper Fig. 8)."""
    from robot_embed.batching import StructureTable
    from robot_embed.data import load_dataset
    from robot_embed.evaluation.embeddings import probe_poses, study
    from robot_embed.evaluation.figures import cluster_ends, plot_sampled_poses
    from robot_embed.runs import load_run

    data = load_dataset(data_dir)
    _, m = study(
        load_run(run_dir, "cpu"), data, StructureTable(data.trees), "pose", seed, points, points
    )
    plot_sampled_poses(cluster_ends(m, data, probe_poses(data, points, seed)[0]), out)
    click.echo(f"wrote {out}")


@cli.command("reproduce")
@click.option(
    "--preset",
    type=click.Choice(["toy", "quick", "paper"]),
    default="quick",
    show_default=True,
    help="toy: a one-minute check; quick: minutes on a laptop; paper: the paper's scale.",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Directory for data, runs, figures and the report (resumed if it exists).",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--workers", type=int, default=2, show_default=True, help="Processes for data generation."
)
def reproduce_command(preset: str, out: Path, seed: int, workers: int) -> None:
    """Run every experiment of the paper and write DIR/report.{md,html,json}."""
    from robot_embed.reproduce import reproduce

    report = reproduce(preset, out, seed, workers)
    minutes = sum(report["wall_seconds"].values()) / 60
    click.echo(f"wrote {out / 'report.md'} and {out / 'report.html'} ({minutes:.1f} min in all)")


def _options(*decorators: Callable) -> Callable:
    """Apply a shared list of click options (one definition for several commands)."""

    def apply(function: Callable) -> Callable:
        for decorator in reversed(decorators):
            function = decorator(function)
        return function

    return apply


_RUN_OPTIONS = _options(
    click.option(
        "--data",
        "data_dir",
        type=click.Path(path_type=Path),
        required=True,
        help="Dataset directory made by `robot-embed generate`.",
    ),
    click.option(
        "--out",
        type=click.Path(file_okay=False, path_type=Path),
        required=True,
        help="Run directory to create (config, checkpoint, logs).",
    ),
    click.option(
        "--encoder",
        type=click.Choice(["tree", "mlp"]),
        default="tree",
        show_default=True,
        help="Tree message passing, or the paper's MLP baseline.",
    ),
    click.option(
        "--embedding-dim",
        type=int,
        default=8,
        show_default=True,
        help="Size of the embeddings (paper: 8).",
    ),
    click.option(
        "--hidden-dim",
        type=int,
        default=8,
        show_default=True,
        help="Width of every hidden layer (paper: 8).",
    ),
    click.option(
        "--rounds",
        type=int,
        default=2,
        show_default=True,
        help="Down-up round trips of message passing (paper: 2).",
    ),
    click.option(
        "--schedule",
        type=click.Choice(["down-up", "down"]),
        default="down-up",
        show_default=True,
        help="down-up x rounds, or one downward pass only.",
    ),
    click.option(
        "--aggregation",
        type=click.Choice(["sum", "mean", "max", "gru"]),
        default="mean",
        show_default=True,
        help="How a parent reduces its children.",
    ),
    click.option(
        "--update",
        type=click.Choice(["mlp", "gru"]),
        default="mlp",
        show_default=True,
        help="Node update U: residual MLP or GRU cell.",
    ),
    click.option(
        "--readout",
        type=click.Choice(["root", "mean"]),
        default="root",
        show_default=True,
        help="Embedding from the root state or the mean of nodes.",
    ),
    click.option(
        "--raw-angles",
        is_flag=True,
        help="Pose features are raw angles instead of [sin, cos] (the paper's form).",
    ),
    click.option(
        "--lr",
        type=float,
        default=1e-4,
        show_default=True,
        help="Adam learning rate (paper: 1e-4).",
    ),
    click.option(
        "--lr-schedule",
        type=click.Choice(["constant", "cosine"]),
        default="constant",
        show_default=True,
        help="Constant (the paper) or cosine decay to 0 over the run.",
    ),
    click.option(
        "--batch-size",
        type=int,
        default=4096,
        show_default=True,
        help="Samples per step (all ranks together under torchrun).",
    ),
    click.option(
        "--epochs",
        type=int,
        default=10,
        show_default=True,
        help="Passes over the training samples (ignored with --steps).",
    ),
    click.option("--steps", type=int, default=None, help="Train for this many steps instead."),
    click.option(
        "--seed", type=int, default=0, show_default=True, help="Seed of everything random."
    ),
    click.option(
        "--eval-samples",
        type=int,
        default=20_000,
        show_default=True,
        help="Test samples scored at the end of each epoch.",
    ),
    click.option(
        "--checkpoint-every",
        type=int,
        default=500,
        show_default=True,
        help="Steps between checkpoints (also at each epoch's end).",
    ),
    click.option("--resume", is_flag=True, help="Continue the run in --out from its checkpoint."),
    click.option(
        "--compile",
        "compile_steps",
        is_flag=True,
        help="Fuse the training steps with torch.compile: about 1.4x the samples/s after "
        "a warm-up of about 40 s (2 CPU cores); needs a C++ compiler (CPU) or Triton (CUDA).",
    ),
)


def _encoder_config(kind: str, target: str, data_dir: Path, options: dict) -> EncoderConfig:
    from robot_embed.data.dataset import read_manifest
    from robot_embed.models.encoders import EncoderConfig

    joints = read_manifest(data_dir).get("config", {}).get("joints", [4])
    return EncoderConfig(
        kind=kind,
        target=target,
        embedding_dim=options["embedding_dim"],
        hidden_dim=options["hidden_dim"],
        rounds=options["rounds"],
        schedule=options["schedule"],
        aggregation=options["aggregation"],
        update=options["update"],
        readout=options["readout"],
        max_nodes=max(joints) + 1,
    )


def _training_fields(options: dict) -> dict:
    keys = (
        "lr",
        "lr_schedule",
        "batch_size",
        "epochs",
        "steps",
        "seed",
        "eval_samples",
        "checkpoint_every",
    )
    return {key: options[key] for key in keys}


def _report(metrics: dict) -> None:
    shown = ", ".join(f"{k}={v:.4g}" for k, v in metrics.items())
    click.echo(f"final test metrics: {shown}")


@cli.command()
@_RUN_OPTIONS
@click.option(
    "--target",
    type=click.Choice(["structure", "pose"]),
    required=True,
    help="Pretrain the structure encoder or the pose encoder.",
)
@click.option(
    "--task",
    type=click.Choice(["ed", "fb"]),
    default="ed",
    show_default=True,
    help="Encoder-decoder reconstruction, or fill-in-the-blank.",
)
def pretrain(
    data_dir: Path,
    out: Path,
    encoder: str,
    target: str,
    task: str,
    raw_angles: bool,
    resume: bool,
    compile_steps: bool,
    **options: object,
) -> None:
    """Pretrain one encoder by reconstruction (paper §III-B): ED or FB."""
    from robot_embed.training import RunConfig, train

    feature = "structure" if target == "structure" else ("pose_raw" if raw_angles else "pose")
    config_encoder = _encoder_config(encoder, feature, data_dir, options)
    config = RunConfig(
        stage="pretrain",
        data=str(data_dir),
        structure=config_encoder if target == "structure" else None,
        pose=None if target == "structure" else config_encoder,
        task=task,
        **_training_fields(options),
    )
    _report(train(config, out, resume=resume, compile=compile_steps))


@cli.command("train")
@_RUN_OPTIONS
@click.option(
    "--structure-encoder",
    type=click.Path(path_type=Path),
    default=None,
    help="Start the structure encoder from this pretraining run (its architecture).",
)
@click.option(
    "--pose-encoder",
    type=click.Path(path_type=Path),
    default=None,
    help="Start the pose encoder (and, from ED, the pose decoder) from this run.",
)
@click.option("--freeze-encoders", is_flag=True, help="Keep both encoders fixed.")
@click.option("--w-fk", type=float, default=5.0, show_default=True, help="Weight of the FK loss.")
@click.option("--w-ik", type=float, default=0.5, show_default=True, help="Weight of the IK loss.")
@click.option(
    "--loss-weights",
    type=click.Choice(["paper", "initial"]),
    default="paper",
    show_default=True,
    help="--w-fk/--w-ik as given, or 1 / each initial loss.",
)
@click.option(
    "--ik-loss",
    type=click.Choice(["angles", "ee", "both"]),
    default="angles",
    show_default=True,
    help="IK loss on the angles (paper), on the EE via FK, or both.",
)
def train_command(
    data_dir: Path,
    out: Path,
    encoder: str,
    raw_angles: bool,
    resume: bool,
    compile_steps: bool,
    structure_encoder: Path | None,
    pose_encoder: Path | None,
    freeze_encoders: bool,
    w_fk: float,
    w_ik: float,
    loss_weights: str,
    ik_loss: str,
    **options: object,
) -> None:
    """Multi-task training of FK and IK on structure and pose embeddings (paper §III-C)."""
    from robot_embed.training import RunConfig, read_run_config, train

    def encoder_for(which: str, run: Path | None) -> EncoderConfig:
        if run is not None:
            pre = read_run_config(run)
            found = pre.encoder.target if pre.stage == "pretrain" else "training"
            if (found == "structure") != (which == "structure") or pre.stage != "pretrain":
                raise InputError(
                    f"--{which}-encoder: {run} is a {found} run; pass a "
                    f"`robot-embed pretrain --target {which}` run"
                )
            return pre.encoder
        target = which if which == "structure" else ("pose_raw" if raw_angles else "pose")
        return _encoder_config(encoder, target, data_dir, options)

    config = RunConfig(
        stage="train",
        data=str(data_dir),
        structure=encoder_for("structure", structure_encoder),
        pose=encoder_for("pose", pose_encoder),
        structure_encoder_run=None if structure_encoder is None else str(structure_encoder),
        pose_encoder_run=None if pose_encoder is None else str(pose_encoder),
        freeze_encoders=freeze_encoders,
        loss_weights=loss_weights,
        w_fk=w_fk,
        w_ik=w_ik,
        ik_loss=ik_loss,
        **_training_fields(options),
    )
    _report(train(config, out, resume=resume, compile=compile_steps))


@cli.command()
@click.option(
    "--run",
    "run_dir",
    type=click.Path(path_type=Path),
    required=True,
    help="Run directory made by `pretrain` or `train`.",
)
@click.option(
    "--data",
    "data_dir",
    type=click.Path(path_type=Path),
    required=True,
    help="Dataset to score it on.",
)
@click.option(
    "--split",
    type=click.Choice(["test", "train", "all"]),
    default="test",
    show_default=True,
    help="Which poses (the 8:2 split).",
)
@click.option(
    "--structures",
    type=click.Choice(["train", "test", "all"]),
    default="train",
    show_default=True,
    help="Robots seen in training, held-out robots, or all (for a dataset of new robots).",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Metrics file [default: RUN/metrics.json].",
)
def evaluate(run_dir: Path, data_dir: Path, split: str, structures: str, out: Path | None) -> None:
    """Score a run: FK/IK errors in mm (overall and per joint count) or reconstruction MAE."""
    from robot_embed.evaluation.metrics import evaluate_run

    metrics = evaluate_run(run_dir, data_dir, split, structures, out)
    if "fk_ee_error_mm" in metrics:
        fk, ik = metrics["fk_ee_error_mm"]["overall"], metrics["ik_ee_error_mm"]["overall"]
        click.echo(
            f"FK EE error: median {fk['median']:.2f} mm, p90 {fk['p90']:.2f} mm; "
            f"IK EE error: median {ik['median']:.2f} mm, p90 {ik['p90']:.2f} mm "
            f"({metrics['n_samples']:,} poses)"
        )
    else:
        shown = ", ".join(f"{k} {v:.4g}" for k, v in metrics["reconstruction_mae"].items())
        click.echo(f"reconstruction MAE: {shown} ({metrics['n_samples']:,} samples)")
    click.echo(f"wrote {out or run_dir / 'metrics.json'}")


def main(argv: list[str] | None = None) -> None:
    """Console entry point: errors become one line on stderr and exit code 2."""
    try:
        code = cli.main(args=argv, prog_name="robot-embed", standalone_mode=False)
    except click.exceptions.NoArgsIsHelpError as error:
        click.echo(error.ctx.get_help() if error.ctx else str(error))
        sys.exit(0)
    except click.UsageError as error:
        where = error.ctx.command_path if error.ctx else "robot-embed"
        click.echo(f"robot-embed: error: {error.format_message()} (see `{where} --help`)", err=True)
        sys.exit(2)
    except InputError as error:
        click.echo(f"robot-embed: error: {error}", err=True)
        sys.exit(2)
    except (click.Abort, KeyboardInterrupt):
        click.echo("robot-embed: interrupted; run the same command again to resume", err=True)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)
