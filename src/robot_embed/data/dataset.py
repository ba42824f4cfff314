"""Loading a generated dataset into contiguous tensors, after checking every file.

Both layouts (:mod:`.schema`) load into one :class:`RobotDataset`. Nothing is trusted
unread: the manifest's sha256 of every file, the generation named in every shard, the
schema, and the values themselves (finite joint positions and EEs, joint counts that
match the robots, non-empty tables) are checked, and any failure is one
:class:`InputError` that names the file and the fix.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
from torch import Tensor

from robot_embed.data.schema import (
    ADDED_COLUMNS,
    GENERATION_KEY,
    SCHEMAS,
    SPATIAL_STRUCTURES,
    read_manifest,
    regenerate,
    robots_kind,
)
from robot_embed.errors import InputError
from robot_embed.io import sha256_file
from robot_embed.robots.tree import JOINT_TYPES, KinematicTree, loops_from_json, planar_tree

read_manifest = read_manifest  # re-exported: the dataset API reads manifests too


@dataclass
class RobotDataset:
    """A dataset in memory.

    Shapes (S structures, P poses, J = the largest joint count, K = the most EEs):
        families: S family names ("reacher", "arm", ..., "urdf"); n_joints, n_ee: (S,) int64;
        structure_test: (S,) bool, robots held out of training;
        pose_structure: (P,) int64 index into ``trees``; joint_positions: (P, J),
        zero-padded (radians or metres); ee_position: (P, K, 3) metres, the FK of the
        stored joint positions, zero-padded (planar: K = 1, z = 0); ee_quaternion:
        (P, K, 4) (w, x, y, z), ``None`` for the paper's planar reachers (their runs
        predict a position in the plane); pose_test: (P,) bool (8:2 split).
    """

    path: Path
    manifest: dict
    trees: list[KinematicTree]
    families: list[str]
    n_joints: Tensor
    n_ee: Tensor
    structure_test: Tensor
    pose_structure: Tensor
    joint_positions: Tensor
    ee_position: Tensor
    ee_quaternion: Tensor | None
    pose_test: Tensor

    @property
    def layout(self) -> str:
        """The kind of its robots (:func:`~.schema.robots_kind`): ``planar`` or ``spatial``."""
        return robots_kind(self.manifest)

    @property
    def joint_angles(self) -> Tensor:
        """The planar pipeline's name for ``joint_positions``."""
        return self.joint_positions

    @property
    def ee(self) -> Tensor:
        """(P, 2): the primary EE in the plane (planar data)."""
        return self.ee_position[:, 0, :2]

    @property
    def n_poses(self) -> int:
        return int(self.pose_structure.shape[0])

    @property
    def max_joints(self) -> int:
        return int(self.joint_positions.shape[1])

    def pose_indices(self, split: str = "train", structures: str = "train") -> Tensor:
        """Indices of poses in ``split`` (train|test|all) of robots in ``structures``
        (train: seen in training, test: held out, all)."""
        choices = {"train", "test", "all"}
        if split not in choices or structures not in choices:
            raise InputError(f"expected split and structures in {sorted(choices)}")
        keep = torch.ones(self.n_poses, dtype=torch.bool)
        if split != "all":
            keep &= self.pose_test == (split == "test")
        if structures != "all":
            keep &= self.structure_test[self.pose_structure] == (structures == "test")
        return torch.nonzero(keep).squeeze(-1)


def _read_table(path: Path, schema: pa.Schema, root: Path, generation: str | None) -> pa.Table:
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as error:
        raise InputError(f"{path} cannot be read ({error}); {regenerate(root)}") from None
    if schema.equals(SPATIAL_STRUCTURES):  # a column a dataset made before it lacks: empty
        for name, kind in ADDED_COLUMNS.items():
            if name not in table.schema.names:
                empty = "" if kind == pa.string() else []
                table = table.append_column(name, pa.array([empty] * table.num_rows, kind))
    if not table.schema.equals(schema, check_metadata=False):
        raise InputError(f"{path} has an unexpected schema; {regenerate(root)}")
    if generation is not None:
        found = (table.schema.metadata or {}).get(GENERATION_KEY)
        if found != generation.encode():
            raise InputError(f"{path} was made by another generation; {regenerate(root)}")
    if table.num_rows == 0:
        raise InputError(f"{path} is empty; {regenerate(root)}")
    return table


