"""`robot-embed generate`: datasets of robots and their poses, exact and reproducible.

Layout of a dataset directory (see :mod:`.schema`)::

    manifest.json            schema, generator config, generation id, sha256 per file
    structures.parquet       one row per robot
    poses/part-NNNNN.parquet one row per pose; a shard holds whole robots of one size
    urdf/<structure_id>.urdf every robot, loadable by PyBullet and Pinocchio
    mjcf/<structure_id>.xml  every closed chain with its loops, actuators and rest pose
                             (URDF holds its spanning tree alone), loadable by MuJoCo

Every shard depends only on the config and its own index (its own seeds, one torch
thread), so the bytes are the same whatever ``workers`` is. The manifest is a journal:
each shard's sha256 enters it as the shard lands, and a rerun trusts a shard only if its
bytes hash to the journal's entry and its metadata names this generation; anything else
(a truncated, edited or foreign shard, a URDF edited by hand) is made again. So a killed
run resumes without losing or duplicating work, and a damaged dataset is repaired to the
same bytes as a clean run. Every write is a temporary file renamed into place, and
``complete: true`` appears only once every file is in and verified.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from robot_embed import __version__
from robot_embed.config.data import GenerateConfig
from robot_embed.data.poses import Poses, acceptance_rate, generate_poses, per_robot_acceptance
from robot_embed.data.schema import (
    GENERATION_KEY,
    MANIFEST,
    SCHEMA_VERSION,
    SCHEMAS,
    generation_id,
    read_manifest,
)
from robot_embed.data.workers import run_parallel
from robot_embed.errors import InputError, check_same_settings
from robot_embed.io import atomic_write_bytes, atomic_write_json, sha256_file
from robot_embed.kinematics.collision import checked_links
from robot_embed.kinematics.loops import rest_positions
from robot_embed.kinematics.table import tree_groups
from robot_embed.robots.families import sample_family, sample_reachers
from robot_embed.robots.files import read_robot
from robot_embed.robots.mjcf import to_mjcf
from robot_embed.robots.real import robot_label
from robot_embed.robots.tree import JOINT_TYPES, PRISMATIC, KinematicTree, loops_json, printable
from robot_embed.robots.urdf import read_urdf_bytes, to_urdf
from robot_embed.seeds import mixed_seed, stream_seed

#: About this many poses go into one shard.
POSES_PER_SHARD = 250_000
#: The shard metadata key of a closed-chain shard's count of inputs that did not assemble.
UNASSEMBLED_KEY = b"robot_embed.unassembled"
#: A request whose pilot keeps fewer poses than this is refused before any work.
MIN_ACCEPTANCE = 0.005
#: Random spatial robots are redrawn until this share of their uniform poses is kept.
MIN_ROBOT_ACCEPTANCE = 0.05
_SCREEN_ROUNDS = 20
_ATTEMPTS = 3

__all__ = ["GenerateConfig", "check_bounded", "generate_dataset"]


@dataclass(frozen=True)
class Shard:
    index: int
    label: str
    structure_ids: tuple[int, ...]

    @property
    def filename(self) -> str:
        return f"poses/part-{self.index:05d}.parquet"


# ---------------------------------------------------------------------- robots
def urdf_sources(config: GenerateConfig) -> dict[str, str]:
    """sha256 of each of the user's URDF files (they are part of the generation)."""
    return {path: _sha256(read_urdf_bytes(path)) for path in config.urdf}


def make_structures(
    config: GenerateConfig,
) -> tuple[list[KinematicTree], np.ndarray, list[str], list[str]]:
    """The robots (ids 0..S-1, groups in order), their ``split_structure``, the label of
    each robot's group (its shard key) and each robot's family."""
    rng = np.random.default_rng([config.seed, 0])
    trees: list[KinematicTree] = []
    labels: list[str] = []
    families: list[str] = []
    if config.family == "urdf":  # named by their files: URDF robot names repeat ("physics")
        trees = [
            dataclasses.replace(read_robot(path, config.ee), name=robot_label(path))
            for path in config.urdf
        ]
        labels = ["urdf"] * len(trees)
        families = ["urdf"] * len(trees)
    for family, size, label in config.groups():
        count = config.robots_per_joint
        if family == "reacher":
            assert config.link_length is not None and config.joint_limit_deg is not None
            limit = math.radians(config.joint_limit_deg)
            trees += sample_reachers(size, count, rng, config.link_length, limit, len(trees))
        else:
            trees += _screened(config, family, size, count, rng, len(trees))
        labels += [label] * count
        families += [family] * count
    heldout = rng.random(len(trees)) < config.heldout_robot_fraction
    return trees, np.where(heldout, "test", "train"), labels, families


