"""`robot-embed evaluate`: one metrics format for every run (per EE: millimetres and degrees;
overall, per family, per joint count, per robot), into ``RUN/metrics.json``."""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import Tensor

from robot_embed.batching.tree_batch import StructureTable
from robot_embed.config.evaluation import EvaluateConfig
from robot_embed.data.dataset import RobotDataset, load_dataset
from robot_embed.data.schema import manifest_id
from robot_embed.errors import InputError
from robot_embed.io import atomic_write_json
from robot_embed.kinematics.fk import quaternion_to_matrix, wrap_angle
from robot_embed.kinematics.ik_setup import rotation_error
from robot_embed.kinematics.loops import ASSEMBLY_TOLERANCE, residual_rows
from robot_embed.kinematics.table import flat_forward_kinematics
from robot_embed.robots.tree import KinematicTree
from robot_embed.runs import DESCENT_STEPS, IKAnswers, LoadedRun, load_run
from robot_embed.training.loop import Samples, evaluate_samples

_log = logging.getLogger(__name__)

#: Poses per evaluation that the IK descent is scored on.
DESCENT_POSES = 2048
#: Poses per block of exact FK.
CHUNK = 65536


#: The errors of a multi-task run, each per EE: its key, name and unit.
ERRORS = (
    ("fk_position_mm", "FK position", "mm"),
    ("fk_rotation_deg", "FK rotation", "deg"),
    ("ik_decoder_position_mm", "IK (decoder) position", "mm"),
    ("ik_decoder_rotation_deg", "IK (decoder) rotation", "deg"),
    ("ik_position_mm", "IK position", "mm"),
    ("ik_rotation_deg", "IK rotation", "deg"),
)

#: FK position (mm) of the aimed EEs alone (not the leaves of loop anchors and mimic
#: drivers), where a dataset's robots have such leaves.
AIMED = "fk_aimed_position_mm"

#: Shares of closed-chain IK answers whose loops close (a summary's mean), where present.
SHARES = (
    "ik_decoder_loops_closed",
    "ik_loops_closed",
    "ik_decoder_inputs_moved",
    "ik_inputs_moved",
)


def summary(values: Tensor) -> dict[str, float | None]:
    """{median, p90, mean} of a 1-D tensor (``None`` each for no values)."""
    v = values.double()
    if v.numel() == 0:
        return {"median": None, "p90": None, "mean": None}
    return {
        "median": float(v.median()),
        "p90": float(torch.quantile(v, 0.9)),
        "mean": float(v.mean()),
    }


def _by(values: Tensor, codes: Tensor, names: list[str]) -> dict[str, dict[str, float | None]]:
    """Summaries of ``values`` grouped by integer ``codes`` (one per value), each group
    named ``names[code]``; one sort, not a Python loop over the values."""
    order = torch.argsort(codes, stable=True)
    present, counts = torch.unique_consecutive(codes[order], return_counts=True)
    groups = torch.split(values[order], counts.tolist())
    return {names[int(c)]: summary(g) for c, g in zip(present, groups, strict=True)}