def _flags(values: list[bool]) -> np.ndarray | None:
    """A structure row's per-node flags (``actuated``, ``auxiliary``); ``None`` where empty."""
    return np.asarray(values, dtype=bool) if values else None


def _list_column(table: pa.Table, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (R+1,), values) of a list<…> column."""
    column = table.column(name).combine_chunks()
    offsets = column.offsets.to_numpy()
    return offsets - offsets[0], column.flatten().to_numpy()


def _padded(table: pa.Table, name: str, expected: np.ndarray, width: int, where: Path) -> Tensor:
    """A ragged list<double> column as a zero-padded (R, width) float64 tensor, each row
    checked to hold ``expected[r]`` finite values."""
    offsets, values = _list_column(table, name)
    lengths = np.diff(offsets)
    if not np.array_equal(lengths, expected):
        raise InputError(f"{where}: {name} counts do not match the robots")
    if not np.all(np.isfinite(values)):
        raise InputError(f"{where}: {name} holds NaN or infinite values")
    rows = lengths.shape[0]
    row = np.repeat(np.arange(rows), lengths)
    col = np.arange(values.shape[0]) - np.repeat(offsets[:-1], lengths)
    block = torch.zeros(rows, width, dtype=torch.float64)
    block[_tensor(row), _tensor(col)] = _tensor(values)
    return block


def _tensor(array: np.ndarray) -> Tensor:
    """Arrow hands out read-only buffers; torch wants writable memory."""
    return torch.from_numpy(np.require(array, requirements="W"))


def _is_test(column: pa.ChunkedArray) -> np.ndarray:
    return pc.equal(column, "test").to_numpy(zero_copy_only=False).astype(bool)


def _trees(table: pa.Table, layout: str, where: Path) -> list[KinematicTree]:
    columns = {name: table.column(name).to_pylist() for name in table.column_names}
    trees = []
    for i, sid in enumerate(columns["structure_id"]):
        if sid != i:
            raise InputError(f"{where}: expected structure ids 0..S-1 in order")
        if layout == "planar":
            tree = planar_tree(
                parents=columns["parents"][i],
                link_lengths=columns["link_lengths"][i],
                joint_lower=columns["joint_lower"][i],
                joint_upper=columns["joint_upper"][i],
                link_angles=columns["link_angles"][i],
                name=f"robot_{sid}",
            )
        else:
            types = columns["joint_types"][i]
            if any(t not in JOINT_TYPES for t in types):
                raise InputError(f"{where}: unknown joint type in robot {sid}")
            tree = KinematicTree(
                parents=np.asarray(columns["parents"][i]),
                joint_types=np.asarray([JOINT_TYPES.index(t) for t in types]),
                origin_xyz=np.asarray(columns["origin_xyz"][i]),
                origin_rotation=np.asarray(columns["origin_rotation"][i]),
                axis=np.asarray(columns["axis"][i]),
                joint_lower=np.asarray(columns["joint_lower"][i]),
                joint_upper=np.asarray(columns["joint_upper"][i]),
                mimic_source=np.asarray(columns["mimic_source"][i]),
                mimic_multiplier=np.asarray(columns["mimic_multiplier"][i]),
                mimic_offset=np.asarray(columns["mimic_offset"][i]),
                joint_names=tuple(columns["node_joint_names"][i]),
                link_names=tuple(columns["node_link_names"][i]),
                name=columns["name"][i],
                loops=loops_from_json(columns["loops"][i], str(where)),
                actuated=_flags(columns["actuated"][i]),
                auxiliary=_flags(columns["auxiliary"][i]),
            )
        if tree.n_joints != columns["n_joints"][i]:
            raise InputError(f"{where}: robot {sid} has {tree.n_joints} joints, not n_joints")
        trees.append(tree)
    return trees


def load_dataset(
    path: str | Path, dtype: torch.dtype = torch.float32, verify: bool = True
) -> RobotDataset:
    """Load the dataset at ``path`` into contiguous tensors.

    Checks the schema version, that generation completed, each file's sha256 against the
    manifest (``verify``), each shard's generation, and every value. Shards are copied
    one at a time into preallocated tensors, so the paper-scale set (30M poses) loads in
    well under 2 GB.

    Raises:
        InputError: missing, incomplete, truncated, edited or foreign directories.
    """
    root = Path(path)
    manifest = read_manifest(root)
    if not manifest.get("complete"):
        raise InputError(
            f"{root}: generation did not finish; run `robot-embed generate --out {root}` "
            "to complete it"
        )
    files, layout, generation = manifest["files"], manifest["layout"], manifest["generation"]
    reachers = robots_kind(manifest) == "planar"  # the paper's model learns no rotation
    for name, digest in files.items():
        file = root / name
        if not file.is_file():
            raise InputError(f"{root}: {name} is missing; {regenerate(root)}")
        if verify and sha256_file(file) != digest:
            raise InputError(
                f"{root}: {name} was truncated or edited (sha256 mismatch); {regenerate(root)}"
            )
    structures_schema, poses_schema = SCHEMAS[layout]
    structures = _read_table(root / "structures.parquet", structures_schema, root, None)
    try:
        trees = _trees(structures, layout, root / "structures.parquet")
    except InputError as error:
        raise InputError(f"{error}; {regenerate(root)}") from None
    n_joints = torch.as_tensor([t.n_joints for t in trees])
    n_ee = torch.as_tensor([len(t.end_effectors) for t in trees])
    if layout == "spatial":
        families = [str(f) for f in structures.column("family").to_pylist()]
    else:
        families = ["reacher"] * len(trees)
    structure_test = _tensor(_is_test(structures.column("split_structure")))
    shard_names = sorted(name for name in files if name.startswith("poses/"))
    if not shard_names:
        raise InputError(f"{root}: the manifest lists no pose shards; {regenerate(root)}")
    sizes = [pq.read_metadata(root / name).num_rows for name in shard_names]
    total, width, ees = sum(sizes), int(n_joints.max()), int(n_ee.max())
    pose_structure = torch.empty(total, dtype=torch.int64)
    joint_positions = torch.zeros(total, width, dtype=dtype)
    ee_position = torch.zeros(total, ees, 3, dtype=dtype)
    stored_rotation = layout == "spatial" and not reachers
    ee_quaternion = torch.zeros(total, ees, 4, dtype=dtype) if stored_rotation else None
    pose_test = torch.empty(total, dtype=torch.bool)
    start = 0
    for name, size in zip(shard_names, sizes, strict=True):
        where = root / name
        table = _read_table(where, poses_schema, root, generation)
        rows = slice(start, start + size)
        sid = table.column("structure_id").to_numpy()
        if sid.min() < 0 or sid.max() >= len(trees):
            raise InputError(
                f"{where}: structure ids outside 0..{len(trees) - 1}; {regenerate(root)}"
            )
        pose_structure[rows] = _tensor(sid)
        joints, counts = n_joints.numpy()[sid], n_ee.numpy()[sid]
        if layout == "planar":
            joint_positions[rows] = _padded(table, "joint_angles", joints, width, where).to(dtype)
            xy = np.stack([table.column("ee_x").to_numpy(), table.column("ee_y").to_numpy()], -1)
            if not np.all(np.isfinite(xy)):
                raise InputError(
                    f"{where}: EE positions hold NaN or infinite values; {regenerate(root)}"
                )
            ee_position[rows, 0, :2] = _tensor(xy).to(dtype)
        else:
            joint_positions[rows] = _padded(table, "joint_positions", joints, width, where).to(
                dtype
            )
            xyz = _padded(table, "ee_xyz", 3 * counts, 3 * ees, where)
            ee_position[rows] = xyz.view(size, ees, 3).to(dtype)
            quat = _padded(table, "ee_quat_wxyz", 4 * counts, 4 * ees, where)
            if ee_quaternion is not None:
                ee_quaternion[rows] = quat.view(size, ees, 4).to(dtype)
        pose_test[rows] = _tensor(_is_test(table.column("split")))
        start += size
    return RobotDataset(
        path=root,
        manifest=manifest,
        trees=trees,
        families=families,
        n_joints=n_joints,
        n_ee=n_ee,
        structure_test=structure_test,
        pose_structure=pose_structure,
        joint_positions=joint_positions,
        ee_position=ee_position,
        ee_quaternion=ee_quaternion,
        pose_test=pose_test,
    )
