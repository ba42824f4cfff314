"""`robot-embed`: a thin command-line layer over the Python API.

Every option is generated from a field of a config dataclass of :mod:`robot_embed.config`
(its type, default, choices, bounds and help), so the CLI and the API accept the same
values and no default is written twice. Bad input never shows a traceback: it is one line
on stderr naming the problem and the fix, and exit code 2. Ctrl-C and SIGTERM print the
command that resumes the work.
"""

from __future__ import annotations

import gc
import logging
import shlex
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

import click

from robot_embed import __version__
from robot_embed.cli.config import IOConfig, LaunchConfig, with_preset
from robot_embed.cli.options import NumbersOption, option, options
from robot_embed.config.data import GenerateConfig
from robot_embed.config.design import DesignConfig
from robot_embed.config.evaluation import EvaluateConfig, FigureConfig
from robot_embed.config.ik import IKConfig
from robot_embed.config.models import EncoderConfig
from robot_embed.config.training import RunConfig
from robot_embed.errors import InputError
from robot_embed.io import json_line
from robot_embed.reproduce.presets import ReproduceConfig
from robot_embed.robots.tree import printable


def _out(help: str, **overrides: Any) -> Callable:
    return option(IOConfig, "out", help=help, **overrides)


def _data(help: str = IOConfig.__dataclass_fields__["data"].metadata["spec"].help) -> Callable:
    return option(IOConfig, "data", help=help)


def _given(names: tuple[str, ...]) -> list[str]:
    """The flags among the parameters ``names`` that the command line set explicitly."""
    ctx = click.get_current_context()
    return [
        param.opts[0]
        for param in ctx.command.params
        if param.name in names
        and ctx.get_parameter_source(param.name) == click.core.ParameterSource.COMMANDLINE
    ]


def _read_robot(
    path: Path, ee: tuple[str, ...], move_base: bool = False, actuated: tuple[str, ...] = ()
) -> Any:
    from robot_embed.robots.files import read_robot

    robot = read_robot(path, ee, move_base, actuated)
    if robot.loops:  # a closed chain that cannot move or close is refused here, in one line
        from robot_embed.kinematics.loops import check_loops

        check_loops(robot)
    return robot


# ---------------------------------------------------------------------- the group
def _import_torch() -> None:
    """Import torch with the cycle collector paused, then freeze what it made: the import
    builds about 250,000 long-lived objects that every full collection would walk again
    (about 0.2 s of a one-target `ik`; ``benchmarks/bench_cli.py``). Once per process."""
    if "torch" in sys.modules:
        return
    enabled = gc.isenabled()
    gc.disable()
    try:
        import torch  # noqa: F401

        gc.freeze()
    finally:
        if enabled:
            gc.enable()


class _Command(click.Command):
    """A command that runs torch: torch is imported (:func:`_import_torch`) once the
    command line is parsed, so `--help` and a wrong flag stay fast."""

    def invoke(self, ctx: click.Context) -> Any:
        _import_torch()
        return super().invoke(ctx)


class _Group(click.Group):
    """The command group: its commands, and those of its subgroups, are :class:`_Command`
    unless they name another class (`inspect` runs without torch)."""

    command_class = _Command
    group_class = type


@click.group(
    cls=_Group,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)
@click.version_option(__version__, prog_name="robot-embed")
def cli() -> None:
    """Learn embeddings of robot kinematic structures and motions with tree GNNs.

    The pipeline: `generate` a dataset (planar arms, spatial arms, hands, legged robots,
    or your own URDF and MJCF files), `pretrain` structure and pose encoders, `train` them
    on forward and inverse kinematics, `evaluate` and `visualize` the runs; `reproduce`
    runs all of it and writes a report. `inspect` prints a robot file's (URDF or MJCF)
    kinematic tree.
    """


_GENERATE = tuple(name for name in GenerateConfig.__dataclass_fields__ if name != "schema_version")


