"""`robot-embed evaluate`: errors in millimetres, per joint count, into ``RUN/metrics.json``."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from robot_embed.batching.tree_batch import StructureTable
from robot_embed.data.dataset import RobotDataset, load_dataset
from robot_embed.data.schema import manifest_id
from robot_embed.errors import InputError
from robot_embed.io import atomic_write_json
from robot_embed.kinematics.fk import quaternion_to_matrix, wrap_angle
from robot_embed.kinematics.ik_setup import rotation_error
from robot_embed.kinematics.table import flat_forward_kinematics
from robot_embed.models.objectives import batch_end_effector
from robot_embed.runs import DESCENT_STEPS, LoadedRun, load_run
from robot_embed.training.loop import Samples, evaluate_samples

#: Poses per evaluation that the IK descent is scored on.
DESCENT_POSES = 2048


def summary(values: Tensor) -> dict[str, float]:
    """{median, p90, mean} of a 1-D tensor."""
    v = values.double()
    return {
        "median": float(v.median()),
        "p90": float(torch.quantile(v, 0.9)),
        "mean": float(v.mean()),
    }


def _grouped(values: Tensor, joints: Tensor, reduce: str = "summary") -> dict:
    def one(v: Tensor) -> dict[str, float] | float:
        return summary(v) if reduce == "summary" else float(v.double().mean())

    return {
        "overall": one(values),
        "by_joints": {str(int(n)): one(values[joints == n]) for n in torch.unique(joints)},
    }


def kinematics_errors(
    run: LoadedRun, data: RobotDataset, index: Tensor, table: StructureTable | None = None
) -> dict:
    """FK and IK errors of a multi-task run on the poses ``index`` of ``data``.

    ``ik_ee_error_mm`` is |FK(predicted angles) − target|, with the exact FK of the robot.
    """
    table = table or StructureTable(data.trees)
    structure = data.pose_structure[index]
    angles, ee = data.joint_angles[index], data.ee[index]
    joints = data.n_joints[structure]
    fk = torch.linalg.vector_norm(run.fk_table(table, structure, angles) - ee, dim=-1) * 1e3
    predicted = run.ik_table(table, structure, ee, data.max_joints)
    reached = []
    for start in range(0, index.numel(), 65536):
        rows = slice(start, start + 65536)
        batch = table.batch(structure[rows], "structure", dtype=torch.float64)
        node_angles = batch.node_angles(predicted[rows].double())
        reached.append(batch_end_effector(batch, node_angles))
    ik = torch.linalg.vector_norm(torch.cat(reached) - ee.double(), dim=-1) * 1e3
    columns = torch.arange(data.max_joints)[None, :] < joints[:, None]
    angle_error = wrap_angle(predicted - angles).abs()
    per_pose = (angle_error * columns).sum(-1) / joints
    return {
        "n_samples": int(index.numel()),
        "fk_ee_error_mm": _grouped(fk, joints),
        "ik_ee_error_mm": _grouped(ik, joints),
        "ik_angle_mae_rad": _grouped(per_pose, joints, reduce="mean"),
    }


def _by(values: Tensor, keys: list[str]) -> dict[str, dict[str, float]]:
    groups: dict[str, list[int]] = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    return {key: summary(values[torch.as_tensor(rows)]) for key, rows in groups.items()}


def spatial_errors(
    run: LoadedRun, data: RobotDataset, index: Tensor, table: StructureTable | None = None
) -> dict:
    """Errors of a spatial multi-task run on the poses ``index``, one value per EE: FK
    position (mm) and orientation (degrees); IK given each EE's full pose, the position and
    orientation (exact FK of the predicted joint positions) it reaches, from the decoder
    alone (``ik_decoder_*``) and after the descent through the learned FK (``ik_*``, on a
    fixed random subset of :data:`DESCENT_POSES` poses: it costs 100 passes). Grouped
    overall, by family and by robot."""
    table = table or StructureTable(data.trees)
    structure = data.pose_structure[index]
    width = data.ee_position.shape[1]
    assert data.ee_quaternion is not None
    true_p = data.ee_position[index].double()
    true_r = quaternion_to_matrix(data.ee_quaternion[index].double())
    valid = torch.arange(width)[None, :] < data.n_ee[structure][:, None]  # (B, K)
    fk_p, fk_r = run.ee_poses_table(table, structure, data.joint_positions[index], width)
    degrees = 180.0 / torch.pi
    values = {
        "fk_position_mm": torch.linalg.vector_norm(fk_p.double() - true_p, dim=-1) * 1e3,
        "fk_rotation_deg": rotation_error(true_r, fk_r.double())[1] * degrees,
    }
    values["ik_decoder_position_mm"], values["ik_decoder_rotation_deg"] = _ik_errors(
        run, table, structure, true_p, true_r, data.max_joints, 0
    )
    subset = torch.randperm(index.numel(), generator=torch.Generator().manual_seed(0))
    subset = subset[:DESCENT_POSES].sort().values
    for key in ("ik_position_mm", "ik_rotation_deg"):
        values[key] = torch.full_like(true_p[..., 0], torch.nan)
    values["ik_position_mm"][subset], values["ik_rotation_deg"][subset] = _ik_errors(
        run, table, structure[subset], true_p[subset], true_r[subset], data.max_joints
    )
    out: dict = {"n_samples": int(index.numel()), "n_end_effectors": int(valid.sum())}
    for key, value in values.items():
        kept = valid & ~torch.isnan(value)
        robot = structure[:, None].expand_as(kept)[kept].tolist()
        families = [data.families[i] for i in robot]
        names = [data.trees[i].name for i in robot]
        v = value[kept]
        out[key] = {"overall": summary(v), "by_family": _by(v, families), "by_robot": _by(v, names)}
    return out


def _ik_errors(
    run: LoadedRun,
    table: StructureTable,
    structure: Tensor,
    true_p: Tensor,
    true_r: Tensor,
    width: int,
    descent_steps: int = DESCENT_STEPS,
) -> tuple[Tensor, Tensor]:
    """(position (B, K) mm, orientation (B, K) degrees) that the run's IK for the full EE
    poses ``true_p`` (B, K, 3), ``true_r`` (B, K, 3, 3) reaches by exact FK (0 past a
    robot's EEs)."""
    predicted = run.ik_spatial_table(
        table, structure, true_p.float(), true_r.float(), width, descent_steps
    )
    flat = table.robots.gather(structure)
    reached = flat_forward_kinematics(flat, flat.node_positions(predicted.double()))
    counts = torch.bincount(flat.ee_graph, minlength=structure.numel())
    rank = torch.arange(flat.ee.numel()) - (torch.cumsum(counts, 0) - counts)[flat.ee_graph]
    ik_p = true_p.clone()
    ik_r = true_r.clone()
    ik_p[flat.ee_graph, rank] = reached.position[flat.ee]
    ik_r[flat.ee_graph, rank] = reached.rotation[flat.ee]
    position = torch.linalg.vector_norm(ik_p - true_p, dim=-1) * 1e3
    return position, rotation_error(true_r, ik_r)[1] * 180.0 / torch.pi


def evaluate_run(
    run_dir: str | Path,
    data_dir: str | Path,
    split: str = "test",
    structures: str = "train",
    out: str | Path | None = None,
) -> dict:
    """Evaluate ``run_dir`` on ``data_dir`` and write the metrics (``RUN/metrics.json``).

    ``structures`` picks the robots: ``train`` (seen in training), ``test`` (held out),
    ``all`` (for a dataset of robots the run never saw, e.g. other joint counts).
    """
    run = load_run(run_dir, device="cpu")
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
    if run.config.stage == "train" and run.spatial:
        metrics.update(spatial_errors(run, data, index))
    elif run.config.stage == "train":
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
    atomic_write_json(target, metrics)
    return metrics
