"""`robot-embed`: a thin command-line layer over the Python API.

Options are built from the config dataclasses of :mod:`robot_embed.configs` (their
defaults, choices, bounds and help), so the CLI and the API accept the same values.
Bad input never shows a traceback: it is one line on stderr naming the problem and the
fix, and exit code 2. Ctrl-C and SIGTERM print the command that resumes the work.
"""

from __future__ import annotations

import json
import logging
import math
import shlex
import signal
import sys
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import click

from robot_embed import __version__
from robot_embed.configs import (
    PRESETS,
    SPATIAL_PRESETS,
    DesignConfig,
    EncoderConfig,
    GenerateConfig,
    IKConfig,
    RunConfig,
    field_spec,
    flag_name,
    with_preset,
)
from robot_embed.errors import InputError
from robot_embed.robots.tree import printable

if TYPE_CHECKING:
    from robot_embed.robots.tree import KinematicTree


# ---------------------------------------------------------------------- options from configs
def _option(cls: type, name: str, flag: str | None = None, **overrides: Any) -> Callable:
    """A click option for field ``name`` of config class ``cls``: its type, default,
    choices and help come from the field's :class:`~robot_embed.configs.Spec`."""
    spec, default = field_spec(cls, name)
    annotation = str(next(f.type for f in fields(cls) if f.name == name))
    flag = flag or flag_name(name)
    kwargs: dict[str, Any] = {"help": spec.help, "default": default, "show_default": True}
    if annotation.startswith("bool"):
        return click.option(flag, name, is_flag=True, help=spec.help)
    if annotation.startswith("tuple[str"):
        kwargs.update(multiple=True, default=(), show_default=False, metavar="VALUE")
    elif spec.choices is not None:
        kwargs["type"] = click.Choice(spec.choices)
    elif spec.parse is not None:

        def parse(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
            if value is None:
                return None
            try:
                return spec.parse(value)  # type: ignore[misc]
            except InputError as error:
                raise InputError(f"{flag}: {error}") from None

        kwargs.update(type=str, callback=parse, default=None, show_default=False)
    elif annotation.startswith("int"):
        kwargs["type"] = int
    elif annotation.startswith("float"):
        kwargs["type"] = float
    if kwargs.get("default") is None:
        kwargs["show_default"] = False
    kwargs.update(overrides)
    return click.option(flag, name, **kwargs)


def _options(*decorators: Callable) -> Callable:
    """Apply a list of click options (one definition for several commands)."""

    def apply(function: Callable) -> Callable:
        for decorator in reversed(decorators):
            function = decorator(function)
        return function

    return apply


def _out_folder(help: str) -> Callable:
    """The ``--out DIR`` option of a command that writes a folder."""
    return click.option(
        "--out", type=click.Path(file_okay=False, path_type=Path), required=True, help=help
    )


def _targets_file(required: bool, help: str) -> Callable:
    """The ``--targets FILE`` option: EE targets as a CSV or Parquet file."""
    return click.option(
        "--targets",
        "targets_file",
        type=click.Path(dir_okay=False, path_type=Path),
        default=None,
        required=required,
        help=help,
    )


def _pick(options: dict, cls: type, *names: str) -> dict:
    """The entries of ``options`` that are fields of ``cls`` (all of them, or ``names``)."""
    wanted = names or tuple(f.name for f in fields(cls))
    return {k: options[k] for k in wanted if k in options}


# ---------------------------------------------------------------------- the group
@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="robot-embed")
def cli() -> None:
    """Learn embeddings of robot kinematic structures and motions with tree GNNs.

    The pipeline: `generate` a dataset (planar arms, spatial arms, hands, legged robots,
    or your own URDFs), `pretrain` structure and pose encoders, `train` them on forward and
    inverse kinematics, `evaluate` and `visualize` the runs; `reproduce` runs all of it and
    writes a report. `inspect` prints a URDF's kinematic tree.
    """


