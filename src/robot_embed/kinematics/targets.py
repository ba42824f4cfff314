"""EE targets as users give them: ``x y z [qw qx qy qz]`` per EE, one row per target,
typed on the command line or in a CSV or Parquet file (columns ``ee{k}_x`` ...
``ee{k}_qz``). One reader for every command that takes targets (``ik``, ``design``), and
one writer (``inspect --poses``: the full poses of random joint positions)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from robot_embed.errors import InputError
from robot_embed.io import atomic_write
from robot_embed.kinematics.fk import matrix_to_quaternion, quaternion_to_matrix
from robot_embed.kinematics.ik_setup import UNBOUNDED_STROKE, IKResult
from robot_embed.kinematics.loops import random_poses
from robot_embed.kinematics.table import forward_kinematics
from robot_embed.robots.mjcf import qpos_by_name, qpos_from_joint_positions
from robot_embed.robots.tree import KinematicTree, printable

_AXES = ("x", "y", "z", "qw", "qx", "qy", "qz")


def parse_target(text: str, flag: str = "--target") -> list[float]:
    """``"x y z [qw qx qy qz]"`` (commas allowed) → 3 or 7 finite numbers."""
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise InputError(f"{flag}: expected numbers x y z [qw qx qy qz] (got {text!r})") from None
    if len(values) not in (3, 7) or not all(math.isfinite(v) for v in values):
        raise InputError(
            f"{flag}: expected 3 finite numbers (x y z) or 7 (x y z qw qx qy qz), got {text!r}"
        )
    return values


def read_targets(
    path: Path, ees: int, flag: str = "--targets", fewer: str = ""
) -> list[list[list[float]]]:
    """Rows of per-EE targets from a CSV or Parquet file: columns ee{k}_x, ee{k}_y, ee{k}_z
    (metres) and optionally all of ee{k}_qw, ee{k}_qx, ee{k}_qy, ee{k}_qz for each EE k;
    no other columns, none twice. ``fewer``: how the caller solves for fewer EEs (named
    where a file lacks some EE's columns)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path) if path.suffix == ".parquet" else pacsv.read_csv(path)
    except (OSError, pa.ArrowException) as error:
        raise InputError(f"{flag}: {path} cannot be read ({error})") from None
    if table.num_rows == 0:
        raise InputError(f"{flag}: {path} holds no targets (one row per target)")
    given = set(table.column_names)
    if len(given) < table.num_columns:
        twice = sorted({n for n in table.column_names if table.column_names.count(n) > 1})
        raise InputError(
            f"{flag}: {path} has the column {printable(twice[0])} more than once; keep one"
        )
    known = {f"ee{k}_{c}" for k in range(ees) for c in _AXES}
    if given - known:
        extra = ", ".join(sorted(printable(str(n)) for n in given - known)[:4])
        raise InputError(
            f"{flag}: {path} has columns this robot's {ees} end effector(s) do not use: "
            f"{extra} (expected ee0_x .. ee{ees - 1}_z, optionally ee{{k}}_qw .. ee{{k}}_qz)"
        )
    rows: list[list[list[float]]] = [[] for _ in range(table.num_rows)]
    for k in range(ees):
        names = [f"ee{k}_{c}" for c in "xyz"]
        rotation = [f"ee{k}_q{c}" for c in "wxyz"]
        if any(n not in given for n in names):
            raise InputError(
                f"{flag}: {path} needs the columns {', '.join(names)} (a target for each of "
                f"the {ees} end effector(s)){fewer}"
            )
        present = [n for n in rotation if n in given]
        if present and len(present) < 4:
            missing = ", ".join(n for n in rotation if n not in given)
            raise InputError(
                f"{flag}: {path} has part of EE {k}'s quaternion; add {missing}, or drop "
                f"{', '.join(present)} for a position-only target"
            )
        columns = names + present
        for r, values in enumerate(
            zip(*(table.column(c).to_pylist() for c in columns), strict=True)
        ):
            if None in values:  # an empty cell, or NaN (read as missing)
                column = columns[values.index(None)]
                raise InputError(
                    f"{flag}: {path} row {r + 1} has no finite number in {column} "
                    "(an empty cell or NaN)"
                )
            rows[r].append(parse_target(" ".join(str(v) for v in values), flag))
    return rows


def target_tensors(
    rows: list[list[list[float]]], flag: str = "--target"
) -> tuple[Tensor, Tensor | None]:
    """Positions (T, K, 3) and rotations (T, K, 3, 3) or ``None``, in double precision
    (an exact solver reaches the target as given, not its float32 rounding)."""
    with_rotation = {len(t) for row in rows for t in row}
    if len(with_rotation) > 1:
        raise InputError("give an orientation for every end effector or for none")
    position = torch.tensor([[t[:3] for t in row] for row in rows], dtype=torch.float64)
    if with_rotation != {7}:
        return position, None
    quaternion = torch.tensor([[t[3:] for t in row] for row in rows], dtype=torch.float64)
    if bool((torch.linalg.vector_norm(quaternion, dim=-1) < 1e-9).any()):
        raise InputError(f"{flag}: a quaternion of zero length is no orientation")
    return position, quaternion_to_matrix(quaternion)


def random_targets(robot: KinematicTree, count: int, seed: int) -> tuple[Tensor, Tensor]:
    """Full poses of every EE at ``count`` joint positions drawn uniformly inside the limits
    (± :data:`UNBOUNDED_STROKE` m where a prismatic joint has none) from numpy's generator
    of ``seed``, so every target is reachable; a closed chain's at assembled poses
    (:func:`~robot_embed.kinematics.loops.random_poses`). Shapes: (count, K, 3),
    (count, K, 3, 3)."""
    return _ee_poses(robot, _random_poses(robot, count, seed)[0])


def _random_poses(robot: KinematicTree, count: int, seed: int) -> tuple[Tensor, int]:
    """(count, J) random joint positions of :func:`random_targets`, and how many random
    inputs of a closed chain did not assemble (dropped)."""
    if robot.loops:
        return random_poses(robot, count, seed)
    joints = robot.joint_nodes
    low, high = robot.joint_lower[joints], robot.joint_upper[joints]
    low = np.where(np.isfinite(low), low, -UNBOUNDED_STROKE)
    high = np.where(np.isfinite(high), high, UNBOUNDED_STROKE)
    rng = np.random.default_rng(seed)
    return torch.as_tensor(low + (high - low) * rng.random((count, low.size))), 0


def _ee_poses(robot: KinematicTree, q: Tensor) -> tuple[Tensor, Tensor]:
    frames, ees = forward_kinematics(robot, q), robot.end_effectors.tolist()
    return frames.position[:, ees], frames.rotation[:, ees]


def write_targets(path: Path, position: Tensor, rotation: Tensor | None) -> None:
    """Targets (T, K, 3) and (T, K, 3, 3) or ``None`` as the file :func:`read_targets`
    reads (CSV, or Parquet by the suffix), every float in full precision, atomically."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    if path.suffix not in (".csv", ".parquet"):
        raise InputError(f"--out: expected a .csv or .parquet file (got {printable(path.name)})")
    columns = {}
    quaternion = None if rotation is None else matrix_to_quaternion(rotation)
    for k in range(position.shape[1]):
        for i, axis in enumerate("xyz"):
            columns[f"ee{k}_{axis}"] = position[:, k, i].tolist()
        if quaternion is not None:
            for i, axis in enumerate(_AXES[3:]):
                columns[f"ee{k}_{axis}"] = quaternion[:, k, i].tolist()
    table = pa.table(columns)
    write = pq.write_table if path.suffix == ".parquet" else pacsv.write_csv
    atomic_write(path, lambda tmp: write(table, tmp))


def write_random_targets(
    robot: KinematicTree,
    out_file: Path | None,
    poses: int | None,
    poses_seed: int,
    named: tuple[str, ...] = (),
) -> str:
    """`inspect --poses N --seed S --out FILE`: :func:`random_targets` of the EEs of
    :func:`aimed_order` (those ``named`` with ``--ee``, in that order), written by
    :func:`write_targets`; what was written (nothing where neither is given)."""
    if (poses is None) != (out_file is None) or (poses is None and poses_seed):
        raise InputError(
            "--poses N, --out FILE (and --seed S) go together: the targets file to write"
        )
    if out_file is None or poses is None:
        return ""
    q, dropped = _random_poses(robot, poses, poses_seed)
    aimed = aimed_order(robot, named)
    write_targets(out_file, *(part[:, aimed] for part in _ee_poses(robot, q)))
    fewer = len(aimed) < len(robot.end_effectors)
    aids = "; the leaves of loop anchors and mimic drivers need none" if fewer else ""
    names = ", ".join(printable(robot.ee_links[k]) for k in aimed)
    line = f"wrote {poses:,} targets (of {names}{aids}) to {out_file}"
    if robot.loops:
        line += f" (assembled poses; {dropped:,} random inputs did not assemble and were dropped)"
    return line


def aimed_order(robot: KinematicTree, named: tuple[str, ...] = ()) -> list[int]:
    """The EEs a user gives targets for, as indices into ``robot.end_effectors``: those
    ``named`` with ``--ee``, in that order, else the aimed ones in pre-order
    (:attr:`~robot_embed.robots.tree.KinematicTree.aimed`: not the leaves of loop anchors
    and mimic drivers)."""
    unknown = [n for n in named if n not in robot.ee_links]
    if unknown:
        raise InputError(
            f"--ee {printable(unknown[0])} is no end effector of {printable(robot.name)} "
            f"({', '.join(map(printable, robot.ee_links))}); read the robot with that --ee"
        )
    return [robot.ee_links.index(n) for n in dict.fromkeys(named)] or robot.aimed.tolist()


def robot_targets(
    robot: KinematicTree,
    target: tuple[str, ...],
    targets: Path | None,
    named: tuple[str, ...] = (),
) -> tuple[Tensor, Tensor | None, list[int] | None]:
    """The targets of `robot-embed ik`: one ``--target`` per EE of ``robot``, or a file of
    them (``--targets``), as :func:`target_tensors`, and the EEs they are for (indices into
    ``robot.end_effectors``; ``None``: every EE, in pre-order). Refused unless every row has
    one target per EE of :func:`aimed_order` (the EEs named with ``--ee``, in that order) or
    one per EE, the auxiliary leaves too (a closed chain's loop anchors, the drivers of
    mimic joints beside the chain), in pre-order; targets for every EE in another order
    are put in pre-order."""
    count = len(robot.end_effectors)
    if bool(target) == (targets is not None):
        raise InputError("pass one --target per end effector, or --targets FILE")
    aimed = aimed_order(robot, named)
    need = (
        f"{len(aimed)} end effector(s) "
        f"({', '.join(printable(robot.ee_links[k]) for k in aimed)}) need {len(aimed)} target(s)"
    )
    if len(aimed) < count:
        others = ", ".join(printable(robot.ee_links[k]) for k in range(count) if k not in aimed)
        pick = (
            f"(or {count}, one per leaf in the tree's order: the leaves of loop anchors and "
            f"mimic drivers, {others}, too)"
        )
    elif named:
        pick = "(in the order of --ee)"
    else:
        pick = "(or pick the end effectors to solve for with --ee LINK)"
    if targets is None:
        rows = [[parse_target(t) for t in target]]
    else:
        rows = read_targets(targets, _file_ees(targets, count, len(aimed)), fewer=f" {pick}")
    given = len(rows[0])
    if any(len(row) != given for row in rows) or given not in (count, len(aimed)):
        raise InputError(f"{need}, got {given} {pick}")
    position, rotation = target_tensors(rows)
    if given == count and len(aimed) < count:  # every EE's, in pre-order
        return position, rotation, None
    if len(aimed) == count:  # every EE's, in the order named: into pre-order
        order = torch.as_tensor(aimed).argsort()
        return position[:, order], None if rotation is None else rotation[:, order], None
    return position, rotation, aimed


def every_leaf(
    robot: KinematicTree, position: Tensor, rotation: Tensor | None, aimed: list[int], q: Tensor
) -> tuple[Tensor, Tensor | None]:
    """Targets (T, K, 3) and (T, K, 3, 3) or ``None`` for every EE of ``robot``, from those
    of its EEs ``aimed`` (indices into ``robot.end_effectors``; ``position`` (T, A, 3),
    ``rotation`` (T, A, 3, 3) or ``None``): the others (the leaves of loop anchors and
    mimic drivers) where the joint positions ``q`` (T, J) put them. What a learned IK,
    which reads every leaf's target, is given for the aimed EEs alone."""
    all_position, all_rotation = _ee_poses(robot, q.double())
    all_position[:, aimed] = position.double()
    if rotation is None:
        return all_position, None
    all_rotation[:, aimed] = rotation.double()
    return all_position, all_rotation


def _file_ees(path: Path, count: int, named: int) -> int:
    """How many EEs a targets file holds targets for: ``named`` where it has no column of
    EE ``named`` (a file for the EEs named with ``--ee``), else ``count``."""
    if not named:
        return count
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    try:
        parquet = path.suffix == ".parquet"
        columns = pq.read_schema(path).names if parquet else pacsv.open_csv(path).schema.names
    except (OSError, pa.ArrowException):  # unreadable: read_targets names the problem
        return count
    return count if any(c.startswith(f"ee{named}_") for c in columns) else named


def solution_records(robot: KinematicTree, result: IKResult, tolerance: float = 1e-6) -> list:
    """One record per target of an IK ``result`` on ``robot``: joint positions by name, the
    residuals and whether both are within ``tolerance`` (what `robot-embed ik` prints); an
    MJCF robot's record also has ``qpos``, MuJoCo's joints by name (:func:`qpos_by_name`;
    a joint the file leaves unnamed, as Menagerie's ``<freejoint/>``, is ``joint<id>``), and
    ``qpos_array``, MuJoCo's whole ``qpos`` in its order (``data.qpos[:] = ...``)."""
    records = []
    q_all = result.joint_positions[:, : robot.n_joints].detach().double().cpu().numpy()
    arrays = None if robot.source is None else qpos_from_joint_positions(robot, q_all)
    for k in range(q_all.shape[0]):
        residual, angle = float(result.residual[k]), float(result.angle_residual[k])
        record = {
            "joint_positions": dict(zip(robot.dof_names, map(float, q_all[k]), strict=True)),
            "residual_m": residual,
            "angle_residual_rad": angle,
            "solved": residual <= tolerance and angle <= tolerance,
        }
        if arrays is not None:
            record["qpos"] = qpos_by_name(robot, arrays[k])
            record["qpos_array"] = [float(v) for v in arrays[k]]
        records.append(record)
    return records


def solution_line(record: dict) -> str:
    """A record of :func:`solution_records` as one line of text."""
    shown = " ".join(f"{printable(n)}={v:+.6f}" for n, v in record["joint_positions"].items())
    state = "solved" if record["solved"] else "not solved"
    return f"{state} (residual {record['residual_m']:.2e} m): {shown}"


def unsolved_line(
    robot: KinematicTree, position: Tensor, result: IKResult, missed: list[int]
) -> str:
    """What `robot-embed ik` says of the targets it did not solve: how many, the largest
    residual, and the farthest target's distance from the base against the robot's reach
    (:attr:`KinematicTree.reach`, an upper bound)."""
    distance = position[missed].norm(dim=-1).amax(-1)  # (M,) the farthest EE target of each
    far = int(distance.argmax())
    worst = float(result.residual[missed].max())
    line = (
        f"{len(missed)} of {len(result.residual)} target(s) not solved (residual up to "
        f"{worst:.2e} m)"
    )
    reach = robot.reach
    if math.isfinite(reach) and float(distance[far]) > reach:
        line += (
            f"; target {missed[far] + 1} is {float(distance[far]):.3f} m from the base and the "
            f"robot reaches at most {reach:.3f} m"
        )
    return line
