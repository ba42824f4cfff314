"""The small spatial run that ships inside the package, and the robots it is compared to.

``robot-embed reproduce --preset spatial`` trains it and writes it here (a few MB of
safetensors and JSON), with ``references.parquet``: the structure embedding of every
training robot and of every real robot of ``pybullet_data``, so that ``robot-embed embed``
and ``robot-embed ik`` work on a fresh install without training.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from robot_embed.errors import InputError
from robot_embed.io import atomic_write
from robot_embed.robots.tree import printable

if TYPE_CHECKING:
    from robot_embed.runs import LoadedRun

#: Where the shipped run lives (inside the installed package).
PRETRAINED = Path(__file__).parent / "pretrained" / "spatial"
REFERENCES = "references.parquet"


def default_run() -> Path:
    """The shipped spatial run, or a clear error naming the fix."""
    if not (PRETRAINED / "config.json").is_file():
        raise InputError(
            "no pretrained spatial run ships with this install; pass --run RUN (a "
            "`robot-embed train` run on spatial data, or `reproduce --preset spatial`)"
        )
    return PRETRAINED


def load_shipped(run: Path | None) -> LoadedRun:
    """The run at ``run``, or the shipped one, on the CPU."""
    from robot_embed.runs import load_run

    return load_run(run or default_run(), "cpu")


@dataclass
class References:
    """Structure embeddings of known robots. Shapes: embedding (R, D); names, families,
    sources (R,) (``train``: the run's training robots; ``real``: pybullet_data's)."""

    names: list[str]
    families: list[str]
    sources: list[str]
    embedding: np.ndarray

    def write(self, path: Path) -> None:
        table = pa.table(
            {
                "robot": self.names,
                "family": self.families,
                "source": self.sources,
                "embedding": [row.tolist() for row in self.embedding],
            }
        )
        atomic_write(path, lambda tmp: pq.write_table(table, tmp))

    @classmethod
    def read(cls, path: Path) -> References:
        try:
            table = pq.read_table(path)
            embedding = np.asarray(table.column("embedding").to_pylist(), dtype=np.float64)
            return cls(
                names=[str(v) for v in table.column("robot").to_pylist()],
                families=[str(v) for v in table.column("family").to_pylist()],
                sources=[str(v) for v in table.column("source").to_pylist()],
                embedding=embedding.reshape(len(table), -1),
            )
        except (OSError, pa.ArrowException, KeyError, ValueError) as error:
            raise InputError(f"{path} cannot be read as robot references ({error})") from None

    def nearest(self, z: np.ndarray, source: str, count: int = 3) -> list[tuple[str, float]]:
        """The ``count`` nearest robots of ``source`` to embedding ``z`` (D,), with their
        Euclidean distances."""
        rows = [i for i, s in enumerate(self.sources) if s == source]
        if not rows:
            return []
        distance = np.linalg.norm(self.embedding[rows] - z[None, :], axis=1)
        order = np.argsort(distance, kind="stable")[:count]
        return [(self.names[rows[k]], float(distance[k])) for k in order]

    def describe(self, z: np.ndarray) -> str:
        """The nearest training and real robots to embedding ``z``, as `embed` prints them."""
        parts = []
        for source, label in (
            ("train", "nearest training robots"),
            ("real", "nearest real robots"),
        ):
            near = self.nearest(z, source)
            if near:
                parts.append(
                    f"; {label}: " + ", ".join(f"{printable(n)} ({d:.3f})" for n, d in near)
                )
        return "".join(parts)


def write_embeddings(out: Path, names: list[str], z: np.ndarray) -> None:
    """Embeddings ``z`` (R, D) of robots ``names`` as Parquet (a list column) or CSV (the
    numbers of a robot in one cell, separated by spaces), by ``out``'s suffix."""
    import pyarrow.csv as pacsv

    if out.suffix not in (".parquet", ".csv"):
        raise InputError(f"--out: expected a .parquet or .csv file (got {out.name})")
    if out.suffix == ".csv":
        table = pa.table(
            {"robot": names, "embedding": [" ".join(f"{v:.8g}" for v in row) for row in z]}
        )
        atomic_write(out, lambda tmp: pacsv.write_csv(table, tmp))
    else:
        table = pa.table({"robot": names, "embedding": [row.tolist() for row in z]})
        atomic_write(out, lambda tmp: pq.write_table(table, tmp))
