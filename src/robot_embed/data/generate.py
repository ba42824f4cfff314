"""`robot-embed generate`: the paper's reacher dataset, exact and reproducible.

Layout of a dataset directory (DESIGN.md, "Dataset on disk"):

    manifest.json            schema version, generator config, counts, sha256 per file
    structures.parquet       one row per robot
    poses/part-NNNNN.parquet one row per pose; a shard holds whole robots of one joint count
    urdf/<structure_id>.urdf every robot, loadable by PyBullet

Every shard depends only on the config and its own index (its own seeds, one torch
thread), so the bytes are the same whatever ``workers`` is, and a killed run resumes by
computing the shards that are missing. Each file is written to a temporary name and
renamed into place; ``manifest.json`` says ``complete: true`` only after every shard and
its hash are in.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from torch import Tensor

from robot_embed import __version__
from robot_embed.errors import InputError, check_same_settings
from robot_embed.io import atomic_write, atomic_write_json, sha256_file
from robot_embed.kinematics.collision import self_collides
from robot_embed.kinematics.fk import TreeGroup
from robot_embed.kinematics.ik import (
    BACKENDS,
    IKSettings,
    sample_targets,
    solve_ik,
    workspace_radii,
)
from robot_embed.robots.tree import KinematicTree, reacher
from robot_embed.robots.urdf import write_urdf

SCHEMA_VERSION = 1
#: About this many poses go into one shard.
POSES_PER_SHARD = 250_000

PRESETS: dict[str, dict[str, int]] = {
    "quick": {"robots_per_joint": 200, "poses_per_robot": 500},
    "paper": {"robots_per_joint": 1000, "poses_per_robot": 10_000},
}

STRUCTURE_SCHEMA = pa.schema(
    [
        ("structure_id", pa.int64()),
        ("n_joints", pa.int64()),
        ("parents", pa.list_(pa.int64())),
        ("link_lengths", pa.list_(pa.float64())),
        ("link_angles", pa.list_(pa.float64())),
        ("joint_lower", pa.list_(pa.float64())),
        ("joint_upper", pa.list_(pa.float64())),
        ("split_structure", pa.string()),
    ]
)
POSE_SCHEMA = pa.schema(
    [
        ("structure_id", pa.int64()),
        ("joint_angles", pa.list_(pa.float64())),
        ("ee_x", pa.float64()),
        ("ee_y", pa.float64()),
        ("split", pa.string()),
    ]
)


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that determines a dataset's bytes (``workers`` does not)."""

    joints: tuple[int, ...] = (2, 3, 4)
    robots_per_joint: int = 200
    poses_per_robot: int = 500
    link_length: tuple[float, float] = (0.1, 0.4)
    joint_limit_deg: float = 170.0
    ik: str = "native"
    seed: int = 0
    test_fraction: float = 0.2
    heldout_robot_fraction: float = 0.1
    tolerance: float = 1e-6
    capsule_radius: float = 0.01
    schema_version: int = field(default=SCHEMA_VERSION)

    def __post_init__(self) -> None:
        if not self.joints or min(self.joints) < 1:
            raise InputError(f"expected joint counts >= 1 (got {list(self.joints)})")
        if self.robots_per_joint < 1 or self.poses_per_robot < 1:
            raise InputError("expected --robots-per-joint and --poses-per-robot >= 1")
        low, high = self.link_length
        if not 0 < low <= high:
            raise InputError(
                f"expected --link-length LOW:HIGH with 0 < LOW <= HIGH (got {low}:{high})"
            )
        if not 0 < self.joint_limit_deg <= 180:
            raise InputError(
                f"expected a joint limit in (0, 180] degrees (got {self.joint_limit_deg})"
            )
        if self.ik not in BACKENDS:
            raise InputError(f"unknown --ik {self.ik!r}; expected one of {', '.join(BACKENDS)}")
        for name in ("test_fraction", "heldout_robot_fraction"):
            if not 0 <= getattr(self, name) < 1:
                raise InputError(f"expected --{name.replace('_', '-')} in [0, 1)")
        if self.tolerance <= 0 or self.capsule_radius < 0:
            raise InputError("expected a tolerance > 0 and a capsule radius >= 0")

    def to_json(self) -> dict:
        payload = asdict(self)
        payload["joints"] = list(self.joints)
        payload["link_length"] = list(self.link_length)
        return payload

    @classmethod
    def from_json(cls, payload: dict) -> GenerateConfig:
        data = dict(payload)
        data["joints"] = tuple(data["joints"])
        data["link_length"] = tuple(data["link_length"])
        return cls(**data)


@dataclass(frozen=True)
class Shard:
    index: int
    n_joints: int
    structure_ids: tuple[int, ...]

    @property
    def filename(self) -> str:
        return f"poses/part-{self.index:05d}.parquet"


