"""Loading a generated dataset into contiguous tensors, after checking every file."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
from torch import Tensor

from robot_embed.data.generate import POSE_SCHEMA, SCHEMA_VERSION, STRUCTURE_SCHEMA
from robot_embed.errors import InputError
from robot_embed.io import sha256_file
from robot_embed.robots.tree import KinematicTree

_REGENERATE = "regenerate it with `robot-embed generate --out DIR`"


def read_manifest(path: str | Path) -> dict:
    """The manifest of dataset directory ``path``, or a clear :class:`InputError`."""
    path = Path(path)
    manifest_path = path / "manifest.json"
    if not path.is_dir():
        raise InputError(f"{path}: no such dataset directory; {_REGENERATE}")
    if not manifest_path.is_file():
        raise InputError(f"{path} is not a robot-embed dataset (no manifest.json); {_REGENERATE}")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise InputError(f"{manifest_path} is not valid JSON; {_REGENERATE}") from None
    if not isinstance(manifest, dict) or "schema_version" not in manifest:
        raise InputError(f"{path} is not a robot-embed dataset (foreign manifest); {_REGENERATE}")
    if manifest["schema_version"] != SCHEMA_VERSION:
        raise InputError(
            f"{path} has dataset schema {manifest['schema_version']}, this robot-embed reads "
            f"{SCHEMA_VERSION}; {_REGENERATE}"
        )
    return manifest


@dataclass
class RobotDataset:
    """A dataset in memory.

    Shapes (S structures, P poses, J = the largest joint count):
        n_joints: (S,) int64; structure_test: (S,) bool, robots held out of training;
        pose_structure: (P,) int64 index into ``trees``; joint_angles: (P, J), zero-padded;
        ee: (P, 2) metres, the FK of the stored angles; pose_test: (P,) bool (8:2 split).
    """

    path: Path
    manifest: dict
    trees: list[KinematicTree]
    n_joints: Tensor
    structure_test: Tensor
    pose_structure: Tensor
    joint_angles: Tensor
    ee: Tensor
    pose_test: Tensor

    @property
    def n_poses(self) -> int:
        return int(self.pose_structure.shape[0])

    @property
    def max_joints(self) -> int:
        return int(self.joint_angles.shape[1])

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


def _read_table(path: Path, schema: pa.Schema, root: Path) -> pa.Table:
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as error:
        raise InputError(f"{path} cannot be read ({error}); {_REGENERATE}") from None
    if not table.schema.equals(schema, check_metadata=False):
        raise InputError(f"{path} has an unexpected schema; {_REGENERATE}")
    return table


def _list_column(table: pa.Table, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (R+1,), values) of a list<…> column."""
    column = table.column(name).combine_chunks()
    offsets = column.offsets.to_numpy()
    return offsets - offsets[0], column.flatten().to_numpy()


def _tensor(array: np.ndarray) -> Tensor:
    """Arrow hands out read-only buffers; torch wants writable memory."""
    return torch.from_numpy(np.require(array, requirements="W"))


def _is_test(column: pa.ChunkedArray) -> np.ndarray:
    return pc.equal(column, "test").to_numpy(zero_copy_only=False).astype(bool)


def _trees_from_table(table: pa.Table) -> list[KinematicTree]:
    columns = {name: table.column(name).to_pylist() for name in STRUCTURE_SCHEMA.names}
    trees = []
    for i, sid in enumerate(columns["structure_id"]):
        if sid != i:
            raise InputError("structures.parquet: expected structure ids 0..S-1 in order")
        trees.append(
            KinematicTree(
                parents=np.asarray(columns["parents"][i]),
                link_lengths=np.asarray(columns["link_lengths"][i]),
                joint_lower=np.asarray(columns["joint_lower"][i]),
                joint_upper=np.asarray(columns["joint_upper"][i]),
                link_angles=np.asarray(columns["link_angles"][i]),
                name=f"robot_{sid}",
            )
        )
    return trees


def load_dataset(
    path: str | Path, dtype: torch.dtype = torch.float32, verify: bool = True
) -> RobotDataset:
    """Load the dataset at ``path`` into contiguous tensors.

    Checks the schema version, that generation completed, and (``verify``) each file's
    sha256 against the manifest. Shards are copied one at a time into preallocated
    tensors, so the paper-scale set (30M poses) loads in well under 2 GB.

    Raises:
        InputError: missing, incomplete, truncated, edited or foreign directories.
    """
    root = Path(path)
    manifest = read_manifest(root)
    if not manifest.get("complete"):
        raise InputError(
            f"{root}: generation did not finish; run the same `robot-embed generate` "
            "command again to complete it"
        )
    files = manifest.get("files", {})
    for name, digest in files.items():
        file = root / name
        if not file.is_file():
            raise InputError(f"{root}: {name} is missing; {_REGENERATE}")
        if verify and sha256_file(file) != digest:
            raise InputError(
                f"{root}: {name} was truncated or edited (sha256 mismatch); {_REGENERATE}"
            )
    structures = _read_table(root / "structures.parquet", STRUCTURE_SCHEMA, root)
    trees = _trees_from_table(structures)
    n_joints = torch.tensor(structures.column("n_joints").to_numpy())
    structure_test = _tensor(_is_test(structures.column("split_structure")))
    shard_names = sorted(name for name in files if name.startswith("poses/"))
    sizes = [pq.read_metadata(root / name).num_rows for name in shard_names]
    total, max_joints = sum(sizes), int(n_joints.max())
    pose_structure = torch.empty(total, dtype=torch.int64)
    joint_angles = torch.zeros(total, max_joints, dtype=dtype)
    ee = torch.empty(total, 2, dtype=dtype)
    pose_test = torch.empty(total, dtype=torch.bool)
    start = 0
    for name, size in zip(shard_names, sizes, strict=True):
        table = _read_table(root / name, POSE_SCHEMA, root)
        rows = slice(start, start + size)
        sid = table.column("structure_id").to_numpy()
        if sid.size and (sid.min() < 0 or sid.max() >= len(trees)):
            raise InputError(f"{root / name}: structure ids outside 0..{len(trees) - 1}")
        pose_structure[rows] = _tensor(sid)
        offsets, values = _list_column(table, "joint_angles")
        lengths = np.diff(offsets)
        if not np.array_equal(lengths, n_joints.numpy()[sid]):
            raise InputError(f"{root / name}: joint-angle counts do not match the robots")
        row = np.repeat(np.arange(size), lengths)
        col = np.arange(values.shape[0]) - np.repeat(offsets[:-1], lengths)
        block = torch.zeros(size, max_joints, dtype=torch.float64)
        block[_tensor(row), _tensor(col)] = _tensor(values)
        joint_angles[rows] = block.to(dtype)
        ee[rows, 0] = _tensor(table.column("ee_x").to_numpy()).to(dtype)
        ee[rows, 1] = _tensor(table.column("ee_y").to_numpy()).to(dtype)
        pose_test[rows] = _tensor(_is_test(table.column("split")))
        start += size
    return RobotDataset(
        path=root,
        manifest=manifest,
        trees=trees,
        n_joints=n_joints,
        structure_test=structure_test,
        pose_structure=pose_structure,
        joint_angles=joint_angles,
        ee=ee,
        pose_test=pose_test,
    )