@cli.command()
@_out(
    "Dataset directory to create, or to finish or repair (alone, it reuses the dataset's "
    "own settings)."
)
@option(IOConfig, "preset")
@options(
    GenerateConfig,
    *_GENERATE,
    robots_per_joint={"default": None, "show_default": False},
    poses_per_robot={"default": None, "show_default": False},
    linkages={"multiple": False},
)
@option(IOConfig, "workers")
def generate(out: Path, preset: str, workers: int | None, **given: Any) -> None:
    """Generate robots and their poses (the paper's §IV-A, and spatial families).

    Poses come from IK on targets spread over each robot's workspace (the paper's way,
    the reacher default) or uniformly from joint space (the spatial default). A pose is
    kept only if its FK is within --tolerance of the target, it respects the joint limits
    and no two non-adjacent links collide. Run it again to resume; `--out DIR` alone
    finishes or repairs a dataset with its own settings.
    """
    from robot_embed.data.generate import cpu_count, generate_with_bar, stored_config

    if not _given((*_GENERATE, "preset")) and (out / "manifest.json").exists():
        config = stored_config(out)
        click.echo(f"{out}: finishing the dataset with its own settings")
    else:
        values = {k: v for k, v in given.items() if v not in (None, ())}
        config = GenerateConfig(**with_preset(values, preset))
    manifest = generate_with_bar(out, config, workers or cpu_count())
    dropped = manifest.get("unassembled_dropped")
    click.echo(
        f"wrote {manifest['n_poses']:,} poses of {manifest['n_structures']:,} robots to {out}"
        + ("" if dropped is None else f" ({dropped:,} drawn inputs did not assemble: dropped)")
    )


_ROBOT = click.argument("robot_file", type=click.Path(dir_okay=False, path_type=Path))


@cli.command(cls=click.Command)  # torch-free, unless the robot closes loops
@_ROBOT
@options(IOConfig, "ee", "move_base", "actuated", "json", "graph", "poses", "poses_seed")
@option(IOConfig, "out_file", help="The targets file of --poses (.csv or .parquet).")
@option(IOConfig, "run", help="With --graph: a spatial run whose embeddings to add.")
def inspect(
    robot_file: Path,
    ee: tuple[str, ...],
    move_base: bool,
    actuated: tuple[str, ...],
    json: bool,
    graph: bool,
    run: Path | None,
    **poses: Any,
) -> None:
    """Print a robot's kinematic tree (a URDF or MJCF file): joints, end effectors, DOF and
    reach.

    Fixed joints are merged; each movable joint is listed with its type, the joint above
    it, its axis and its limits (degrees for revolute joints, metres for prismatic ones).
    An MJCF model's ball joints are three Euler-angle joints, its floating base is the
    root body, and what the tree leaves out (couplings it cannot hold, tendon ranges, loose
    objects) is listed. A closed
    chain (MJCF connect, weld and joint equalities) also shows its loops, its actuated
    joints, its free ones (inputs no actuator drives, where the loops leave more joints
    than they fix), its passive ones and its mobility (joints minus the rank of the loop
    equations at the rest pose); its --poses are assembled.
    """
    from robot_embed.robots.tree import describe, describe_lines

    robot = _read_robot(robot_file, ee, move_base, actuated)
    if run is not None and not graph:
        raise InputError("--run adds embeddings to --graph; pass --graph as well")
    if any(v not in (None, 0) for v in poses.values()):  # torch only for the targets
        from robot_embed.kinematics.targets import write_random_targets

        click.echo(write_random_targets(robot, named=ee, **poses), err=True)
    if graph:
        from robot_embed.morphology import morphology
        from robot_embed.runs import load_run

        click.echo(json_line(morphology(robot, None if run is None else load_run(run))))
        return
    summary = describe(robot)
    if robot.loops:
        from robot_embed.kinematics.loops import summary as closed_chain

        summary["closed_chain"] = closed_chain(robot)
    if json:
        click.echo(json_line(summary))
    else:
        click.echo("\n".join(describe_lines(summary)))