def make_structures(config: GenerateConfig) -> tuple[list[KinematicTree], np.ndarray]:
    """The robots (ids 0..S-1, joint counts in order) and their ``split_structure``."""
    rng = np.random.default_rng([config.seed, 0])
    limit = math.radians(config.joint_limit_deg)
    trees: list[KinematicTree] = []
    for n in config.joints:
        lengths = rng.uniform(*config.link_length, size=(config.robots_per_joint, n))
        trees += [
            reacher(row, limit, name=f"reacher{n}_{len(trees) + k}")
            for k, row in enumerate(lengths)
        ]
    heldout = rng.random(len(trees)) < config.heldout_robot_fraction
    return trees, np.where(heldout, "test", "train")


def plan_shards(config: GenerateConfig) -> list[Shard]:
    per_shard = max(1, POSES_PER_SHARD // config.poses_per_robot)
    shards: list[Shard] = []
    start = 0
    for n in config.joints:
        ids = range(start, start + config.robots_per_joint)
        for offset in range(0, config.robots_per_joint, per_shard):
            chunk = tuple(ids[offset : offset + per_shard])
            shards.append(Shard(len(shards), n, chunk))
        start += config.robots_per_joint
    return shards


def structures_table(trees: list[KinematicTree], split: np.ndarray) -> pa.Table:
    return pa.table(
        {
            "structure_id": np.arange(len(trees), dtype=np.int64),
            "n_joints": np.asarray([t.n_joints for t in trees], dtype=np.int64),
            "parents": [t.parents.tolist() for t in trees],
            "link_lengths": [t.link_lengths.tolist() for t in trees],
            "link_angles": [t.link_angles.tolist() for t in trees],
            "joint_lower": [t.joint_lower.tolist() for t in trees],
            "joint_upper": [t.joint_upper.tolist() for t in trees],
            "split_structure": split.tolist(),
        },
        schema=STRUCTURE_SCHEMA,
    )


def accept_poses(
    group: TreeGroup, robot: Tensor, targets: Tensor, joint_angles: Tensor, config: GenerateConfig
) -> tuple[Tensor, Tensor]:
    """The acceptance rule: FK within tolerance of the target, inside the joint limits (the
    angles already wrapped), and no two non-adjacent links in collision.

    Returns (kept (B,) bool, EE (B, 2) = FK of ``joint_angles``).
    """
    positions = group.positions(robot, joint_angles)
    ee = positions[:, group.ee]
    q_nodes = group.node_angles(joint_angles)
    within = ((q_nodes >= group.lower[robot]) & (q_nodes <= group.upper[robot])).all(-1)
    kept = (
        (torch.linalg.vector_norm(ee - targets, dim=-1) <= config.tolerance)
        & within
        & ~self_collides(positions, group.trees[0].parents, config.capsule_radius)
    )
    return kept, ee


def generate_poses(
    trees: list[KinematicTree], config: GenerateConfig, shard_index: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exactly ``poses_per_robot`` kept poses for each tree (all of one topology).

    Returns (robot index (P,), joint angles (P, J), EE (P, 2)), robots in order.
    """
    group = TreeGroup.from_trees(trees)
    generator = torch.Generator().manual_seed(config.seed * 1_000_003 + shard_index)
    settings = IKSettings(tolerance=config.tolerance)
    r_min, r_max = workspace_radii(group, generator)
    need = np.full(len(trees), config.poses_per_robot)
    kept: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    oversample = 1.15
    for _ in range(100):
        if not need.any():
            break
        counts = np.ceil(need * oversample).astype(np.int64) + (need > 0)
        robot = torch.repeat_interleave(torch.arange(len(trees)), torch.as_tensor(counts))
        targets = sample_targets(r_min[robot], r_max[robot], generator)
        result = solve_ik(group, robot, targets, generator, settings, backend=config.ik)
        ok_t, ee = accept_poses(group, robot, targets, result.joint_angles, config)
        ok = ok_t.numpy()
        robot_np = robot.numpy()
        # Keep the first `need[r]` good poses of each robot, in sampling order.
        ok_before = np.concatenate([[0], np.cumsum(ok)])
        block_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = ok_before[:-1] - ok_before[block_start][robot_np]  # good poses before, per robot
        take = ok & (rank < need[robot_np])
        kept.append((robot_np[take], result.joint_angles.numpy()[take], ee.numpy()[take]))
        need -= np.bincount(robot_np[take], minlength=len(trees))
        oversample = min(4.0, oversample * 1.5)
    if need.any():
        bad = int(np.flatnonzero(need)[0])
        raise RuntimeError(f"IK could not fill robot {trees[bad].name}; is its workspace empty?")
    robot = np.concatenate([k[0] for k in kept])
    order = np.argsort(robot, kind="stable")
    return (
        robot[order],
        np.concatenate([k[1] for k in kept])[order],
        np.concatenate([k[2] for k in kept])[order],
    )


def build_shard(config: GenerateConfig, shard: Shard, trees: list[KinematicTree]) -> pa.Table:
    robot, angles, ee = generate_poses(trees, config, shard.index)
    split_rng = np.random.default_rng([config.seed, 1, shard.index])
    split = np.where(split_rng.random(robot.shape[0]) < config.test_fraction, "test", "train")
    ids = np.asarray(shard.structure_ids, dtype=np.int64)[robot]
    offsets = np.arange(0, angles.size + 1, angles.shape[1], dtype=np.int32)
    joint_angles = pa.ListArray.from_arrays(pa.array(offsets), pa.array(angles.reshape(-1)))
    return pa.table(
        {
            "structure_id": ids,
            "joint_angles": joint_angles,
            "ee_x": ee[:, 0],
            "ee_y": ee[:, 1],
            "split": split.tolist(),
        },
        schema=POSE_SCHEMA,
    )


def _write_table(table: pa.Table, path: Path) -> None:
    atomic_write(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))


def _run_shard(args: tuple[GenerateConfig, Shard, list[KinematicTree], str]) -> tuple[int, int]:
    """Worker entry point: build one shard and write it atomically."""
    config, shard, trees, out = args
    torch.set_num_threads(1)  # bytes must not depend on thread count
    table = build_shard(config, shard, trees)
    _write_table(table, Path(out) / shard.filename)
    return shard.index, table.num_rows


def check_output_dir(out: Path, config: GenerateConfig) -> None:
    manifest_path = out / "manifest.json"
    if manifest_path.exists():
        from robot_embed.data.dataset import read_manifest

        manifest = read_manifest(out)
        try:
            previous = GenerateConfig.from_json(manifest["config"])
        except (KeyError, TypeError, InputError):
            raise InputError(
                f"{out} holds a dataset this version cannot read; choose another --out"
            ) from None
        check_same_settings(
            out,
            config.to_json(),
            previous.to_json(),
            "generated",
            "choose another --out or delete it",
        )
    elif out.exists() and any(out.iterdir()):
        raise InputError(f"{out} exists and is not a robot-embed dataset; choose another --out")


def generate_dataset(
    out: str | Path,
    config: GenerateConfig,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Generate (or finish) the dataset at ``out``; returns the manifest.

    ``progress(shards_done, poses_in_shard)`` is called as shards complete.
    """
    out = Path(out)
    if workers < 1:
        raise InputError(f"expected --workers >= 1 (got {workers})")
    check_output_dir(out, config)
    trees, split = make_structures(config)
    shards = plan_shards(config)
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "package_version": __version__,
        "config": config.to_json(),
        "complete": False,
        "n_structures": len(trees),
        "n_shards": len(shards),
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "manifest.json", manifest)
    _write_table(structures_table(trees, split), out / "structures.parquet")
    for i, tree in enumerate(trees):
        path = out / "urdf" / f"{i}.urdf"
        if not path.exists():
            write_urdf(tree, path, config.capsule_radius)
    todo = [s for s in shards if not (out / s.filename).exists()]
    if progress is not None:
        for _ in range(len(shards) - len(todo)):
            progress(1, 0)
    jobs = [(config, shard, [trees[i] for i in shard.structure_ids], str(out)) for shard in todo]
    if workers == 1 or len(jobs) <= 1:
        threads = torch.get_num_threads()
        try:
            for job in jobs:
                _, rows = _run_shard(job)
                if progress is not None:
                    progress(1, rows)
        finally:
            torch.set_num_threads(threads)
    else:
        context = get_context("spawn")
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=context) as pool:
            for _, rows in pool.map(_run_shard, jobs):
                if progress is not None:
                    progress(1, rows)
    counts: dict[str, int] = {}
    files = {"structures.parquet": sha256_file(out / "structures.parquet")}
    for shard in shards:
        files[shard.filename] = sha256_file(out / shard.filename)
        rows = pq.read_metadata(out / shard.filename).num_rows
        counts[str(shard.n_joints)] = counts.get(str(shard.n_joints), 0) + rows
    for i in range(len(trees)):
        files[f"urdf/{i}.urdf"] = sha256_file(out / "urdf" / f"{i}.urdf")
    manifest.update(
        complete=True,
        files=files,
        poses_per_joint_count=counts,
        n_poses=sum(counts.values()),
        robots_per_joint_count={str(n): config.robots_per_joint for n in config.joints},
        heldout_structures=int((split == "test").sum()),
    )
    atomic_write_json(out / "manifest.json", manifest)
    return manifest


def cpu_count() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