def check_bounded(config: GenerateConfig) -> None:
    """Refuse a user's robot whose poses cannot be drawn uniformly: a prismatic joint
    without a bounded stroke (a URDF's ``lower > upper`` reads as no limit). The library
    itself draws such a stroke within ±``UNBOUNDED_STROKE`` (the spatial study's real
    robots: the 2-D biped's world rail)."""
    for path in config.urdf:
        tree = read_robot(path, config.ee)
        stroke = tree.joint_upper - tree.joint_lower
        unbounded = np.flatnonzero((tree.joint_types == PRISMATIC) & ~np.isfinite(stroke))
        if unbounded.size:
            name = printable(tree.joint_names[unbounded[0]])
            raise InputError(
                f"{path}: prismatic joint '{name}' has no bounded stroke to draw poses from; "
                "give it a bounded range (URDF: <limit lower=... upper=...>, lower < upper; "
                "MJCF: range=... on a limited joint)"
            )


def _screened(
    config: GenerateConfig,
    family: str,
    size: int,
    count: int,
    rng: np.random.Generator,
    first_id: int,
) -> list[KinematicTree]:
    """``count`` robots of a random spatial ``family``, each design redrawn until the
    acceptance rule keeps at least :data:`MIN_ROBOT_ACCEPTANCE` of its uniform poses
    (a random arm can fold its flange back onto its base, a pose in two colliding)."""
    stream = mixed_seed(config.seed, 4, size, len(family), first_id)
    generator = torch.Generator().manual_seed(stream)
    robots = sample_family(family, size, count, rng, first_id)
    for _ in range(_SCREEN_ROUNDS):
        rates = per_robot_acceptance(robots, config, generator)
        bad = np.flatnonzero(rates < MIN_ROBOT_ACCEPTANCE)
        if bad.size == 0:
            return robots
        for k in bad:
            robots[k] = sample_family(family, size, 1, rng, first_id + int(k))[0]
    sized = "" if config.family == "linkage" else f" of size {size}"
    raise InputError(
        f"the {family} family draws robots{sized} whose poses collide at capsule "
        f"radius {config.capsule_radius:g} m; use a smaller --capsule-radius"
    )


def plan_shards(config: GenerateConfig, labels: list[str] | None = None) -> list[Shard]:
    """Shards of whole robots of one group each, about :data:`POSES_PER_SHARD` poses."""
    if labels is None:
        if config.family == "urdf":
            labels = ["urdf"] * len(config.urdf)
        else:
            labels = [g[2] for g in config.groups() for _ in range(config.robots_per_joint)]
    per_shard = max(1, POSES_PER_SHARD // config.poses_per_robot)
    shards: list[Shard] = []
    start = 0
    while start < len(labels):
        end = start
        while end < len(labels) and labels[end] == labels[start] and end - start < per_shard:
            end += 1
        shards.append(Shard(len(shards), labels[start], tuple(range(start, end))))
        start = end
    return shards


def structures_table(
    trees: list[KinematicTree], split: np.ndarray, families: list[str]
) -> pa.Table:
    """The structures table of ``trees``: one schema for every robot, the paper's planar
    reachers too (the schema orders the columns)."""
    columns: dict = {
        "structure_id": np.arange(len(trees), dtype=np.int64),
        "n_joints": np.asarray([t.n_joints for t in trees], dtype=np.int64),
        "parents": [t.parents.tolist() for t in trees],
        "joint_lower": [t.joint_lower.tolist() for t in trees],
        "joint_upper": [t.joint_upper.tolist() for t in trees],
        "split_structure": split.tolist(),
    }
    columns |= {
        "name": [t.name for t in trees],
        "family": families,
        "joint_types": [[JOINT_TYPES[k] for k in t.joint_types] for t in trees],
        "node_joint_names": [list(t.joint_names) for t in trees],
        "node_link_names": [list(t.link_names) for t in trees],
        "joint_names": [list(t.dof_names) for t in trees],
        "ee_links": [list(t.ee_links) for t in trees],
        "origin_xyz": [t.origin_xyz.reshape(-1).tolist() for t in trees],
        "origin_rotation": [t.origin_rotation.reshape(-1).tolist() for t in trees],
        "axis": [t.axis.reshape(-1).tolist() for t in trees],
        "mimic_source": [t.mimic_source.tolist() for t in trees],
        "mimic_multiplier": [t.mimic_multiplier.tolist() for t in trees],
        "mimic_offset": [t.mimic_offset.tolist() for t in trees],
        "loops": [loops_json(t.loops) for t in trees],
        "actuated": [[] if t.actuated is None else t.actuated.tolist() for t in trees],
        "auxiliary": [[] if t.auxiliary is None else t.auxiliary.tolist() for t in trees],
    }
    return pa.table(columns, schema=SCHEMAS["spatial"][0])


# ---------------------------------------------------------------------- shards
def _list_array(values: np.ndarray) -> pa.ListArray:
    """(R, W) → a list<double> column of R rows of W values."""
    flat = values.reshape(values.shape[0], -1)
    offsets = np.arange(0, flat.size + 1, max(flat.shape[1], 1), dtype=np.int32)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat.reshape(-1)))