# ---------------------------------------------------------------------- embed, ik, design
@cli.command("ik")
@_ROBOT
@option(IOConfig, "target", cls=NumbersOption)
@options(IOConfig, "targets", "ee", "move_base", "actuated", "run")
@options(IKConfig, "init", "restarts", "descent_steps")
@option(IOConfig, "json")
def ik_command(
    robot_file: Path,
    target: tuple[str, ...],
    targets: Path | None,
    ee: tuple[str, ...],
    move_base: bool,
    actuated: tuple[str, ...],
    run: Path | None,
    json: bool,
    **values: Any,
) -> int:
    """Solve IK for a robot (URDF or MJCF): the exact LM solver, from random starts or
    seeded by the learned IK (--init model), refines every answer to 1e-6 m (and 1e-6 rad
    where an orientation is given). For an MJCF robot each answer also gives MuJoCo's qpos
    by joint name (a ball joint's quaternion w x y z; an unnamed joint is joint<id>) and as
    one array in MuJoCo's order (--json's qpos_array), ready for MjData.qpos; targets are
    in the base frame (a floating base: the root body's, which holds still; with
    --move-base the world's, and the base moves too). A closed chain's answers keep its
    loops closed, and name every joint, actuated and passive. Give one target per end
    effector that inspect lists (with --ee, in the order named; the leaves of loop anchors
    and mimic drivers need none), or one per leaf of the tree, those too, in its order.

    --json prints one document: the record of a --target, or a list of records for
    --targets FILE. A run of many targets ends with how many were solved. Exit codes: 0
    every target solved, 1 some target not solved (stderr says how far the farthest lies
    against the robot's reach), 2 bad input."""
    from robot_embed.kinematics.ik import solve_robots
    from robot_embed.kinematics.targets import (
        robot_targets,
        solution_line,
        solution_records,
        unsolved_line,
    )

    config = IKConfig(**values)
    if run is not None and config.init != "model":
        raise InputError("--run seeds the solver with a model's answers: add --init model")
    robot = _read_robot(robot_file, ee, move_base, actuated)
    position, rotation, subset = robot_targets(robot, target, targets, ee)
    robots = [robot] * len(position)
    seeds = None  # the exact solver alone, from random starts: no trained run is loaded
    if config.init == "model":
        from robot_embed.pretrained import load_shipped

        loaded, steps = load_shipped(run), config.descent_steps
        if subset is None:
            seeds = loaded.ik_seeds(robots, position, rotation, steps)
        else:  # the model reads every leaf's target: the others' where its answer puts them
            import torch

            from robot_embed.kinematics.loops import rest_positions
            from robot_embed.kinematics.targets import every_leaf

            q = torch.as_tensor(rest_positions(robot)).expand(len(position), -1)
            for _ in range(2):  # from the rest pose, then from the model's first answer
                targets_all = every_leaf(robot, position, rotation, subset, q)
                seeds = loaded.ik_seeds(robots, *targets_all, steps)
                q = seeds[:, 0, : robot.n_joints]
    result = solve_robots(robots, position, rotation, config, seeds, end_effectors=subset)
    records = solution_records(robot, result)
    if json:
        click.echo(json_line(records if targets is not None else records[0]))
    else:
        click.echo("\n".join(solution_line(record) for record in records))
    missed = [k for k, record in enumerate(records) if not record["solved"]]
    if len(records) > 1 and not json:
        click.echo(f"{len(records) - len(missed)}/{len(records)} solved")
    if missed:
        click.echo(f"robot-embed: {unsolved_line(robot, position, result, missed)}", err=True)
        return 1
    return 0


@cli.command("embed")
@click.argument(
    "robot_files", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path)
)
@option(
    IOConfig, "out_file", help="Parquet or CSV file of the embeddings (columns robot, embedding)."
)
@options(IOConfig, "run", "ee")
def embed_command(
    robot_files: tuple[Path, ...], out_file: Path | None, run: Path | None, ee: tuple[str, ...]
) -> None:
    """Structure embeddings of robots (URDF or MJCF files), and each robot's nearest
    training and real robots."""
    from robot_embed.pretrained import REFERENCES, References, load_shipped, write_embeddings

    if out_file is not None and out_file.suffix not in (".parquet", ".csv"):
        raise InputError(f"--out: expected a .parquet or .csv file (got {out_file.name})")
    robots = [_read_robot(path, ee) for path in robot_files]
    loaded = load_shipped(run)
    z = loaded.embed_structure(robots).numpy()
    names = [str(path) for path in robot_files]
    if out_file is not None:
        write_embeddings(out_file, names, z)
        click.echo(f"wrote {out_file}")
    path = loaded.path / REFERENCES
    references = References.read(path) if path.is_file() else None
    for name, robot, row in zip(names, robots, z, strict=True):
        near = "" if references is None else references.describe(row)
        click.echo(f"{printable(name)} ({printable(robot.name)}, {robot.n_joints} DOF){near}")