_GENERATE_FIELDS = (
    "family",
    "joints",
    "chains",
    "link_length",
    "joint_limit_deg",
    "poses",
    "ik",
    "seed",
    "test_fraction",
    "heldout_robot_fraction",
    "tolerance",
    "capsule_radius",
    "urdf",
    "ee",
)


@cli.command()
@_out_folder(
    "Dataset directory to create, or to finish or repair (alone, it reuses the "
    "dataset's own settings)."
)
@click.option(
    "--preset",
    type=click.Choice(tuple(PRESETS)),
    default="quick",
    show_default=True,
    help="Sizes: "
    + "; ".join(f"{p.name} {p.robots_per_joint} x {p.poses_per_robot:,}" for p in PRESETS.values())
    + " (robots per size x poses per robot).",
)
@_options(
    _option(
        GenerateConfig,
        "family",
        default=None,
        show_default=False,
        help="Robot family [default: reacher, the paper's; urdf with --urdf].",
    ),
    _option(GenerateConfig, "joints"),
    _option(GenerateConfig, "chains"),
    _option(
        GenerateConfig,
        "robots_per_joint",
        default=None,
        help="Robots per joint count "
        "(per chain count for hand and legged) [default: from --preset].",
    ),
    _option(
        GenerateConfig,
        "poses_per_robot",
        default=None,
        help="Kept poses per robot [default: from --preset].",
    ),
    _option(GenerateConfig, "link_length"),
    _option(GenerateConfig, "joint_limit_deg", "--joint-limit", default=None),
    _option(GenerateConfig, "poses", default=None),
    _option(GenerateConfig, "ik"),
    _option(GenerateConfig, "seed"),
    _option(GenerateConfig, "test_fraction"),
    _option(GenerateConfig, "heldout_robot_fraction"),
    _option(GenerateConfig, "tolerance"),
    _option(GenerateConfig, "capsule_radius"),
    _option(GenerateConfig, "urdf", type=click.Path(dir_okay=False), metavar="FILE"),
    _option(GenerateConfig, "ee", metavar="LINK"),
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Processes; the data are byte-identical for any value [default: CPU count].",
)
@click.pass_context
def generate(ctx: click.Context, out: Path, preset: str, workers: int | None, **given: Any) -> None:
    """Generate robots and their poses (the paper's §IV-A, and spatial families).

    Poses come from IK on targets spread over each robot's workspace (the paper's way,
    the reacher default) or uniformly from joint space (the spatial default). A pose is
    kept only if its FK is within --tolerance of the target, it respects the joint limits
    and no two non-adjacent links collide. Run it again to resume; `--out DIR` alone
    finishes or repairs a dataset with its own settings.
    """
    from tqdm import tqdm

    from robot_embed.data.generate import (
        check_bounded,
        check_output_dir,
        cpu_count,
        generate_dataset,
        plan_shards,
        stored_config,
    )

    explicit = [
        name
        for name in (*_GENERATE_FIELDS, "preset", "robots_per_joint", "poses_per_robot")
        if ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT
    ]
    if not explicit and (out / "manifest.json").exists():
        config = stored_config(out)
        click.echo(f"{out}: finishing the dataset with its own settings")
    else:
        sized = ("robots_per_joint", "poses_per_robot")
        values = {k: v for k, v in given.items() if k in (*_GENERATE_FIELDS, *sized)}
        values = {
            k: tuple(v) if isinstance(v, tuple) else v
            for k, v in values.items()
            if v not in (None, ())
        }
        config = GenerateConfig(**with_preset(values, preset))
    check_output_dir(out, config)
    check_bounded(config)
    bar: tqdm | None = None  # drawn once the work starts: a refusal is one line alone
    poses = 0

    def progress(shards: int, rows: int) -> None:
        nonlocal bar, poses
        if bar is None:
            # disable=None: drawn on a terminal only, so a log holds one line per error
            bar = tqdm(total=len(plan_shards(config)), desc="generate", unit="shard", disable=None)
        poses += rows
        bar.update(shards)
        bar.set_postfix(poses=poses)

    try:
        manifest = generate_dataset(out, config, workers or cpu_count(), progress)
    finally:
        if bar is not None:
            bar.close()
    click.echo(
        f"wrote {manifest['n_poses']:,} poses of {manifest['n_structures']:,} robots to {out}"
    )