def shard_poses(config: GenerateConfig, shard: Shard, trees: list[KinematicTree]) -> Poses:
    """The kept poses of a shard's robots: one group per topology, each with its own
    generator, results in robot order."""
    groups = tree_groups(trees)
    parts: list[tuple[np.ndarray, Poses]] = []
    for g, (members, group) in enumerate(groups):
        if len(groups) == 1 and not config.spatial:  # the planar shards' own formula
            seed = stream_seed(config.seed, "shard", shard.index)
        else:
            seed = mixed_seed(config.seed, 2, shard.index, g)
        generator = torch.Generator().manual_seed(seed)
        parts.append((np.asarray(members), generate_poses(group, config, generator)))
    robot = np.concatenate([members[p.robot] for members, p in parts])
    if len(parts) == 1:
        return dataclasses.replace(parts[0][1], robot=robot)
    order = np.argsort(robot, kind="stable")
    width = max(p.joint_positions.shape[1] for _, p in parts)
    ees = max(p.ee_position.shape[1] for _, p in parts)

    def padded(key: str, shape: tuple[int, ...]) -> np.ndarray:
        blocks = []
        for _, p in parts:
            value = getattr(p, key)
            block = np.full((value.shape[0], *shape), np.nan)
            block[(slice(None), *(slice(0, s) for s in value.shape[1:]))] = value
            blocks.append(block)
        return np.concatenate(blocks)[order]

    return Poses(
        robot[order],
        padded("joint_positions", (width,)),
        padded("ee_position", (ees, 3)),
        padded("ee_quaternion", (ees, 4)),
        sum(p.unassembled for _, p in parts),
    )


def build_shard(
    config: GenerateConfig, shard: Shard, trees: list[KinematicTree], generation: str
) -> pa.Table:
    poses = shard_poses(config, shard, trees)
    split_rng = np.random.default_rng([config.seed, 1, shard.index])
    split = np.where(split_rng.random(poses.robot.shape[0]) < config.test_fraction, "test", "train")
    columns: dict = {
        "structure_id": np.asarray(shard.structure_ids, dtype=np.int64)[poses.robot],
        "split": split.tolist(),
    }
    joints = np.asarray([t.n_joints for t in trees])[poses.robot]
    ees = np.asarray([len(t.end_effectors) for t in trees])[poses.robot]
    columns["joint_positions"] = _ragged(poses.joint_positions, joints, 1)
    columns["ee_xyz"] = _ragged(poses.ee_position, ees, 3)
    columns["ee_quat_wxyz"] = _ragged(poses.ee_quaternion, ees, 4)
    _, schema = SCHEMAS["spatial"]
    metadata = {GENERATION_KEY: generation.encode()}
    if any(t.loops for t in trees):  # how many drawn inputs did not assemble
        metadata[UNASSEMBLED_KEY] = str(poses.unassembled).encode()
    return pa.table(columns, schema=schema.with_metadata(metadata))


def _ragged(values: np.ndarray, counts: np.ndarray, width: int) -> pa.ListArray:
    """Rows of ``values`` (R, C[, width]) cut to ``counts[r]`` entries each, as list<double>."""
    flat = values.reshape(values.shape[0], -1)
    if np.all(counts * width == flat.shape[1]):
        return _list_array(flat)
    keep = np.arange(flat.shape[1])[None, :] < (counts * width)[:, None]
    offsets = np.concatenate([[0], np.cumsum(counts * width)]).astype(np.int32)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat[keep]))


def _write_table(table: pa.Table, path: Path) -> str:
    """Write ``table`` atomically; returns the sha256 of the bytes written."""
    data = _table_bytes(table)
    atomic_write_bytes(path, data)
    return _sha256(data)


