"""Run configs: made from a command's options and a dataset, and on disk
(``RUN/config.json``), read back and checked."""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

from robot_embed.config.models import LAYOUT_FEATURES, EncoderConfig
from robot_embed.config.training import RUN_FORMAT, RunConfig
from robot_embed.data.schema import read_manifest, robots_kind
from robot_embed.errors import InputError

__all__ = ["RunConfig", "pretrain_config", "read_run_config", "train_config"]


def read_run_config(run: str | Path) -> RunConfig:
    """The config of run directory ``run``, or a clear :class:`InputError`."""
    path = Path(run) / "config.json"
    if not path.is_file():
        raise InputError(
            f"{run} is not a robot-embed run (no config.json); "
            "make one with `robot-embed pretrain` or `robot-embed train`"
        )
    try:
        payload = json.loads(path.read_text())
        if payload.get("format") != RUN_FORMAT or "robot_embed_run" not in payload:
            raise KeyError("format")
        return RunConfig.from_json(payload)
    except (json.JSONDecodeError, UnicodeDecodeError, OSError, KeyError, TypeError, AttributeError):
        raise InputError(
            f"{path} is not a run config this robot-embed can read (damaged, or from another "
            "version); train the run again into a new --out"
        ) from None


def _encoder(target: str, data: Path, options: dict) -> EncoderConfig:
    """A new encoder of ``target`` for dataset ``data``: its features follow the dataset's
    layout unless ``options`` name them; its input width is the dataset's largest robot."""
    manifest = read_manifest(data)
    features = options.get("features") or LAYOUT_FEATURES[robots_kind(manifest)]
    picked = {f.name: options[f.name] for f in fields(EncoderConfig) if f.name in options}
    picked.update(target=target, features=features, max_nodes=int(manifest.get("max_nodes", 1)))
    return EncoderConfig(**picked)


def _training(options: dict) -> dict:
    """The fields of :class:`RunConfig` among ``options`` (the rest belong to encoders)."""
    return {f.name: options[f.name] for f in fields(RunConfig) if f.name in options}


def pretrain_config(data: Path, target: str, raw_angles: bool, options: dict) -> RunConfig:
    """The config of `robot-embed pretrain --target structure|pose` on ``data``."""
    feature = "structure" if target == "structure" else ("pose_raw" if raw_angles else "pose")
    encoder = _encoder(feature, data, options)
    return RunConfig(
        stage="pretrain",
        data=str(data),
        structure=encoder if target == "structure" else None,
        pose=None if target == "structure" else encoder,
        **_training(options),
    )


def train_config(data: Path, raw_angles: bool, options: dict, given: list[str]) -> RunConfig:
    """The config of `robot-embed train` on ``data``: new encoders, encoders from the
    pretraining runs ``structure_encoder_run`` / ``pose_encoder_run``, or (``init_run``)
    every weight and the architecture of a trained run; ``given`` are the architecture
    flags the command line set, refused with ``init_run``."""

    def encoder_for(which: str, run: str | None) -> EncoderConfig:
        if run is not None:
            pre = read_run_config(run)
            found = pre.encoder.target if pre.stage == "pretrain" else "training"
            if (found == "structure") != (which == "structure") or pre.stage != "pretrain":
                raise InputError(
                    f"--{which}-encoder: {run} is a {found} run; pass a "
                    f"`robot-embed pretrain --target {which}` run"
                )
            return pre.encoder
        target = which if which == "structure" else ("pose_raw" if raw_angles else "pose")
        return _encoder(target, data, options)

    runs = {k: None if options.get(k) is None else str(options[k]) for k in _RUNS}
    if runs["init_run"] is not None:
        trained = read_run_config(runs["init_run"])
        if trained.stage != "train":
            raise InputError(f"--init: {runs['init_run']} is not a `robot-embed train` run")
        if given:
            raise InputError(
                f"--init takes the architecture of {runs['init_run']}; drop {', '.join(given)}"
            )
        architecture = {
            "structure": trained.structure,
            "pose": trained.pose,
            "max_end_effectors": trained.max_end_effectors,
            "ik_hypotheses": trained.ik_hypotheses,
            "passive_head": trained.passive_head,
            "fk_features": trained.fk_features,
        }
    else:
        architecture = {
            "structure": encoder_for("structure", runs["structure_encoder_run"]),
            "pose": encoder_for("pose", runs["pose_encoder_run"]),
            "max_end_effectors": int(read_manifest(data).get("max_end_effectors", 1)),
            "passive_head": int(read_manifest(data).get("closed_chains", 0)) > 0,
        }
    training = _training(options) | runs | architecture
    return RunConfig(stage="train", data=str(data), **training)


#: The fields of :class:`RunConfig` that name other runs.
_RUNS = ("structure_encoder_run", "pose_encoder_run", "init_run")