def _truth(data: RobotDataset, index: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The stored EE poses of the poses ``index``: positions (B, K, 3), rotations
    (B, K, 3, 3) and which (B, K) are EEs. A planar dataset stores the primary EE's
    position and no orientation (NaN rotations)."""
    structure = data.pose_structure[index]
    if data.ee_quaternion is None:
        rotation = torch.full((index.numel(), 1, 3, 3), torch.nan, dtype=torch.float64)
        valid = torch.ones(index.numel(), 1, dtype=torch.bool)
        return data.ee_position[index, :1].double(), rotation, valid
    width = data.ee_position.shape[1]
    valid = torch.arange(width)[None, :] < data.n_ee[structure][:, None]
    rotation = quaternion_to_matrix(data.ee_quaternion[index].double())
    return data.ee_position[index].double(), rotation, valid


def kinematics_errors(run: LoadedRun, data: RobotDataset, index: Tensor) -> dict:
    """Errors of a multi-task run on the poses ``index``, the same keys for every run, one
    value per EE that the model predicts: FK position (mm) and orientation (degrees); IK
    given each EE's pose, the position and orientation (exact FK of the predicted joint
    positions) it reaches, from the decoder alone (``ik_decoder_*``) and after the descent
    through the learned FK (``ik_*``, on a fixed random subset of :data:`DESCENT_POSES`
    poses: it costs 100 passes); the decoder's mean joint error per pose
    (``ik_decoder_joint_error``: radians, wrapped, for revolute joints, metres for
    prismatic ones). Where robots have auxiliary leaves (loop anchors, mimic drivers), also
    the FK position of the aimed EEs alone (:data:`AIMED`). Grouped overall, by family, by
    joint count and by robot. Where the
    poses hold closed chains, also whether each of their IK answers closes its loops (1 or
    0: a summary's mean is the share), from the decoder and after the descent
    (``ik_decoder_loops_closed``, ``ik_loops_closed``), and whether its inputs are not the
    model's own, moved until the loops close (``ik_decoder_inputs_moved``,
    ``ik_inputs_moved``: :class:`~robot_embed.runs.IKAnswers`).

    The paper's planar model predicts its primary EE's position only: its rotations,
    descent and orientation targets are absent (``None`` summaries).
    """
    table = StructureTable(data.trees)
    structure = data.pose_structure[index]
    true_p, true_r, valid = _truth(data, index)
    slots = 1 if run.paper else true_p.shape[1]
    true_p, true_r, valid = true_p[:, :slots], true_r[:, :slots], valid[:, :slots]
    fk_p, fk_r = run.ee_poses_table(table, structure, data.joint_positions[index], slots)
    degrees = 180.0 / torch.pi
    values = {
        "fk_position_mm": torch.linalg.vector_norm(fk_p.double() - true_p, dim=-1) * 1e3,
        "fk_rotation_deg": rotation_error(true_r, fk_r.double())[1] * degrees,
    }
    if any(tree.auxiliary is not None for tree in data.trees):
        aimed = aimed_slots(data.trees, slots)[structure]
        values[AIMED] = values["fk_position_mm"].masked_fill(~aimed, torch.nan)
    rotation = None if run.paper else true_r  # the paper's IK is given positions only
    decoded, values["ik_decoder_position_mm"], values["ik_decoder_rotation_deg"] = _ik_errors(
        run, data, table, structure, true_p, rotation, 0
    )
    nan = torch.full_like(true_p[..., 0], torch.nan)
    values["ik_position_mm"], values["ik_rotation_deg"] = nan, nan.clone()
    answers = [(structure, decoded, "ik_decoder")]
    if not run.paper:
        subset = torch.randperm(index.numel(), generator=torch.Generator().manual_seed(0))
        subset = subset[:DESCENT_POSES].sort().values
        moved, values["ik_position_mm"][subset], values["ik_rotation_deg"][subset] = _ik_errors(
            run, data, table, structure[subset], true_p[subset], true_r[subset], DESCENT_STEPS
        )
        answers.append((structure[subset], moved, "ik"))
    out: dict = {"n_samples": int(index.numel()), "n_end_effectors": int(valid.sum())}
    closed = torch.as_tensor([bool(tree.loops) for tree in data.trees])
    for robots_of, answer, key in answers:
        rows = closed[robots_of]
        if bool(rows.any()):
            robots_of, q = robots_of[rows], answer.joint_positions[rows, 0]
            residual = residual_rows(data.trees, robots_of, q)
            shut = (residual <= ASSEMBLY_TOLERANCE).double()
            out[f"{key}_loops_closed"] = _grouped(data, shut, robots_of)
            moved = answer.moved[rows, 0].double()
            out[f"{key}_inputs_moved"] = _grouped(data, moved, robots_of)
    robots = structure[:, None].expand_as(valid)
    for key, value in values.items():
        kept = valid & ~torch.isnan(value)
        out[key] = _grouped(data, value[kept], robots[kept])
    joint_error = _joint_error(
        table,
        decoded.joint_positions[:, 0],
        data.joint_positions[index],
        structure,
        data.n_joints[structure],
    )
    out["ik_decoder_joint_error"] = _grouped(data, joint_error, structure)
    return out


def aimed_slots(trees: list[KinematicTree], slots: int) -> Tensor:
    """(R, slots) bool: which of each robot's first ``slots`` EE slots hold an aimed EE
    (:attr:`~robot_embed.robots.tree.KinematicTree.aimed`)."""
    aimed = torch.zeros(len(trees), slots, dtype=torch.bool)
    for k, tree in enumerate(trees):
        aimed[k, tree.aimed[tree.aimed < slots]] = True
    return aimed


def _grouped(data: RobotDataset, values: Tensor, robots: Tensor) -> dict:
    """Summaries of ``values`` overall and by family, joint count and robot (``robots``:
    the structure of each value)."""
    families = sorted(set(data.families))
    family = torch.as_tensor([families.index(f) for f in data.families])
    most = int(data.n_joints.max()) + 1
    return {
        "overall": summary(values),
        "by_family": _by(values, family[robots], families),
        "by_joints": _by(values, data.n_joints[robots], [str(n) for n in range(most)]),
        "by_robot": _by(values, robots, [tree.name for tree in data.trees]),
    }


def _joint_error(
    table: StructureTable, predicted: Tensor, true: Tensor, structure: Tensor, joints: Tensor
) -> Tensor:
    """(B,) mean per pose of |predicted − true| over its ``joints`` (B,) joint positions:
    wrapped angles for revolute joints, metres for prismatic ones."""
    width = true.shape[1]
    robots, inverse = torch.unique(structure, return_inverse=True)  # one gather per robot
    flat = table.robots.gather(robots)
    slides = flat.joint_positions(flat.slides.double(), width).bool()[inverse]
    difference = predicted.double() - true.double()
    error = torch.where(slides, difference.abs(), wrap_angle(difference).abs())
    columns = torch.arange(width)[None, :] < joints[:, None]
    return (error * columns).sum(-1) / joints


def _ik_errors(
    run: LoadedRun,
    data: RobotDataset,
    table: StructureTable,
    structure: Tensor,
    true_p: Tensor,
    true_r: Tensor | None,
    descent_steps: int,
) -> tuple[IKAnswers, Tensor, Tensor]:
    """(the answers (B, 1, J_max), position (B, K) mm, orientation (B, K) degrees) of the
    run's IK for the EE poses ``true_p`` (B, K, 3), ``true_r`` (B, K, 3, 3) (``None``:
    positions only, orientation errors NaN), measured by exact FK (0 past a robot's EEs).
    A closed chain's answer is the pose its actuated joints command, its loops closed
    (:meth:`~robot_embed.runs.LoadedRun.ik_answers`)."""
    rotation = None if true_r is None else true_r.float()
    width = data.max_joints
    answers = run.ik_answers(table, structure, true_p.float(), rotation, width, descent_steps)
    predicted = answers.joint_positions[:, 0]
    reached_p = true_p.clone()
    reached_r = None if true_r is None else true_r.clone()
    for start in range(0, structure.numel(), CHUNK):  # all nodes at once: gigabytes
        rows = slice(start, start + CHUNK)
        flat = table.robots.gather(structure[rows])
        frames = flat_forward_kinematics(flat, flat.node_positions(predicted[rows].double()))
        rank = flat.ee_rank
        ee = rank < true_p.shape[1]
        pose, slot, node = flat.ee_graph[ee] + rows.start, rank[ee], flat.ee[ee]
        reached_p[pose, slot] = frames.position[node]
        if reached_r is not None:
            reached_r[pose, slot] = frames.rotation[node]
    position = torch.linalg.vector_norm(reached_p - true_p, dim=-1) * 1e3
    if true_r is None or reached_r is None:
        return answers, position, torch.full_like(position, torch.nan)
    return answers, position, rotation_error(true_r, reached_r)[1] * 180.0 / torch.pi


def evaluate_run(
    run_dir: str | Path,
    data_dir: str | Path,
    split: str = EvaluateConfig.split,
    structures: str = EvaluateConfig.structures,
    out: str | Path | None = None,
    close_loops: bool = True,
) -> dict:
    """Evaluate ``run_dir`` on ``data_dir`` and write the metrics (``RUN/metrics.json``).

    ``structures`` picks the robots: ``train`` (seen in training), ``test`` (held out),
    ``all`` (for a dataset of robots the run never saw, e.g. other joint counts).
    ``close_loops``: as :func:`~robot_embed.runs.load_run`'s.
    """
    run = load_run(run_dir, device="cpu", close_loops=close_loops)
    data = load_dataset(data_dir)
    seen = run.config.data_id == manifest_id(data.path)
    if not seen and structures != "all":
        raise InputError(
            f"{run_dir} was trained on another dataset than {data_dir} (manifest sha256 "
            f"{str(run.config.data_id)[:12]}…): its seen/held-out robot split does not apply "
            "here; pass --structures all to score it on these robots as unseen ones"
        )
    index = data.pose_indices(split, structures)
    if index.numel() == 0:
        raise InputError(f"{data_dir} has no poses with split={split} and structures={structures}")
    metrics: dict = {
        "run": str(run_dir),
        "data": str(data_dir),
        "stage": run.config.stage,
        "split": split,
        "structures": structures,
        "trained_on_this_dataset": seen,
    }
    if run.config.stage == "train":
        metrics.update(kinematics_errors(run, data, index))
    else:
        samples = Samples(run.config, data, StructureTable(data.trees))
        if samples.by_structure:  # structure runs are scored on robots, not poses
            chosen = {
                "train": ~data.structure_test,
                "test": data.structure_test,
                "all": torch.ones_like(data.structure_test),
            }[structures]
            index = torch.nonzero(chosen).squeeze(-1)
        result = evaluate_samples(run.model, samples, index, 8192, torch.device("cpu"))
        metrics["n_samples"] = int(index.numel())
        metrics["reconstruction_mae"] = {
            k[4:]: v for k, v in result.items() if k.startswith("mae_")
        }
    target = Path(out) if out is not None else Path(run_dir) / "metrics.json"
    if target.is_file():  # said, not silent: the earlier scores are gone after this
        _log.warning(f"replacing {target} of an earlier evaluate; pass --out FILE to keep both")
    atomic_write_json(target, metrics)
    return metrics


def summary_line(metrics: dict) -> str:
    """One line of :func:`evaluate_run`'s metrics: the medians per end effector of a
    multi-task run, or a pretraining run's reconstruction errors."""
    if "fk_position_mm" not in metrics:
        shown = ", ".join(f"{k} {v:.4g}" for k, v in metrics["reconstruction_mae"].items())
        return f"reconstruction MAE: {shown} ({metrics['n_samples']:,} samples)"
    parts = [
        f"{name} {median:.2f} {unit}"
        for key, name, unit in ERRORS
        if (median := metrics[key]["overall"]["median"]) is not None
    ]
    return "median per end effector: " + "; ".join(parts) + f" ({metrics['n_samples']:,} poses)"


def summaries(metrics: dict, groups: tuple[str, ...]) -> dict:
    """The ``groups`` (``overall``, ``by_family``, ``by_joints``, ``by_robot``) of every
    error of :func:`evaluate_run`'s ``metrics``, group-major; a ``not_applicable`` entry as
    it is."""
    if "not_applicable" in metrics:
        return metrics
    keys = [key for key, _, _ in ERRORS] + [key for key in (AIMED, *SHARES) if key in metrics]
    return {group: {key: metrics[key][group] for key in keys} for group in groups}


def evaluate_runs(
    runs: dict[str, Path],
    data: Path,
    others: dict[str, tuple[Path, str]] | None = None,
    groups: tuple[str, ...] | None = None,
    close_loops: bool = True,
) -> dict:
    """The one evaluation of every pipeline: each run of ``runs`` (label → run directory)
    on ``data``'s seen robots, their test poses (``seen_robots``, ``RUN/metrics.json``), and
    its held-out robots, every pose (``heldout_robots``), then on every robot of each
    dataset of ``others`` (key → the dataset and the metrics file it writes in the run);
    a run that cannot take those robots (the MLP: robots larger than it was built for) is
    ``{"not_applicable": why}`` there. ``groups``: keep these :func:`summaries` of each
    error (``None``: the whole metrics). ``close_loops=False`` leaves closed chains' loops
    open (:func:`~robot_embed.runs.load_run`), its files named ``*_loops_open.json``."""

    def scored(run: Path, on: Path, split: str, structures: str, file: str) -> dict:
        if not close_loops:
            file = file.replace(".json", "_loops_open.json")
        metrics = evaluate_run(run, on, split, structures, run / file, close_loops)
        return metrics if groups is None else summaries(metrics, groups)

    results: dict = {}
    for label, run in runs.items():
        entry = {
            "seen_robots": scored(run, data, "test", "train", "metrics.json"),
            "heldout_robots": scored(run, data, "all", "test", "metrics_heldout.json"),
        }
        for key, (other, file) in (others or {}).items():
            try:
                entry[key] = scored(run, other, "all", "all", file)
            except InputError as error:
                entry[key] = {"not_applicable": str(error)}
        results[label] = entry
    return results