def _run_shard(
    args: tuple[GenerateConfig, Shard, list[KinematicTree], str, str],
) -> tuple[int, int, str]:
    """Worker entry point: build one shard and write it atomically; (index, rows, sha256)."""
    config, shard, trees, out, generation = args
    torch.set_num_threads(1)  # bytes must not depend on thread count
    table = build_shard(config, shard, trees, generation)
    return shard.index, table.num_rows, _write_table(table, Path(out) / shard.filename)


def shard_is_good(path: Path, digest: str | None, generation: str) -> bool:
    """The shard's bytes hash to the journal's ``digest`` and it names ``generation``."""
    if digest is None or not path.is_file():
        return False
    try:
        if sha256_file(path) != digest:
            return False
        metadata = pq.read_metadata(path).metadata or {}
    except (OSError, pa.ArrowException):
        return False
    return metadata.get(GENERATION_KEY) == generation.encode()


# ---------------------------------------------------------------------- the directory
def check_output_dir(out: Path, config: GenerateConfig) -> dict | None:
    """The manifest of a dataset at ``out`` made with the same settings (``None`` for a new
    folder); refuses a folder of another kind or another generation."""
    if (out / MANIFEST).exists():
        manifest = read_manifest(out)
        if manifest["schema_version"] != SCHEMA_VERSION:  # its shards are of another schema
            raise InputError(
                f"{out} is a schema-{manifest['schema_version']} dataset: it reads as it is, "
                f"but this version writes schema {SCHEMA_VERSION}; to repair or extend it, "
                "generate the same settings into a new --out"
            )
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
            "choose another --out, or rerun with only --out to repair it with its own settings",
        )
        return manifest
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out} exists and is not a robot-embed dataset; choose another --out")
    return None


def stored_config(out: Path) -> GenerateConfig:
    """The config a dataset at ``out`` was generated with (to repair or finish it)."""
    manifest = read_manifest(out)
    try:
        return GenerateConfig.from_json(manifest["config"])
    except (KeyError, TypeError, InputError):
        raise InputError(f"{out} holds a dataset this version cannot read") from None


def check_feasible(config: GenerateConfig, trees: list[KinematicTree], labels: list[str]) -> None:
    """Refuse, before any write, a request whose poses the acceptance rule cannot fill:
    a pilot of 256 candidates on up to 4 robots of each size (its own generator)."""
    generator = torch.Generator().manual_seed(mixed_seed(config.seed, 3))
    for label in dict.fromkeys(labels):
        members = [i for i, s in enumerate(labels) if s == label][:4]
        for _, group in tree_groups([trees[i] for i in members]):
            rate = acceptance_rate(group, config, generator)
            if rate < MIN_ACCEPTANCE:
                what = group.trees[0].name
                raise InputError(
                    f"{what}: only {100 * rate:.2f}% of candidate poses pass the acceptance "
                    f"rule (IK within {config.tolerance:g} m, joint limits, no self-collision "
                    f"at capsule radius {config.capsule_radius:g} m); use fewer joints or a "
                    "smaller --capsule-radius"
                )


