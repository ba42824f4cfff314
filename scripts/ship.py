"""Release step: copy a trained spatial run into the source tree as the run that ships.

    python scripts/ship.py runs/spatial-long/runs/train-tree

The run (made by `robot-embed reproduce --preset spatial-long`, whose tree run is the
shipped one) keeps its config, checkpoint and ``references.parquet``; they replace
``src/robot_embed/pretrained/spatial`` of this checkout in one rename, to be committed.
No command of the library writes into an installed package.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import click

from robot_embed.pretrained import REFERENCES

#: The shipped run inside this checkout's source tree (not the installed package).
TARGET = Path(__file__).resolve().parents[1] / "src" / "robot_embed" / "pretrained" / "spatial"


@click.command()
@click.argument("run", type=click.Path(exists=True, file_okay=False, path_type=Path))
def ship(run: Path) -> None:
    """Copy RUN (a spatial `train` run with references.parquet) to the shipped run."""
    needed = [run / "config.json", run / REFERENCES, run / "checkpoint"]
    missing = [p.name for p in needed if not p.exists()]
    if missing:
        raise click.UsageError(f"{run} lacks {', '.join(missing)}: not a finished spatial run")
    staging = TARGET.with_name(".spatial.tmp")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    shutil.copy2(needed[0], staging / "config.json")
    shutil.copy2(needed[1], staging / REFERENCES)
    shutil.copytree(needed[2], staging / "checkpoint")
    shutil.rmtree(TARGET, ignore_errors=True)
    staging.rename(TARGET)
    click.echo(f"shipped {run} as {TARGET}; commit it")


if __name__ == "__main__":
    ship()