@cli.command("design")
@option(
    IOConfig,
    "targets",
    required=True,
    help="The task: a CSV or Parquet file of EE targets, columns ee0_x ee0_y ee0_z (metres, "
    "base frame) and optionally ee0_qw ee0_qx ee0_qy ee0_qz (a unit quaternion).",
)
@_out(
    "New folder for best.urdf and best.xml (MJCF), designs.parquet and report.md/html with figures."
)
@options(DesignConfig, *DesignConfig.__dataclass_fields__)
@option(IOConfig, "json", help="Print a one-object summary as well.")
def design_command(targets: Path, out: Path, json: bool, **values: Any) -> None:
    """Search for the serial arm that reaches a task's targets, judged by exact IK.

    Every candidate design is scored on every target by the exact LM IK (joint limits
    respected, random restarts); one exact evaluation is one design scored on all targets,
    and --budget of them are spent. The objective: the reached fraction, then the smaller
    arm (total link length). The best design is written as a URDF.

    The same targets, settings and --seed give the same search on one machine with one
    thread count; another CPU or thread count (OMP_NUM_THREADS) rounds the batched IK
    differently, a borderline target can flip, and the search may end at another arm:
    compare methods over several seeds, not one run.
    """
    from robot_embed.design.report import design_for, summary_line

    config = DesignConfig(**{k: v for k, v in values.items() if v is not None})
    record = design_for(targets, config, out)
    click.echo(json_line(record) if json else summary_line(record, out))


@cli.command("view")
@click.argument("robot_file", required=False, type=click.Path(dir_okay=False, path_type=Path))
@options(IOConfig, "run", "ee", "port", "design", "browse")
def view_command(
    robot_file: Path | None,
    run: Path | None,
    ee: tuple[str, ...],
    port: int,
    design: Path | None,
    browse: Path | None,
) -> None:
    """Show a robot (URDF or MJCF), a design search or a dataset in the browser.

    ROBOT: a slider per joint, the exact FK's end-effector frames and a draggable target
    per EE solved live by the exact IK; with --run (default: the shipped run) the learned
    FK beside the exact one with its error, IK samples as ghosts and the nearest robots.
    --design DIR: the Pareto front's arms among their targets. --data DIR: a dataset's
    robots and stored poses. Serves on http://127.0.0.1:PORT until Ctrl-C.
    """
    import time

    from robot_embed.view import DataViewer, DesignViewer, Viewer, robot_meshes

    if sum(x is not None for x in (robot_file, design, browse)) != 1:
        raise InputError("pass one of: a robot file, --design DIR or --data DIR")
    if design is not None:
        viewer: Any = DesignViewer(design, port)
    elif browse is not None:
        viewer = DataViewer(browse, port)
    else:
        from robot_embed.pretrained import PRETRAINED, load_shipped

        assert robot_file is not None
        robot = _read_robot(robot_file, ee)
        shipped = run is not None or (PRETRAINED / "config.json").is_file()
        meshes = robot_meshes(robot_file, robot)
        viewer = Viewer(robot, load_shipped(run) if shipped else None, port, meshes=meshes)
    click.echo(f"serving on http://127.0.0.1:{viewer.port} (Ctrl-C stops)")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        viewer.stop()


# ---------------------------------------------------------------------- visualize
@cli.group()
def visualize() -> None:
    """Draw the paper's figures from a dataset or from runs."""


_PNG = _out("PNG file to write.", type=click.Path(dir_okay=False, path_type=Path))


@visualize.command("data")
@_data()
@_PNG
@option(FigureConfig, "max_points")
def visualize_data(data: Path, out: Path, **values: Any) -> None:
    """The data-distribution figure: first vs second node feature, by joint count."""
    from robot_embed.evaluation.visualize import draw_data

    draw_data(data, out, FigureConfig(**values))
    click.echo(f"wrote {out}")


@visualize.command("curves")
@option(IOConfig, "labelled_runs")
@options(FigureConfig, "metric", "split")
@_PNG
def visualize_curves(labelled_runs: tuple[str, ...], out: Path, **values: Any) -> None:
    """Learning curves of runs on one axis (the paper's Fig. 6 panels)."""
    from robot_embed.evaluation.visualize import draw_curves

    draw_curves(labelled_runs, out, FigureConfig(**values))
    click.echo(f"wrote {out}")


@visualize.command("tsne")
@option(IOConfig, "runs")
@_data()
@options(FigureConfig, "which", "points", "seed")
@_PNG
def visualize_tsne(runs: tuple[Path, ...], data: Path, out: Path, **values: Any) -> None:
    """t-SNE (openTSNE) of embeddings, by joint count and by the first node's feature."""
    from robot_embed.evaluation.visualize import draw_tsne

    for line in draw_tsne(runs, data, out, FigureConfig(**values)):
        click.echo(line)
    click.echo(f"wrote {out}")


@visualize.command("poses")
@option(IOConfig, "run", required=True, help="A multi-task run.")
@_data()
@options(FigureConfig, "points", "seed")
@_PNG
def visualize_poses(run: Path, data: Path, out: Path, **values: Any) -> None:
    """Arms sampled from both ends of the pose-embedding cluster (paper Fig. 8)."""
    from robot_embed.evaluation.visualize import draw_poses

    draw_poses(run, data, out, FigureConfig(**values))
    click.echo(f"wrote {out}")