def generate_dataset(
    out: str | Path,
    config: GenerateConfig | None = None,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Generate, finish or repair the dataset at ``out``; returns the manifest.

    ``config=None`` reuses the settings of the dataset already at ``out``.
    ``progress(shards_done, poses_in_shard)`` is called as shards complete.
    """
    out = Path(out)
    if not isinstance(workers, int) or workers < 1:
        raise InputError(f"expected --workers >= 1 (got {workers})")
    config = config or stored_config(out)
    previous = check_output_dir(out, config)
    existed = out.exists()
    try:
        return _generate(out, config, previous, workers, progress)
    except OSError:  # a full disk, a lost mount: what is written resumes
        raise
    except Exception:
        if previous is None:  # a new dataset that failed: nothing half-written stays
            shutil.rmtree(out, ignore_errors=True)
            if existed:
                out.mkdir()
        raise


def generate_with_bar(out: Path, config: GenerateConfig, workers: int) -> dict:
    """:func:`generate_dataset` with a progress bar (`robot-embed generate`), drawn on a
    terminal only and once the work starts: a refusal is one line alone."""
    from tqdm import tqdm

    check_output_dir(out, config)
    check_bounded(config)
    bar: tqdm | None = None
    poses = 0

    def progress(shards: int, rows: int) -> None:
        nonlocal bar, poses
        if bar is None:
            bar = tqdm(total=len(plan_shards(config)), desc="generate", unit="shard", disable=None)
        poses += rows
        bar.update(shards)
        bar.set_postfix(poses=poses)

    try:
        return generate_dataset(out, config, workers, progress)
    finally:
        if bar is not None:
            bar.close()


def _generate(
    out: Path,
    config: GenerateConfig,
    previous: dict | None,
    workers: int,
    progress: Callable[[int, int], None] | None,
) -> dict:
    """:func:`generate_dataset` past its checks of the request and of ``out``."""
    sources = urdf_sources(config)
    generation = generation_id(config.to_json(), sources)
    trees, split, labels, families = make_structures(config)
    shards = plan_shards(config, labels)
    if previous is None:
        check_feasible(config, trees, labels)  # an impossible request writes nothing
    journal: dict[str, str] = dict(previous["files"]) if previous else {}
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "package_version": __version__,
        "config": config.to_json(),
        "layout": "spatial",  # every robot, the paper's reachers too (older: "planar")
        "generation": generation,
        "sources": sources,
        "complete": False,
        "n_structures": len(trees),
        "n_shards": len(shards),
        "max_nodes": max(t.n_nodes for t in trees),
        "max_joints": max(t.n_joints for t in trees),
        "max_end_effectors": max(len(t.end_effectors) for t in trees),
        "closed_chains": sum(bool(t.loops) for t in trees),
        "files": journal,
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / MANIFEST, manifest)
    static = {"structures.parquet": _table_bytes(structures_table(trees, split, families))}
    static.update(
        {f"urdf/{i}.urdf": to_urdf(t, config.capsule_radius).encode() for i, t in enumerate(trees)}
    )
    closed = [i for i, t in enumerate(trees) if t.loops]  # URDF cannot say a loop: MJCF can
    links = checked_links([trees[i] for i in closed], config.capsule_radius)
    static.update(
        {
            f"mjcf/{i}.xml": to_mjcf(
                trees[i], config.capsule_radius, rest_positions(trees[i]), pairs
            ).encode()
            for i, pairs in zip(closed, links, strict=True)
        }
    )
    for name, data in static.items():
        path = out / name
        if not (path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data):
            atomic_write_bytes(path, data)
        journal[name] = _sha256(data)
    todo = [
        s
        for s in shards
        if not shard_is_good(out / s.filename, journal.get(s.filename), generation)
    ]
    if progress is not None:
        progress(len(shards) - len(todo), 0)
    for attempt in range(_ATTEMPTS + 1):
        if not todo:
            break
        if attempt == _ATTEMPTS:
            raise InputError(
                f"{out}: shards keep changing while generating; is another generate writing here?"
            )
        for shard in todo:
            journal.pop(shard.filename, None)
        jobs = [
            (config, s, [trees[i] for i in s.structure_ids], str(out), generation) for s in todo
        ]
        for index, rows, digest in _run(jobs, workers):
            journal[shards[index].filename] = digest
            atomic_write_json(out / MANIFEST, manifest)
            if progress is not None and attempt == 0:
                progress(1, rows)
        # A shard replaced behind our back (an orphan of another run) fails this check.
        todo = [
            s
            for s in todo
            if not shard_is_good(out / s.filename, journal.get(s.filename), generation)
        ]
    counts: dict[str, int] = {}
    unassembled = 0
    for shard in shards:
        metadata = pq.read_metadata(out / shard.filename)
        counts[shard.label] = counts.get(shard.label, 0) + metadata.num_rows
        unassembled += int((metadata.metadata or {}).get(UNASSEMBLED_KEY, b"0"))
    if manifest["closed_chains"]:
        manifest["unassembled_dropped"] = unassembled
    manifest.update(
        complete=True,
        poses_per_size=counts,
        n_poses=sum(counts.values()),
        robots_per_size={label: labels.count(label) for label in dict.fromkeys(labels)},
        heldout_structures=int((split == "test").sum()),
    )
    atomic_write_json(out / MANIFEST, manifest)
    return manifest


def _run(jobs: list, workers: int) -> Iterator[tuple[int, int, str]]:
    if workers == 1 or len(jobs) <= 1:
        threads = torch.get_num_threads()
        try:
            for job in jobs:
                yield _run_shard(job)
        finally:
            torch.set_num_threads(threads)
        return
    yield from run_parallel(_run_shard, jobs, min(workers, len(jobs)))


def _table_bytes(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue().to_pybytes()


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def cpu_count() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