def _echo_json(record: dict) -> None:
    """One line of standard JSON: a value that is not finite (an overflowed residual) is
    ``null``, never ``Infinity`` or ``NaN``."""

    def finite(value: Any) -> Any:
        if isinstance(value, float):
            return value if math.isfinite(value) else None
        if isinstance(value, dict):
            return {k: finite(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [finite(v) for v in value]
        return value

    click.echo(json.dumps(finite(record), allow_nan=False))


def _read_robot(urdf: Path, ee: tuple[str, ...]) -> KinematicTree:
    from robot_embed.robots import read_urdf

    return read_urdf(urdf, ee)


@cli.command()
@click.argument("urdf", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--ee",
    multiple=True,
    metavar="LINK",
    help="End-effector link (repeatable) [default: the leaf links after merging fixed joints].",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead.")
def inspect(urdf: Path, ee: tuple[str, ...], as_json: bool) -> None:
    """Print a robot's kinematic tree: joints, end effectors, DOF and reach.

    Fixed joints are merged; each movable joint is listed with its type, the joint above
    it, its axis and its limits (degrees for revolute joints, metres for prismatic ones).
    """
    from robot_embed.robots.tree import describe

    summary = describe(_read_robot(urdf, ee))
    if as_json:
        _echo_json(summary)
        return
    name = printable(summary["name"])
    click.echo(
        f"{name}: {summary['dof']} DOF, {len(summary['end_effectors'])} end effector(s), "
        f"{summary['shape']}{', planar' if summary['planar'] else ''}"
    )
    click.echo(f"{'joint':<28} {'type':<10} {'parent':<28} {'axis':<21} {'limits':>22}")
    rows = [(j, "") for j in summary["joints"]] + [
        (j, f" = {j['multiplier']:g} x {printable(j['follows'])} {j['offset']:+g}")
        for j in summary["mimic_joints"]
    ]
    for joint, mimic in rows:
        axis = " ".join(f"{v:+.3f}" for v in joint["axis"])
        scale, unit = (1.0, "m") if joint["type"] == "prismatic" else (180 / math.pi, "deg")
        if joint["lower"] is None and joint["upper"] is None:
            limits = "unlimited"
        else:
            low = "-inf" if joint["lower"] is None else f"{joint['lower'] * scale:+.1f}"
            high = "inf" if joint["upper"] is None else f"{joint['upper'] * scale:+.1f}"
            limits = f"{low}..{high} {unit}"
        parent = printable(joint["parent"]) if joint["parent"] is not None else "-"
        click.echo(
            f"{printable(joint['name']):<28} {joint['type']:<10} {parent:<28} {axis:<21} "
            f"{limits:>22}{mimic}"
        )
    click.echo("end effectors: " + ", ".join(printable(e) for e in summary["end_effectors"]))
    reach = summary["reach_m"]
    shown = "unbounded (a prismatic joint without limits)" if reach is None else f"{reach:.4f} m"
    click.echo(f"reach: {shown} (longest root-to-EE path)")


# ---------------------------------------------------------------------- embed and ik
class _Numbers(click.Option):
    """An option followed by several numbers (``--target x y z [qw qx qy qz]``): it takes
    the tokens up to the next option."""

    def add_to_parser(self, parser: Any, ctx: click.Context) -> None:
        super().add_to_parser(parser, ctx)
        for name in self.opts:
            option = parser._long_opt.get(name) or parser._short_opt.get(name)
            if option is None:
                continue
            process = option.process

            def greedy(value: str, state: Any, process: Callable = process) -> None:
                values = [value]
                while state.rargs and not state.rargs[0].startswith("--"):
                    values.append(state.rargs.pop(0))
                process(" ".join(values), state)

            option.process = greedy


def _loaded(run: Path | None) -> Any:
    from robot_embed.pretrained import default_run
    from robot_embed.runs import load_run

    return load_run(run or default_run(), "cpu")


@cli.command("ik")
@click.argument("urdf", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--target",
    "targets",
    cls=_Numbers,
    multiple=True,
    metavar="X Y Z [QW QX QY QZ]",
    help="One EE's target, in the order of `inspect --json`'s end_effectors (repeat per EE): "
    "a position in metres, optionally an orientation as a unit quaternion.",
)
@_targets_file(
    False,
    "Many targets: a CSV or Parquet file with columns ee0_x ee0_y ee0_z "
    "[ee0_qw ee0_qx ee0_qy ee0_qz] and so on for each EE.",
)
@click.option("--ee", multiple=True, metavar="LINK", help="End-effector link (repeatable).")
@click.option(
    "--run",
    "run_dir",
    type=click.Path(path_type=Path),
    default=None,
    help="A spatial `train` run [default: the shipped one].",
)
@_option(IKConfig, "init")
@_option(IKConfig, "restarts")
@_option(IKConfig, "descent_steps")
@click.option("--json", "as_json", is_flag=True, help="One JSON object per target, one per line.")
def ik_command(
    urdf: Path,
    targets: tuple[str, ...],
    targets_file: Path | None,
    ee: tuple[str, ...],
    run_dir: Path | None,
    init: str,
    restarts: int,
    descent_steps: int,
    as_json: bool,
) -> None:
    """Solve IK for a robot's URDF: the exact LM solver, from random starts or seeded by
    the learned IK (--init model), refines every answer to 1e-6 m (and 1e-6 rad where an
    orientation is given)."""
    from robot_embed.kinematics.ik_setup import IKSettings
    from robot_embed.kinematics.targets import parse_target, read_targets, target_tensors

    config = IKConfig(init=init, restarts=restarts, descent_steps=descent_steps)
    robot = _read_robot(urdf, ee)
    count = len(robot.end_effectors)
    if bool(targets) == (targets_file is not None):
        raise InputError("pass one --target per end effector, or --targets FILE")
    rows = (
        read_targets(targets_file, count) if targets_file else [[parse_target(t) for t in targets]]
    )
    for row in rows:
        if len(row) != count:
            links = ", ".join(printable(link) for link in robot.ee_links)
            raise InputError(
                f"{count} end effectors ({links}) need {count} targets, got {len(row)}; "
                "or pick the end effectors to solve for with --ee LINK"
            )
    position, rotation = target_tensors(rows)
    run = _loaded(run_dir)
    settings = IKSettings(restarts=config.restarts)
    result = run.solve(
        [robot] * len(rows), position, rotation, True, settings, config.descent_steps, config.init
    )
    names = robot.dof_names
    for k in range(len(rows)):
        values = dict(
            zip(names, (float(v) for v in result.joint_positions[k, : len(names)]), strict=True)
        )
        solved = bool(result.residual[k] <= 1e-6 and result.angle_residual[k] <= 1e-6)
        if as_json:
            record = {
                "joint_positions": values,
                "residual_m": float(result.residual[k]),
                "angle_residual_rad": float(result.angle_residual[k]),
                "solved": solved,
            }
            _echo_json(record)
        else:
            shown = " ".join(f"{printable(n)}={v:+.6f}" for n, v in values.items())
            state = "solved" if solved else "not solved"
            click.echo(f"{state} (residual {float(result.residual[k]):.2e} m): {shown}")


@cli.command("embed")
@click.argument("urdfs", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Parquet or CSV file of the embeddings (columns robot, embedding).",
)
@click.option(
    "--run",
    "run_dir",
    type=click.Path(path_type=Path),
    default=None,
    help="A spatial run [default: the shipped one].",
)
@click.option("--ee", multiple=True, metavar="LINK", help="End-effector link (repeatable).")
def embed_command(
    urdfs: tuple[Path, ...], out: Path | None, run_dir: Path | None, ee: tuple[str, ...]
) -> None:
    """Structure embeddings of robots, and each robot's nearest training and real robots."""
    from robot_embed.pretrained import REFERENCES, References

    if out is not None and out.suffix not in (".parquet", ".csv"):
        raise InputError(f"--out: expected a .parquet or .csv file (got {out.name})")
    robots = [_read_robot(path, ee) for path in urdfs]
    run = _loaded(run_dir)
    z = run.embed_structure(robots).numpy()
    names = [str(path) for path in urdfs]
    if out is not None:
        _write_embeddings(out, names, z)
        click.echo(f"wrote {out}")
    references_path = run.path / REFERENCES
    references = References.read(references_path) if references_path.is_file() else None
    for name, robot, row in zip(names, robots, z, strict=True):
        line = f"{printable(name)} ({printable(robot.name)}, {robot.n_joints} DOF)"
        if references is not None:
            for source, label in (
                ("train", "nearest training robots"),
                ("real", "nearest real robots"),
            ):
                near = references.nearest(row, source)
                if near:
                    line += f"; {label}: " + ", ".join(f"{printable(n)} ({d:.3f})" for n, d in near)
        click.echo(line)


@cli.command("design")
@_targets_file(
    True,
    "The task: a CSV or Parquet file of EE targets, columns ee0_x ee0_y ee0_z (metres, "
    "base frame) and optionally ee0_qw ee0_qx ee0_qy ee0_qz (a unit quaternion).",
)
@_out_folder("New folder for best.urdf, designs.parquet and report.md/html with figures.")
@_options(*(_option(DesignConfig, f.name) for f in fields(DesignConfig)))
@click.option("--json", "as_json", is_flag=True, help="Print a one-object summary as well.")
def design_command(targets_file: Path, out: Path, as_json: bool, **options: Any) -> None:
    """Search for the serial arm that reaches a task's targets, judged by exact IK.

    Every candidate design is scored on every target by the exact LM IK (joint limits
    respected, random restarts); one exact evaluation is one design scored on all targets,
    and --budget of them are spent. The objective: the reached fraction, then the smaller
    arm (total link length). The best design is written as a URDF.
    """
    from tqdm import tqdm

    from robot_embed.design.report import check_out, write_outputs
    from robot_embed.design.search import Task, search
    from robot_embed.kinematics.targets import read_targets, target_tensors

    config = DesignConfig(**{k: v for k, v in options.items() if v is not None})
    check_out(out)
    position, rotation = target_tensors(read_targets(targets_file, 1))
    task = Task(position[:, 0], None if rotation is None else rotation[:, 0])
    task.check_reach(config)
    with tqdm(total=config.budget, desc="design", unit="design", disable=None) as bar:
        result = search(task, config, progress=lambda done: bar.update(done - bar.n))
    write_outputs(result, task, config, out)
    best = result.best_record
    summary = {
        "method": config.method,
        "reached_fraction": best.reached,
        "size_m": best.size,
        "dof": best.design.dof,
        "evaluations": len(result.history),
        "seconds": result.history[-1].seconds,
        "best_urdf": str(out / "best.urdf"),
    }
    if as_json:
        _echo_json(summary)
    else:
        click.echo(
            f"best design: {100 * best.reached:.1f}% of {len(position)} targets reached, "
            f"{best.design.dof} joints, size {best.size:.3f} m ({len(result.history)} exact "
            f"evaluations, {summary['seconds']:.1f} s); wrote {out}"
        )


def _write_embeddings(out: Path, names: list[str], z: Any) -> None:
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    from robot_embed.io import atomic_write

    if out.suffix == ".csv":  # one cell per robot: the numbers separated by spaces
        table = pa.table(
            {"robot": names, "embedding": [" ".join(f"{v:.8g}" for v in row) for row in z]}
        )
        atomic_write(out, lambda tmp: pacsv.write_csv(table, tmp))
    else:
        table = pa.table({"robot": names, "embedding": [row.tolist() for row in z]})
        atomic_write(out, lambda tmp: pq.write_table(table, tmp))


# ---------------------------------------------------------------------- visualize
@cli.group()
def visualize() -> None:
    """Draw the paper's figures from a dataset or from runs."""


_OUT_PNG = click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="PNG file to write.",
)
_DATA = click.option(
    "--data",
    "data_dir",
    type=click.Path(path_type=Path),
    required=True,
    help="Dataset directory made by `robot-embed generate`.",
)


@visualize.command("data")
@_DATA
@_OUT_PNG
@click.option(
    "--max-points",
    type=click.IntRange(min=1),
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
@_OUT_PNG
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
@_DATA
@click.option(
    "--which",
    type=click.Choice(["structure", "pose"]),
    default="structure",
    show_default=True,
    help="Structure or pose embeddings.",
)
@click.option(
    "--points", type=click.IntRange(min=4), default=2000, show_default=True, help="Points per map."
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@_OUT_PNG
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
@_DATA
@click.option(
    "--points", type=click.IntRange(min=4), default=2000, show_default=True, help="Poses mapped."
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@_OUT_PNG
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
    type=click.Choice((*PRESETS, *SPATIAL_PRESETS)),
    default="quick",
    show_default=True,
    help="toy: a one-minute check; quick: minutes on a laptop; paper: the paper's scale; "
    "spatial: arms, hands and legged robots judged on the real robots of pybullet_data "
    "(spatial-toy: its two-minute check; spatial-long: its tree model trained 4x longer, "
    "the run that ships in the package).",
)
@_out_folder("Directory for data, runs, figures and the report (resumed if it exists).")
@click.option("--seed", type=click.IntRange(min=0, max=2**31 - 1), default=0, show_default=True)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=2,
    show_default=True,
    help="Processes for data generation.",
)
def reproduce_command(preset: str, out: Path, seed: int, workers: int) -> None:
    """Run every experiment of the paper and write DIR/report.{md,html,json}."""
    from robot_embed.reproduce import reproduce
    from robot_embed.reproduce_spatial import reproduce_spatial

    run = reproduce_spatial if preset in SPATIAL_PRESETS else reproduce
    report = run(preset, out, seed, workers)
    minutes = sum(report["wall_seconds"].values()) / 60
    click.echo(f"wrote {out / 'report.md'} and {out / 'report.html'} ({minutes:.1f} min in all)")


# ---------------------------------------------------------------------- training
_ENCODER_FIELDS = (
    "kind",
    "embedding_dim",
    "hidden_dim",
    "rounds",
    "schedule",
    "aggregation",
    "update",
    "readout",
)
_TRAINING_FIELDS = (
    "lr",
    "lr_schedule",
    "batch_size",
    "epochs",
    "steps",
    "seed",
    "eval_samples",
    "checkpoint_every",
)

_RUN_OPTIONS = _options(
    _DATA,
    _out_folder("Run directory to create (config, checkpoint, logs)."),
    _option(EncoderConfig, "kind", "--encoder"),
    *(_option(EncoderConfig, name) for name in _ENCODER_FIELDS[1:]),
    _option(
        EncoderConfig,
        "features",
        default=None,
        help="Node features: the paper's planar ones, or spatial ones (joint type, axis, "
        "offset, rotation, limits) [default: spatial for spatial datasets].",
    ),
    click.option(
        "--raw-angles",
        is_flag=True,
        help="Pose features are raw angles instead of [sin, cos] (the paper's form).",
    ),
    *(_option(RunConfig, name) for name in _TRAINING_FIELDS),
    click.option("--resume", is_flag=True, help="Continue the run in --out from its checkpoint."),
    click.option(
        "--compile",
        "compile_steps",
        is_flag=True,
        help="Run the training steps through torch.compile (needs a C++ compiler on the "
        "CPU, Triton on CUDA). On 2 CPU cores eager is faster (0.8x at batch 4096, "
        "benchmarks/bench_train.py): the tree passes are already fused by hand.",
    ),
)


def _encoder_config(target: str, data_dir: Path, options: dict) -> EncoderConfig:
    from robot_embed.data.schema import read_manifest

    manifest = read_manifest(data_dir)
    features = options.get("features") or (
        "spatial" if manifest["layout"] == "spatial" else "paper"
    )
    return EncoderConfig(
        target=target,
        max_nodes=int(manifest.get("max_nodes", 1)),
        features=features,
        **_pick(options, EncoderConfig, *_ENCODER_FIELDS),
    )


def _given(names: tuple[str, ...]) -> list[str]:
    """The flags among the parameters ``names`` that the command line set explicitly."""
    ctx = click.get_current_context()
    return [
        param.opts[0]
        for param in ctx.command.params
        if param.name in names
        and ctx.get_parameter_source(param.name) == click.core.ParameterSource.COMMANDLINE
    ]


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
@_option(RunConfig, "task")
def pretrain(
    data_dir: Path,
    out: Path,
    target: str,
    raw_angles: bool,
    resume: bool,
    compile_steps: bool,
    **options: Any,
) -> None:
    """Pretrain one encoder by reconstruction (paper §III-B): ED or FB."""
    from robot_embed.training import train

    feature = "structure" if target == "structure" else ("pose_raw" if raw_angles else "pose")
    encoder = _encoder_config(feature, data_dir, options)
    config = RunConfig(
        stage="pretrain",
        data=str(data_dir),
        structure=encoder if target == "structure" else None,
        pose=None if target == "structure" else encoder,
        task=options["task"],
        **_pick(options, RunConfig, *_TRAINING_FIELDS),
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
@click.option(
    "--init",
    "init_run",
    type=click.Path(path_type=Path),
    default=None,
    help="Fine-tune: start every weight (and take the architecture) from this trained run.",
)
@_option(RunConfig, "freeze_encoders")
@_option(RunConfig, "w_fk")
@_option(RunConfig, "w_ik")
@_option(RunConfig, "loss_weights")
@_option(RunConfig, "ik_loss")
@_option(RunConfig, "ik_hypotheses")
def train_command(
    data_dir: Path,
    out: Path,
    raw_angles: bool,
    resume: bool,
    compile_steps: bool,
    structure_encoder: Path | None,
    pose_encoder: Path | None,
    init_run: Path | None,
    **options: Any,
) -> None:
    """Multi-task training of FK and IK on structure and pose embeddings (paper §III-C).

    On a spatial dataset the heads predict every end effector's position and orientation;
    `--init RUN` fine-tunes a trained run on new data (a user's robot: `generate --urdf`).
    """
    from robot_embed.data.schema import read_manifest
    from robot_embed.training import read_run_config, train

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
        return _encoder_config(target, data_dir, options)

    if init_run is not None:
        trained = read_run_config(init_run)
        if trained.stage != "train":
            raise InputError(f"--init: {init_run} is not a `robot-embed train` run")
        given = _given((*_ENCODER_FIELDS, "features", "raw_angles", "ik_hypotheses"))
        if given:
            raise InputError(
                f"--init takes the architecture of {init_run}; drop {', '.join(given)}"
            )
        architecture = {
            "structure": trained.structure,
            "pose": trained.pose,
            "max_end_effectors": trained.max_end_effectors,
            "ik_hypotheses": trained.ik_hypotheses,
        }
    else:
        ees = int(read_manifest(data_dir).get("max_end_effectors", 1))
        architecture = {
            "structure": encoder_for("structure", structure_encoder),
            "pose": encoder_for("pose", pose_encoder),
            "max_end_effectors": ees,
            "ik_hypotheses": options["ik_hypotheses"],
        }
    config = RunConfig(
        stage="train",
        data=str(data_dir),
        **architecture,
        structure_encoder_run=None if structure_encoder is None else str(structure_encoder),
        pose_encoder_run=None if pose_encoder is None else str(pose_encoder),
        init_run=None if init_run is None else str(init_run),
        **_pick(options, RunConfig, "freeze_encoders", "w_fk", "w_ik", "loss_weights", "ik_loss"),
        **_pick(options, RunConfig, *_TRAINING_FIELDS),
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
    """Score a run: FK/IK errors per EE in mm and degrees (overall, per family, joint count
    and robot; the same keys for every run) or a pretraining run's reconstruction MAE."""
    from robot_embed.evaluation.metrics import evaluate_run

    metrics = evaluate_run(run_dir, data_dir, split, structures, out)
    if not metrics["trained_on_this_dataset"]:
        click.echo(f"note: {run_dir} was trained on another dataset; every robot here is unseen")
    if "fk_position_mm" in metrics:
        parts = [
            f"{name} {median:.2f} {unit}"
            for key, name, unit in (
                ("fk_position_mm", "FK position", "mm"),
                ("fk_rotation_deg", "FK rotation", "deg"),
                ("ik_decoder_position_mm", "IK (decoder) position", "mm"),
                ("ik_decoder_rotation_deg", "IK (decoder) rotation", "deg"),
                ("ik_position_mm", "IK position", "mm"),
                ("ik_rotation_deg", "IK rotation", "deg"),
            )
            if (median := metrics[key]["overall"]["median"]) is not None
        ]
        click.echo(
            "median per end effector: " + "; ".join(parts) + f" ({metrics['n_samples']:,} poses)"
        )
    else:
        shown = ", ".join(f"{k} {v:.4g}" for k, v in metrics["reconstruction_mae"].items())
        click.echo(f"reconstruction MAE: {shown} ({metrics['n_samples']:,} samples)")
    click.echo(f"wrote {out or run_dir / 'metrics.json'}")


# ---------------------------------------------------------------------- entry point
def _resume_command(argv: list[str]) -> str:
    """The command that resumes an interrupted ``argv``: training runs need ``--resume``."""
    command = list(argv)
    if command and command[0] in ("train", "pretrain") and "--resume" not in command:
        command.append("--resume")
    return shlex.join(["robot-embed", *command])


class _Warnings(logging.Handler):
    """The library's warnings on stderr, one line each, as the errors are."""

    def emit(self, record: logging.LogRecord) -> None:
        click.echo(f"robot-embed: warning: {record.getMessage()}", err=True)


def _terminate(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> None:
    """Console entry point: errors become one line on stderr and exit code 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    notes = logging.getLogger("robot_embed")
    if not any(isinstance(h, _Warnings) for h in notes.handlers):
        notes.addHandler(_Warnings())
        notes.propagate = False
    signal.signal(signal.SIGTERM, _terminate)  # like Ctrl-C: one line, the resume command
    if hasattr(signal, "SIGXFSZ"):  # a file-size limit is an OSError, not a kill
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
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
    except OSError as error:
        where = f" {error.filename}" if error.filename else ""
        click.echo(
            f"robot-embed: error: cannot write or read{where}: {error.strerror or error}; "
            "check the folder's permissions and free space, then run the same command again",
            err=True,
        )
        sys.exit(2)
    except (click.Abort, KeyboardInterrupt) as interrupt:
        cause = interrupt.__cause__ if isinstance(interrupt, click.Abort) else interrupt
        detail = f" {cause}" if cause is not None and str(cause) else ""
        click.echo(
            f"robot-embed: interrupted{detail}; resume with: {_resume_command(argv)}", err=True
        )
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)
