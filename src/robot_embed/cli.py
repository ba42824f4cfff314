"""`robot-embed`: a thin command-line layer over the Python API.

Bad input never shows a traceback: it is one line on stderr naming the problem and the
fix, and exit code 2.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import click

from robot_embed import __version__
from robot_embed.errors import InputError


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
