"""`robot-embed reproduce`: one driver for every pipeline, resumable, with a report.

A preset (:data:`robot_embed.reproduce.presets.PRESETS`) names its pipeline — a module
that satisfies :class:`Pipeline` — and its sizes. The pipeline turns the preset into a
list of stages; this driver runs them in order, records each in ``DIR/stages.json``
with its wall time, and writes ``DIR/report.{json,md,html}``. Run the same command again
after an interruption: finished stages are skipped, runs continue from their checkpoints
and datasets from their shards.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Protocol

import torch

from robot_embed import __version__
from robot_embed.config.spec import check_choice
from robot_embed.config.training import RunConfig
from robot_embed.data.dataset import read_manifest
from robot_embed.errors import InputError
from robot_embed.evaluation.report import Block, write_report
from robot_embed.io import atomic_write_json
from robot_embed.reproduce.presets import PRESETS, Preset, ReproduceConfig

__all__ = ["Pipeline", "Stages", "reproduce"]

#: A stage: its name (in ``stages.json`` and the progress lines) and its work.
Stage = tuple[str, Callable[[], object]]


class Pipeline(Protocol):
    """What a pipeline module defines (:mod:`~robot_embed.reproduce.paper` is one): its
    stages, the runs they train, and its report. ``SAVED`` maps the stages whose work
    returns results to their key in the report and the JSON file they are kept in."""

    SAVED: dict[str, tuple[str, str]]

    def stages(self, preset: Preset, out: Path, seed: int, workers: int) -> list[Stage]:
        """The stages in order; each is run once, and skipped on a resume once done."""
        ...

    def planned(self, preset: Preset, out: Path, seed: int) -> dict[str, RunConfig]:
        """Every run's config by name, once the dataset in ``out`` exists."""
        ...

    def extra(self, preset: Preset, out: Path) -> dict:
        """What the report holds beyond the shared header and the stages' results."""
        ...

    def blocks(self, report: dict) -> list[Block]:
        """The report's document: headings, paragraphs, figures and tables."""
        ...


class Stages:
    """``stages.json``: which stages are done and their wall time (summed over resumes)."""

    def __init__(self, out: Path, preset: str, seed: int) -> None:
        self.path = out / "stages.json"
        self.state: dict = {"preset": preset, "seed": seed, "stages": {}}
        if self.path.exists():
            try:
                saved = json.loads(self.path.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise InputError(
                    f"{self.path} is damaged (not JSON); choose another --out"
                ) from None
            if not isinstance(saved, dict) or not isinstance(saved.get("stages"), dict):
                raise InputError(f"{self.path} is not a reproduce record; choose another --out")
            if (saved.get("preset"), saved.get("seed")) != (preset, seed):
                raise InputError(
                    f"{out} holds a reproduce run with preset {saved.get('preset')} and seed "
                    f"{saved.get('seed')}; use the same flags or another --out"
                )
            self.state = saved

    def run(self, name: str, work: Callable[[], object], total: int, number: int) -> None:
        entry = self.state["stages"].setdefault(name, {"seconds": 0.0, "done": False})
        if entry["done"]:
            print(f"[{number}/{total}] {name}: done ({entry['seconds']:.0f} s), skipped")
            return
        print(f"[{number}/{total}] {name}", flush=True)
        start = time.perf_counter()
        try:
            work()
        finally:
            entry["seconds"] += time.perf_counter() - start
            atomic_write_json(self.path, self.state)
        entry["done"] = True
        atomic_write_json(self.path, self.state)

    @property
    def seconds(self) -> dict[str, float]:
        return {k: round(v["seconds"], 1) for k, v in self.state["stages"].items()}


def package_versions() -> dict[str, str]:
    names = ("torch", "numpy", "pyarrow", "pybullet", "openTSNE", "scikit-learn", "matplotlib")
    found = {name: version(name) for name in names}
    return {"python": platform.python_version(), "robot-embed": __version__, **found}


def prepare_out(out: Path) -> None:
    """Create ``out``, or check that it is a reproduce folder to resume (never clobber a
    folder of something else)."""
    if out.exists() and (
        not out.is_dir() or (any(out.iterdir()) and not (out / "stages.json").is_file())
    ):
        raise InputError(
            f"{out} exists and is not a reproduce folder (no stages.json); choose another --out"
        )
    out.mkdir(parents=True, exist_ok=True)


def _pipeline(name: str) -> Pipeline:
    """The module of pipeline ``name`` (imported on use: each imports its own stages)."""
    from robot_embed.reproduce import closed, paper, spatial

    pipelines: dict[str, Pipeline] = {"paper": paper, "spatial": spatial, "closed": closed}
    return pipelines[name]


def _kept(
    step: Callable[[], object], out: Path, key: str, file: str, results: dict
) -> Callable[[], None]:
    """``step``, its results kept in ``results[key]`` and written to ``out / file``."""

    def run() -> None:
        results[key] = step()
        atomic_write_json(out / file, results[key])

    return run


def reproduce(
    preset_name: str,
    out: str | Path,
    seed: int = ReproduceConfig.seed,
    workers: int = ReproduceConfig.workers,
) -> dict:
    """Run the pipeline of preset ``preset_name`` into ``out``; returns the report's
    numbers."""
    check_choice("preset", preset_name, tuple(PRESETS))
    ReproduceConfig(preset_name, seed, workers)
    preset, out = PRESETS[preset_name], Path(out)
    pipeline = _pipeline(preset.pipeline)
    prepare_out(out)
    stages = Stages(out, preset_name, seed)
    results: dict = {}
    work = pipeline.stages(preset, out, seed, workers)
    for number, (name, step) in enumerate(work, start=1):
        kept = _kept(step, out, *pipeline.SAVED[name], results) if name in pipeline.SAVED else step
        stages.run(name, kept, len(work), number)
    for key, file in pipeline.SAVED.values():
        if key not in results:  # done by an earlier, interrupted invocation
            results[key] = json.loads((out / file).read_text())
    manifest = read_manifest(out / "data")
    report = {
        "preset": preset_name,
        "seed": seed,
        "versions": package_versions(),
        "machine": {"cpus": torch.get_num_threads(), "cuda": torch.cuda.is_available()},
        "dataset": {k: manifest[k] for k in ("n_structures", "n_poses", "config")},
        **pipeline.extra(preset, out),
        "runs": {name: c.to_json() for name, c in pipeline.planned(preset, out, seed).items()},
        **results,
        "wall_seconds": {name: stages.seconds[name] for name, _ in work},  # pipeline order
    }
    write_report(out, report, pipeline.blocks)
    return report
