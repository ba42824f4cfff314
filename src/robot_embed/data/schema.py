"""The dataset on disk: file layout, table schemas, the manifest and generation identity.

One schema for every robot since schema 3, the paper's planar reachers among them (a
reacher is a spatial tree whose joints turn about z; DESIGN.md, "Dataset on disk"):
``joint_positions`` in the order of ``joint_names``, ``ee_xyz`` (3·K, metres, base frame)
and ``ee_quat_wxyz`` (4·K) for the K end effectors in ``ee_links`` order. A closed chain's
structure row holds its loops (``loops``: JSON, "" for a tree) and actuated joints
(``actuated``: one flag per node, empty when every joint is); its poses hold every joint,
passive ones assembled. Schema 4 is schema 3 whose joint couplings may name linear terms of
further joints (``terms``, ``weights``); schema 5 adds ``auxiliary``, one flag per node
(empty when none is), the leaves that only close a loop or keep a mimic driver
(:attr:`~robot_embed.robots.tree.KinematicTree.auxiliary`). Schema 3 and 4 datasets read
as they are (no auxiliary leaves). Schema 2
datasets of reachers, in the planar layout of their own (``joint_angles``, ``ee_x``,
``ee_y``: manifest ``layout`` ``planar``), still read.

Every shard carries the identity of the generation that made it (the sha256 of the
resolved config and of the user's URDF files) in its Parquet metadata, so a shard left by
another generation is never accepted.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pyarrow as pa

from robot_embed.config.data import DATA_SCHEMA_VERSION
from robot_embed.errors import InputError

SCHEMA_VERSION = DATA_SCHEMA_VERSION
#: The schemas this version reads: 5 is 4 with the auxiliary leaves; 4 is 3 whose joint
#: couplings may hold linear terms of further joints (a release that reads 3 alone would
#: drop them without a word); 3 stores every robot alike; 2 stored the paper's reachers in
#: a planar layout of their own (read as they are).
READS = (2, 3, 4, SCHEMA_VERSION)
MANIFEST = "manifest.json"
GENERATION_KEY = b"robot_embed.generation"
REGENERATE = "repair it with `robot-embed generate --out {path}` (it keeps the dataset's settings)"

_LIST_F64 = pa.list_(pa.float64())
_LIST_I64 = pa.list_(pa.int64())
_LIST_STR = pa.list_(pa.string())

PLANAR_STRUCTURES = pa.schema(
    [
        ("structure_id", pa.int64()),
        ("n_joints", pa.int64()),
        ("parents", _LIST_I64),
        ("link_lengths", _LIST_F64),
        ("link_angles", _LIST_F64),
        ("joint_lower", _LIST_F64),
        ("joint_upper", _LIST_F64),
        ("split_structure", pa.string()),
    ]
)
PLANAR_POSES = pa.schema(
    [
        ("structure_id", pa.int64()),
        ("joint_angles", _LIST_F64),
        ("ee_x", pa.float64()),
        ("ee_y", pa.float64()),
        ("split", pa.string()),
    ]
)
SPATIAL_STRUCTURES = pa.schema(
    [
        ("structure_id", pa.int64()),
        ("name", pa.string()),
        ("family", pa.string()),
        ("n_joints", pa.int64()),
        ("parents", _LIST_I64),
        ("joint_types", _LIST_STR),
        ("node_joint_names", _LIST_STR),
        ("node_link_names", _LIST_STR),
        ("joint_names", _LIST_STR),
        ("ee_links", _LIST_STR),
        ("origin_xyz", _LIST_F64),
        ("origin_rotation", _LIST_F64),
        ("axis", _LIST_F64),
        ("joint_lower", _LIST_F64),
        ("joint_upper", _LIST_F64),
        ("mimic_source", _LIST_I64),
        ("mimic_multiplier", _LIST_F64),
        ("mimic_offset", _LIST_F64),
        ("split_structure", pa.string()),
        ("loops", pa.string()),
        ("actuated", pa.list_(pa.bool_())),
        ("auxiliary", pa.list_(pa.bool_())),
    ]
)
#: The columns of datasets made before them that this version adds (empty: none), in
#: order: ``loops`` and ``actuated`` (before closed chains: read as trees), ``auxiliary``
#: (schema 4: no auxiliary leaves).
ADDED_COLUMNS = {"loops": pa.string(), "actuated": pa.list_(pa.bool_()),
                 "auxiliary": pa.list_(pa.bool_())}  # fmt: skip
SPATIAL_POSES = pa.schema(
    [
        ("structure_id", pa.int64()),
        ("joint_positions", _LIST_F64),
        ("ee_xyz", _LIST_F64),
        ("ee_quat_wxyz", _LIST_F64),
        ("split", pa.string()),
    ]
)
SCHEMAS = {
    "planar": (PLANAR_STRUCTURES, PLANAR_POSES),
    "spatial": (SPATIAL_STRUCTURES, SPATIAL_POSES),
}


def generation_id(config_json: dict, sources: dict[str, str]) -> str:
    """The identity of a generation: sha256 of its resolved config and its URDF sources."""
    text = json.dumps({"config": config_json, "sources": sources}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def regenerate(path: str | Path) -> str:
    return REGENERATE.format(path=path)


def read_manifest(path: str | Path) -> dict:
    """The manifest of dataset directory ``path``, or a clear :class:`InputError`."""
    path = Path(path)
    manifest_path = path / MANIFEST
    if not path.is_dir():
        raise InputError(
            f"{path}: no such dataset directory; make one with `robot-embed generate --out {path}`"
        )
    if not manifest_path.is_file():
        raise InputError(
            f"{path} is not a robot-embed dataset (no {MANIFEST}); "
            f"make one with `robot-embed generate --out DIR`"
        )
    try:
        manifest = json.loads(manifest_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError):
        raise InputError(
            f"{manifest_path} is not valid JSON: the dataset cannot be trusted; "
            "delete the folder and generate it again"
        ) from None
    if not isinstance(manifest, dict) or "schema_version" not in manifest:
        raise InputError(f"{path} is not a robot-embed dataset (foreign {MANIFEST})")
    if manifest["schema_version"] not in READS:
        raise InputError(
            f"{path} has dataset schema {manifest['schema_version']!r}, this robot-embed reads "
            f"{', '.join(map(str, READS))}; generate it again into a new folder"
        )
    for key, kind in (("config", dict), ("generation", str), ("layout", str), ("files", dict)):
        if not isinstance(manifest.get(key), kind):
            raise InputError(
                f"{manifest_path} lacks a valid {key!r}: not a dataset this version wrote"
            )
    if manifest["layout"] not in SCHEMAS:
        raise InputError(f"{manifest_path}: unknown layout {manifest['layout']!r}")
    return manifest


def robots_kind(manifest: dict) -> str:
    """``planar``: the paper's reachers (trained with the paper's features, a planar EE);
    ``spatial``: any other robots. Not the storage: every dataset is stored in one schema
    since schema 3 (the older planar one, manifest ``layout``, still reads)."""
    return "planar" if manifest["config"].get("family") == "reacher" else "spatial"


def manifest_id(path: str | Path) -> str:
    """A dataset's identity for runs: the sha256 of its manifest file."""
    return hashlib.sha256((Path(path) / MANIFEST).read_bytes()).hexdigest()
