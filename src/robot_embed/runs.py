"""`load_run`: a trained run as a Python object that embeds robots and solves FK and IK."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import StructureTable
from robot_embed.errors import InputError
from robot_embed.models.multitask import MultiTaskModel
from robot_embed.models.pretraining import ReconstructionModel
from robot_embed.robots.tree import KinematicTree
from robot_embed.training.checkpoint import load_weights
from robot_embed.training.config import RunConfig, read_run_config
from robot_embed.training.loop import build_model, default_device

CHUNK = 8192


class LoadedRun:
    """A run's model in evaluation mode.

    The ``*_table`` methods work on structure indices of a :class:`StructureTable` (fast,
    for whole datasets); the others take :class:`KinematicTree` robots directly.

    Shapes: angles (R, J) zero-padded joint angles; ee (R, 2) metres.
    """

    def __init__(
        self, path: Path, config: RunConfig, model: nn.Module, device: torch.device
    ) -> None:
        self.path, self.config, self.model, self.device = path, config, model, device
        model.eval()

    # ------------------------------------------------------------------ table-level
    def _encoder(self, which: str) -> nn.Module:
        model = self.model
        if isinstance(model, MultiTaskModel):
            return model.structure_encoder if which == "structure" else model.pose_encoder
        assert isinstance(model, ReconstructionModel)
        trained = "structure" if model.config.target == "structure" else "pose"
        if trained != which:
            raise InputError(
                f"{self.path} was pretrained on {trained}s; it has no {which} encoder "
                "(use a `robot-embed train` run, or a pretraining run of that target)"
            )
        return model.encoder

    def _pose_target(self) -> str:
        if isinstance(self.model, MultiTaskModel):
            return self.model.pose_config.target
        return self.model.config.target

    def _multitask(self, what: str) -> MultiTaskModel:
        if not isinstance(self.model, MultiTaskModel):
            raise InputError(
                f"{self.path} is a pretraining run; {what} needs a `robot-embed train` run"
            )
        return self.model

    @torch.no_grad()
    def embed_table(
        self, table: StructureTable, structure: Tensor, which: str, angles: Tensor | None = None
    ) -> Tensor:
        """(B, D) structure (``which="structure"``) or pose embeddings."""
        encoder = self._encoder(which)
        target = "structure" if which == "structure" else self._pose_target()
        out = []
        for start in range(0, structure.numel(), CHUNK):
            rows = slice(start, start + CHUNK)
            chunk_angles = None if angles is None else angles[rows]
            batch = table.batch(structure[rows], target, chunk_angles).to(self.device)
            out.append(encoder(batch).cpu())
        return torch.cat(out) if out else torch.empty(0)

    @torch.no_grad()
    def fk_table(self, table: StructureTable, structure: Tensor, angles: Tensor) -> Tensor:
        """(B, 2) predicted EE positions."""
        model = self._multitask("forward kinematics")
        z_s = self.embed_table(table, structure, "structure").to(self.device)
        out = []
        for start in range(0, structure.numel(), CHUNK):
            rows = slice(start, start + CHUNK)
            poses = table.batch(structure[rows], model.pose_config.target, angles[rows])
            out.append(model.predict_ee(z_s[rows], poses.to(self.device)).cpu())
        return torch.cat(out)

    @torch.no_grad()
    def ik_table(self, table: StructureTable, structure: Tensor, ee: Tensor, width: int) -> Tensor:
        """(B, width) predicted joint angles, zero-padded."""
        model = self._multitask("inverse kinematics")
        z_s = self.embed_table(table, structure, "structure").to(self.device)
        out = []
        for start in range(0, structure.numel(), CHUNK):
            rows = slice(start, start + CHUNK)
            batch = table.batch(structure[rows], "structure").to(self.device)
            node_angles = model.predict_angles(z_s[rows], ee[rows].to(self.device), batch)
            out.append(batch.joint_angles(node_angles, width).cpu())
        return torch.cat(out)

    # ------------------------------------------------------------------ on robots
    @staticmethod
    def _table(robots: Sequence[KinematicTree]) -> tuple[StructureTable, Tensor]:
        if not robots:
            raise InputError("expected at least one robot")
        return StructureTable(list(robots)), torch.arange(len(robots))

    def embed_structure(self, robots: Sequence[KinematicTree]) -> Tensor:
        """(R, D) structure embeddings."""
        table, index = self._table(robots)
        return self.embed_table(table, index, "structure")

    def embed_pose(self, robots: Sequence[KinematicTree], angles: Tensor) -> Tensor:
        """(R, D) pose embeddings of ``angles`` (R, J)."""
        table, index = self._table(robots)
        return self.embed_table(table, index, "pose", _angles(robots, angles))

    def forward_kinematics(self, robots: Sequence[KinematicTree], angles: Tensor) -> Tensor:
        """(R, 2) the model's EE position for joint angles (R, J)."""
        table, index = self._table(robots)
        return self.fk_table(table, index, _angles(robots, angles))

    def inverse_kinematics(self, robots: Sequence[KinematicTree], ee: Tensor) -> Tensor:
        """(R, J) the model's joint angles for EE targets (R, 2), zero-padded."""
        table, index = self._table(robots)
        width = max(r.n_joints for r in robots)
        return self.ik_table(
            table, index, _rows("EE targets", ee, len(robots), 2, exact=True), width
        )


def _rows(name: str, value: Tensor, rows: int, width: int, exact: bool = False) -> Tensor:
    """``value`` as a float32 (rows, >= width) tensor of finite numbers, or a clear error."""
    try:
        value = torch.as_tensor(value, dtype=torch.float32)
    except (TypeError, ValueError, RuntimeError):
        raise InputError(f"expected {name} as a tensor of numbers") from None
    wide = (
        value.shape[1] == width
        if exact and value.ndim == 2
        else value.ndim == 2 and value.shape[1] >= width
    )
    if value.ndim != 2 or value.shape[0] != rows or not wide:
        want = f"({rows}, {width})" if exact else f"({rows}, >= {width})"
        raise InputError(f"expected {name} of shape {want}, got {tuple(value.shape)}")
    if not bool(torch.isfinite(value).all()):
        raise InputError(f"expected finite {name}")
    return value


def _angles(robots: Sequence[KinematicTree], angles: Tensor) -> Tensor:
    return _rows("angles", angles, len(robots), max(r.n_joints for r in robots))


def load_run(path: str | Path, device: torch.device | str | None = None) -> LoadedRun:
    """Load a pretraining or training run directory made by ``robot-embed``.

    Raises:
        InputError: not a run, or a checkpoint that does not match its config.
    """
    path = Path(path)
    config = read_run_config(path)
    model = build_model(config)
    state = load_weights(path, model)
    if isinstance(model, MultiTaskModel):
        model.weights = tuple(state["weights"])
    target = torch.device(device) if device is not None else default_device()
    return LoadedRun(path, config, model.to(target), target)