@cli.command("reproduce")
@option(ReproduceConfig, "preset")
@_out("Directory for data, runs, figures and the report (resumed if it exists).")
@options(ReproduceConfig, "seed", "workers")
def reproduce_command(out: Path, **values: Any) -> None:
    """Run every experiment of the paper and write DIR/report.{md,html,json}."""
    from robot_embed.reproduce import reproduce

    config = ReproduceConfig(**values)
    report = reproduce(config.preset, out, config.seed, config.workers)
    minutes = sum(report["wall_seconds"].values()) / 60
    click.echo(f"wrote {out / 'report.md'} and {out / 'report.html'} ({minutes:.1f} min in all)")


# ---------------------------------------------------------------------- training
_ENCODER = ("kind", "embedding_dim", "hidden_dim", "rounds", "schedule", "aggregation")
_ENCODER += ("update", "readout", "loop_edges", "features")
_TRAINING = ("lr", "lr_schedule", "batch_size", "epochs", "steps", "seed", "eval_samples")
_TRAINING += ("checkpoint_every",)


def _run_options(function: Callable) -> Callable:
    """The options of `pretrain` and `train`: data, run folder, encoders, schedule."""
    for decorator in reversed(
        (
            _data(),
            _out("Run directory to create (config, checkpoint, logs)."),
            options(EncoderConfig, *_ENCODER, features={"default": None}),
            option(LaunchConfig, "raw_angles"),
            options(RunConfig, *_TRAINING),
            options(LaunchConfig, "resume", "compile"),
        )
    ):
        function = decorator(function)
    return function


def _report(metrics: dict) -> None:
    click.echo("final test metrics: " + ", ".join(f"{k}={v:.4g}" for k, v in metrics.items()))


@cli.command()
@_run_options
@option(LaunchConfig, "target")
@option(RunConfig, "task")
def pretrain(
    data: Path, out: Path, target: str, resume: bool, compile: bool, **values: Any
) -> None:
    """Pretrain one encoder by reconstruction (paper §III-B): ED or FB."""
    from robot_embed.training import train
    from robot_embed.training.config import pretrain_config

    config = pretrain_config(data, target, values.pop("raw_angles"), values)
    _report(train(config, out, resume=resume, compile=compile))


_TRAIN = ("structure_encoder_run", "pose_encoder_run", "init_run", "freeze_encoders", "w_fk")
_TRAIN += ("w_ik", "loss_weights", "ik_loss", "ik_hypotheses", "fk_features")


@cli.command("train")
@_run_options
@options(RunConfig, *_TRAIN)
def train_command(data: Path, out: Path, resume: bool, compile: bool, **values: Any) -> None:
    """Multi-task training of FK and IK on structure and pose embeddings (paper §III-C).

    On a spatial dataset the heads predict every end effector's position and orientation;
    `--init RUN` fine-tunes a trained run on new data (a user's robot: `generate --robot`;
    `--init shipped`: the run that ships in the package).
    """
    from robot_embed.training import train
    from robot_embed.training.config import train_config

    if values.get("init_run") == Path("shipped") and not Path("shipped").exists():
        from robot_embed.pretrained import default_run

        values["init_run"] = default_run()  # the run that ships in the package
    given = _given((*_ENCODER, "raw_angles", "ik_hypotheses", "fk_features"))
    config = train_config(data, values.pop("raw_angles"), values, given)
    _report(train(config, out, resume=resume, compile=compile))


@cli.command()
@option(IOConfig, "run", required=True, help="Run directory made by `pretrain` or `train`.")
@_data("Dataset to score it on.")
@options(EvaluateConfig, "split", "structures")
@option(IOConfig, "out_file", help="Metrics file [default: RUN/metrics.json].")
def evaluate(run: Path, data: Path, out_file: Path | None, **values: Any) -> None:
    """Score a run: FK/IK errors per EE in mm and degrees (overall, per family, joint count
    and robot; the same keys for every run) or a pretraining run's reconstruction MAE."""
    from robot_embed.evaluation.metrics import evaluate_run, summary_line

    config = EvaluateConfig(**values)
    metrics = evaluate_run(run, data, config.split, config.structures, out_file)
    if not metrics["trained_on_this_dataset"]:
        click.echo(f"note: {run} was trained on another dataset; every robot here is unseen")
    click.echo(summary_line(metrics))
    click.echo(f"wrote {out_file or run / 'metrics.json'}")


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
