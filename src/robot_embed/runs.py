"""`load_run`: a trained run as a Python object that embeds robots and solves FK and IK."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import StructureTable, TreeBatch, node_features
from robot_embed.config.ik import IKConfig
from robot_embed.errors import InputError
from robot_embed.kinematics.fk import Frames
from robot_embed.kinematics.ik import unique_robots
from robot_embed.kinematics.loops import assemble_rows, passive
from robot_embed.kinematics.table import FlatTrees
from robot_embed.models.build import build_model, default_device
from robot_embed.models.heads import EETargets, columns6
from robot_embed.models.multitask import MultiTaskModel, TreeMultiTask
from robot_embed.models.pretraining import ReconstructionModel
from robot_embed.robots.tree import KinematicTree, printable
from robot_embed.training.checkpoint import load_weights
from robot_embed.training.config import RunConfig, read_run_config

_log = logging.getLogger(__name__)

CHUNK = 8192
#: Gradient steps on the joint positions through the model's own FK after its IK decoder:
#: the decoder's one-shot answer leaves arms' EEs hundreds of mm off, and 100 steps (Adam,
#: lr 0.1) bring them to about the learned FK's own error (see the spatial report).
DESCENT_STEPS = IKConfig().descent_steps
_DESCENT_LR = 0.1
#: Weight of the rotation (first two columns) beside the position in metres.
_DESCENT_ROTATION_WEIGHT = 0.3


class LoadedRun:
    """A run's model in evaluation mode.

    The ``*_table`` methods work on structure indices of a :class:`StructureTable` (fast,
    for whole datasets); the others take :class:`KinematicTree` robots directly. Every run,
    the paper's planar model or a spatial one, answers the same calls.

    Shapes: joint positions (R, J) zero-padded; EE positions (R, K, 3) in metres and
    rotations (R, K, 3, 3), zero-padded past each robot's K EEs.
    """

    def __init__(
        self, path: Path, config: RunConfig, model: nn.Module, device: torch.device
    ) -> None:
        self.path, self.config, self.model, self.device = path, config, model, device
        self._warned: set[str] = set()  # robots already warned about (once each)
        model.eval()

    # ------------------------------------------------------------------ table-level
    @property
    def paper(self) -> bool:
        """A multi-task run in the paper's setup (its model's option of that name: the
        primary EE's position in the plane, answered in one shot), not the spatial one
        (every EE's position and orientation)."""
        return isinstance(self.model, MultiTaskModel) and self.model.paper

    @property
    def hypotheses(self) -> int:
        """IK answers per target (1: the paper's one-shot decoder)."""
        return self.config.ik_hypotheses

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
        target = encoder.config.feature_key
        out = []
        for start in range(0, structure.numel(), CHUNK):
            rows = slice(start, start + CHUNK)
            chunk_angles = None if angles is None else angles[rows]
            batch = table.batch(structure[rows], target, chunk_angles).to(self.device)
            out.append(encoder(batch).cpu())
        return torch.cat(out) if out else torch.empty(0)

    def _chunks(
        self, table: StructureTable, structure: Tensor
    ) -> Iterator[tuple[slice, Tensor, Tensor | None, Tensor, TreeBatch]]:
        """Per chunk: its rows, per-sample structure embeddings, node states, and each
        sample's row among the chunk's distinct structures (embedded once), their batch."""
        model = self._multitask("forward and inverse kinematics")
        for start in range(0, structure.numel(), CHUNK):
            rows = slice(start, start + CHUNK)
            unique, inverse = torch.unique(structure[rows], return_inverse=True)
            structures = table.batch(unique, model.structure_config.feature_key).to(self.device)
            z_unique, nodes = model.embed_structures(structures)
            inverse = inverse.to(self.device)
            yield rows, z_unique[inverse], nodes, inverse, structures

    def ee_slots(self, robots: Sequence[KinematicTree]) -> int:
        """How many EEs of these robots the model predicts: every one, or the primary EE
        alone for the paper's pooled FK head."""
        return 1 if self.paper else max(len(r.end_effectors) for r in robots)

    @torch.no_grad()
    def ee_poses_table(
        self, table: StructureTable, structure: Tensor, positions: Tensor, width: int
    ) -> tuple[Tensor, Tensor]:
        """The model's EE poses for joint positions (B, J): (positions (B, width, 3),
        rotations (B, width, 3, 3)), zero-padded past each robot's EEs. The paper's planar
        model fills the primary EE's slot, z = 0, and predicts no rotation (NaN)."""
        model = self._multitask("forward kinematics")
        out_p = torch.zeros(structure.numel(), width, 3)
        out_r = torch.zeros(structure.numel(), width, 3, 3)
        pose_key = model.pose_config.feature_key
        for rows, z_s, nodes, inverse, structures in self._chunks(table, structure):
            poses = table.batch(structure[rows], pose_key, positions[rows]).to(self.device)
            node_map = poses.rows_in(structures, inverse)
            p, r = model.forward_kinematics(z_s, nodes, node_map, poses)
            graph, rank = (v.cpu() for v in model.end_effectors(poses))
            out_p[graph + rows.start, rank], out_r[graph + rows.start, rank] = p.cpu(), r.cpu()
        return out_p, out_r

    @torch.no_grad()
    def ik_answers(
        self,
        table: StructureTable,
        structure: Tensor,
        position: Tensor,
        rotation: Tensor | None,
        width: int,
        descent_steps: int = DESCENT_STEPS,
        k: int = 1,
        every: bool = False,
    ) -> IKAnswers:
        """The model's joint positions (B, k, width), float64, zero-padded, for EE targets:
        positions (B, K, 3) and rotations (B, K, 3, 3) (``None``: positions only): its ``k``
        best-scored IK hypotheses, best first (a one-shot model has one: the IK decoder's
        answer), the first (``every``: each of them) moved by ``descent_steps`` of gradient
        descent through the model's own FK (0: the decoder alone). A closed chain's answer
        is the pose its actuated joints command (:func:`_assembled`): its loops close. The
        paper's planar model answers its primary EE's position in one shot (no descent, no
        orientation). ``moved`` (B, k) marks the closed-chain answers whose inputs are not
        the model's own (no assembly reaches those)."""
        if not 1 <= k <= self.hypotheses:
            raise InputError(
                f"{self.path} answers {self.hypotheses} IK hypothes"
                f"{'is' if self.hypotheses == 1 else 'es'} per target, asked for k={k}; "
                "ask for 1 <= k <= that, or train a run with more --ik-hypotheses"
            )
        if self.paper and rotation is not None:
            raise InputError(
                f"{self.path} is a planar run: its IK solves the primary EE's position; "
                "pass rotation=None, or use a spatial run"
            )
        count, copies = structure.numel(), k if every and descent_steps else 1
        if copies > 1:  # each target once per hypothesis: one descent moves them all
            structure, position = structure.repeat_interleave(k), position.repeat_interleave(k, 0)
            rotation = None if rotation is None else rotation.repeat_interleave(k, 0)
        out = torch.zeros(structure.numel(), k // copies, width, dtype=torch.float64)
        trees = table.robots.trees
        closed = any(t.loops for t in trees)
        decoded = out[:, 0].clone() if closed and descent_steps else None
        for rows, poses, targets, hypotheses, fk in self._hypotheses(
            table, structure, position, rotation, width
        ):
            q = hypotheses[:, :k].clone()
            if copies > 1:  # copy i of a target takes its hypothesis i
                copy = torch.arange(q.shape[0])
                q = q[copy, (copy + rows.start) % k, None]
            if descent_steps and not self.paper:  # the paper's model answers in one shot
                if decoded is not None:
                    decoded[rows] = q[:, 0].cpu()
                q[:, 0] = _descend(fk, poses, q[:, 0], targets, descent_steps)
            out[rows] = q.cpu()
        moved = torch.zeros(out.shape[:2], dtype=torch.bool)
        if closed:
            out, moved = _assembled(trees, structure, out, decoded)
        return IKAnswers(out.view(count, k, width), moved.view(count, k))

    def _hypotheses(
        self,
        table: StructureTable,
        structure: Tensor,
        position: Tensor,
        rotation: Tensor | None,
        width: int,
    ) -> Iterator[
        tuple[slice, TreeBatch, EETargets, Tensor, Callable[[TreeBatch], tuple[Tensor, Tensor]]]
    ]:
        """Per chunk: rows, the structure batch, its EE targets, every IK hypothesis's joint
        positions (B, H, width) ordered by the model's scores (best first), and the
        learned FK of those trees (for the descent)."""
        model = self._multitask("inverse kinematics")
        structure_key = model.structure_config.feature_key
        for rows, z_s, nodes, inverse, structures in self._chunks(table, structure):
            poses = table.batch(structure[rows], structure_key).to(self.device)
            graph, rank = (v.cpu() for v in model.end_effectors(poses))
            local = graph + rows.start
            rot = (
                torch.eye(3).expand(graph.numel(), 3, 3)
                if rotation is None
                else rotation[local, rank]
            )
            has = torch.full((graph.numel(),), rotation is not None)
            targets = EETargets(position[local, rank].float(), rot.float(), has).to(self.device)
            node_q, scores = model.inverse_kinematics(z_s, targets, poses)  # (H, N)
            q = poses.flat.joint_positions(node_q.T, width).transpose(1, 2)
            if scores is not None:
                order = scores.argsort(-1, descending=True)
                q = q.gather(1, order[..., None].expand_as(q))
            node_map = poses.rows_in(structures, inverse)
            yield rows, poses, targets, q, partial(model.forward_kinematics, z_s, nodes, node_map)

    # ------------------------------------------------------------------ on robots
    def _table(self, robots: Sequence[KinematicTree]) -> tuple[StructureTable, Tensor]:
        if not robots:
            raise InputError("expected at least one robot")
        trees, index = unique_robots(robots)
        self._warn_outside(trees)
        return StructureTable(trees), index

    def _check_planar(self, robots: Sequence[KinematicTree]) -> None:
        """A planar (paper) run answers IK for planar robots alone: it would guess a
        spatial robot's joints from the plane."""
        spatial = next((r for r in robots if not r.is_planar), None)
        if self.paper and spatial is not None:
            raise InputError(
                f"{self.path} is a planar (paper) run: it cannot answer IK for "
                f"{printable(spatial.name)}, a spatial robot; use random starts "
                "(--init random) or a spatial run"
            )

    def _warn_outside(self, trees: Sequence[KinematicTree]) -> None:
        """One warning line per robot that is larger than every robot a spatial tree run
        trained on (it still answers, by extrapolation; the MLP refuses such a robot, and
        a planar run any spatial one), once each."""
        encoders = [e for e in (self.config.structure, self.config.pose) if e is not None]
        if self.paper or any(e.kind != "tree" or e.features != "spatial" for e in encoders):
            return
        largest = max(e.max_nodes for e in encoders)
        for tree in trees:
            if tree.n_nodes > largest and tree.name not in self._warned:
                self._warned.add(tree.name)
                _log.warning(
                    f"{printable(tree.name)} has {tree.n_nodes} nodes; {self.path} trained on "
                    f"robots of up to {largest}: its answers for it are extrapolation"
                )

    def embed_structure(self, robots: Sequence[KinematicTree]) -> Tensor:
        """(R, D) structure embeddings."""
        table, index = self._table(robots)
        return self.embed_table(table, index, "structure")

    @torch.no_grad()
    def embed_nodes(self, robot: KinematicTree) -> tuple[Tensor, Tensor]:
        """The structure embedding (D,) of one robot and its nodes' final message-passing
        states (N, H), nodes in the robot's pre-order (a tree encoder's; the MLP baseline
        has no nodes)."""
        encoder = self._encoder("structure")
        if not hasattr(encoder, "encode"):
            raise InputError(f"{self.path} has an MLP structure encoder; it has no node states")
        table, index = self._table([robot])
        batch = table.batch(index, encoder.config.feature_key).to(self.device)
        z, nodes = encoder.encode(batch)
        return z[0].cpu(), nodes.cpu()

    def embed_pose(self, robots: Sequence[KinematicTree], angles: Tensor) -> Tensor:
        """(R, D) pose embeddings of ``angles`` (R, J)."""
        table, index = self._table(robots)
        return self.embed_table(table, index, "pose", _angles(robots, angles))

    def forward_kinematics(self, robots: Sequence[KinematicTree], angles: Tensor) -> Frames:
        """The model's FK for joint positions (R, J): :class:`Frames` of every EE, position
        (R, K, 3) and rotation (R, K, 3, 3), zero past each robot's EEs. A planar run (the
        paper's model: one pooled FK head) predicts its primary EE's position, K = 1 and
        z = 0, and no orientation: its rotation is NaN."""
        table, index = self._table(robots)
        width = self.ee_slots(robots)
        return Frames(*reversed(self.ee_poses_table(table, index, _angles(robots, angles), width)))

    def inverse_kinematics(
        self,
        robots: Sequence[KinematicTree],
        position: Tensor,
        rotation: Tensor | None = None,
        descent_steps: int = DESCENT_STEPS,
    ) -> Tensor:
        """(R, J) joint positions, zero-padded, in each robot's joint order: the model's
        answer for targets of the EEs it predicts (:meth:`ee_slots`): ``position`` (R, K, 3)
        and optionally ``rotation`` (R, K, 3, 3). A spatial run's IK decoder's top answer is
        moved by ``descent_steps`` of gradient descent through its own FK; a planar run (the
        paper's model) answers its primary EE's position (K = 1, z = 0), no orientation. No
        exact kinematics: :func:`~robot_embed.kinematics.ik.solve_robots` refines these
        answers (:meth:`ik_seeds`) or measures them (``refine=False``), and only a closed
        chain's passive joints are solved exactly from the answer's actuated ones, so that
        its loops close. Every answer lies inside its robot's joint limits (float64)."""
        self._check_planar(robots)
        table, index = self._table(robots)
        position, rotation = self._targets(robots, position, rotation)
        width = max(r.n_joints for r in robots)
        answers = self.ik_answers(table, index, position, rotation, width, descent_steps, 1)
        q = answers.joint_positions[:, 0].double()
        lower, upper = _limits(table.robots.gather(index), q)
        return torch.minimum(torch.maximum(q, lower), upper)

    def ik_seeds(
        self,
        robots: Sequence[KinematicTree],
        position: Tensor,
        rotation: Tensor | None = None,
        descent_steps: int = DESCENT_STEPS,
    ) -> Tensor:
        """(R, S, J) starts of the exact IK for targets of every EE (the exact solver's
        targets: ``position`` (R, K, 3), ``rotation`` (R, K, 3, 3) or None): every one of
        the model's S hypotheses for the EEs it predicts, the top one moved by
        ``descent_steps`` through its own FK. Pass them as
        ``solve_robots(robots, position, rotation, seed=...)``, where each competes with the
        solver's random candidates on the task error. A planar (paper) run refuses to seed
        a spatial robot: it would guess from the plane."""
        self._check_planar(robots)
        table, index = self._table(robots)
        ees = max(len(r.end_effectors) for r in robots)
        position, rotation = self._targets(robots, position, rotation, ees)
        slots, width = self.ee_slots(robots), max(r.n_joints for r in robots)
        told = None if rotation is None or self.paper else rotation[:, :slots]
        return self.ik_answers(
            table, index, position[:, :slots], told, width, descent_steps, self.hypotheses
        ).joint_positions

    def sample_ik(
        self,
        robots: Sequence[KinematicTree],
        position: Tensor,
        rotation: Tensor | None = None,
        k: int = 1,
        descent_steps: int = DESCENT_STEPS,
    ) -> Tensor:
        """(R, k, J) joint positions, zero-padded, in each robot's joint order: the
        model's ``k`` best-scored IK hypotheses for targets of the EEs it predicts
        (:meth:`ee_slots`; every EE for a spatial run) from one batched pass, each then
        moved by ``descent_steps`` of gradient descent through the model's own FK, all k
        in one batch, inside the limits (0: the pass alone: angles in (-π, π], strokes as
        decoded, so a sample may lie outside the limits; a closed chain's inputs are clipped
        to them). No exact kinematics, but a closed chain's passive joints are assembled
        from the sample's inputs (its loops close). ``k`` is at most :attr:`hypotheses`."""
        if descent_steps < 0:
            raise InputError(f"descent_steps must be >= 0, got {descent_steps}")
        table, index = self._table(robots)
        position, rotation = self._targets(robots, position, rotation)
        width = max(r.n_joints for r in robots)
        answers = self.ik_answers(table, index, position, rotation, width, descent_steps, k, True)
        return answers.joint_positions

    def _targets(
        self,
        robots: Sequence[KinematicTree],
        position: Tensor,
        rotation: Tensor | None,
        ees: int | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        """Targets of ``ees`` EEs (default: those the model predicts) checked and shaped:
        (R, K, 3), (R, K, 3, 3) or None, double precision (kept for the exact refinement:
        a target rounded to float32 is out of reach to 1e-8 for a robot without spare DOF)."""
        name = "EE targets" if ees is None else "EE targets (one per EE: the exact LM solves all)"
        count, ees = len(robots), ees or self.ee_slots(robots)
        position = _rows(name, position, count, 3 * ees, True, torch.float64)
        if rotation is not None:
            rotation = _rows("EE rotations", rotation, count, 9 * ees, True, torch.float64)
            rotation = rotation.view(count, ees, 3, 3)
        return position.view(count, ees, 3), rotation


#: Points from the decoder's answer back to a descent's that does not assemble.
_BACK = 4


@dataclass
class IKAnswers:
    """A model's IK answers (:meth:`LoadedRun.ik_answers`): joint positions (B, k, J) and
    ``moved`` (B, k) bool, a closed chain's answer whose inputs no assembly reaches, moved
    (towards the decoder's answer, or from the rest pose towards them) until its loops
    close."""

    joint_positions: Tensor
    moved: Tensor


def _assembled(
    trees: Sequence[KinematicTree], structure: Tensor, q: Tensor, decoded: Tensor | None
) -> tuple[Tensor, Tensor]:
    """IK answers ``q`` (B, H, J) of the robots ``trees[structure]`` with each closed
    chain's passive joints assembled exactly from the answer's own, its actuated joints
    held (:func:`~robot_embed.kinematics.loops.assemble_rows`). Where the descent moved the
    first answer's inputs to where the loops cannot close (the learned loops close on
    inputs that the exact ones do not: a Stewart platform's leg lengths, say), the answer
    is the decoder's before it (``decoded`` (B, J)) where that assembles, else the first
    that assembles of the points between them, nearest the decoder's first (:data:`_BACK`
    steps). Points nearer the descent's answer close more answers but, on the closed
    preset's Stewart platforms, land 6 mm further from their targets than the decoder's.
    An answer that none of these closes (any hypothesis; the decoder's alone, without a
    descent) is driven from the rest pose towards its inputs as far as the loops stay
    closed (``assemble_rows(..., rest=True)``): every answer closes its loops. Also (B, H)
    bool: the answers whose inputs were moved so (one reached from the rest pose all the
    way is not; nor one whose inputs the assembly holds inside their limits, wrapped)."""
    h = q.shape[1]
    out = assemble_rows(trees, structure.repeat_interleave(h), q.flatten(0, 1))
    pose = out.joint_positions.view_as(q)
    lost = ~out.assembled.view(-1, h)
    moved = torch.zeros_like(lost)
    if decoded is not None:
        first = torch.nonzero(lost[:, 0])[:, 0]
        for k in range(_BACK, 0, -1):
            if not first.numel():
                break
            towards = torch.lerp(q[first, 0], decoded[first].to(q.dtype), k / _BACK)
            back = assemble_rows(trees, structure[first], towards)
            pose[first[back.assembled], 0] = back.joint_positions[back.assembled]
            first = first[~back.assembled]
        moved[:, 0] = lost[:, 0]
        lost[:, 0] = False
        lost[first, 0] = True
    rows, hypothesis = torch.nonzero(lost, as_tuple=True)
    if rows.numel():  # as far from the rest pose towards the answer as the loops close
        answer = q[rows, hypothesis]
        held = pose[rows, hypothesis].clone()  # the inputs as the assembly holds them
        reached = assemble_rows(trees, structure[rows], answer, rest=True).joint_positions
        pose[rows, hypothesis] = reached
        robots, inverse = torch.unique(structure[rows], return_inverse=True)
        inputs = torch.stack([_inputs(trees[int(r)], q.shape[-1]) for r in robots])[inverse]
        kept = ((reached - held).abs() <= _SAME) | ~inputs  # NaN inputs: moved
        moved[rows, hypothesis] = ~kept.all(-1)
    return pose, moved


#: Inputs this near the answer's are its own (radians, metres).
_SAME = 1e-9


def _inputs(tree: KinematicTree, width: int) -> Tensor:
    """(width,) bool: the columns of ``tree``'s inputs (its joints the loops do not set)."""
    out = torch.zeros(width, dtype=torch.bool)
    out[: tree.n_joints] = torch.as_tensor(~passive(tree))
    return out


def _descend(
    fk: Callable[[TreeBatch], tuple[Tensor, Tensor]],
    batch: TreeBatch,
    q: Tensor,
    targets: EETargets,
    steps: int,
) -> Tensor:
    """Joint positions (B, J) of the trees of ``batch`` moved by ``steps`` of Adam on the
    learned FK's distance to ``targets`` (positions, and rotations where given), kept
    inside the joint limits. Only the pose features change from step to step."""
    lower, upper = _limits(batch.flat, q)
    weight = _DESCENT_ROTATION_WEIGHT * targets.has_rotation.to(q)[:, None]
    q = q.clone().requires_grad_(True)
    optimizer = torch.optim.Adam([q], lr=_DESCENT_LR)
    with torch.enable_grad():
        for _ in range(steps):
            position, rotation = fk(batch.with_x(node_features(batch, "pose_spatial", q, q.dtype)))
            loss = torch.linalg.vector_norm(position - targets.position, dim=-1).sum()
            loss = loss + (weight * (columns6(rotation) - columns6(targets.rotation)).abs()).sum()
            optimizer.zero_grad()
            (loss / q.shape[0]).backward()
            optimizer.step()
            with torch.no_grad():
                q.copy_(torch.minimum(torch.maximum(q, lower), upper))
    return q.detach()


def _rows(
    name: str,
    value: Tensor,
    rows: int,
    width: int,
    exact: bool = False,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """``value`` as a (rows, >= width) tensor of finite numbers of ``dtype`` (trailing axes
    flattened: (R, K, 3) → (R, 3K)), or a clear error."""
    try:
        value = torch.as_tensor(value, dtype=dtype)
    except (TypeError, ValueError, RuntimeError):
        raise InputError(f"expected {name} as a tensor of numbers") from None
    if value.ndim > 2:
        value = value.flatten(1)
    bad = value.ndim != 2 or value.shape[0] != rows
    if bad or (value.shape[1] != width if exact else value.shape[1] < width):
        want = f"({rows}, {width})" if exact else f"({rows}, >= {width})"
        raise InputError(f"expected {name} of shape {want}, got {tuple(value.shape)}")
    if not bool(torch.isfinite(value).all()):
        raise InputError(f"expected finite {name}")
    return value


def _limits(flat: FlatTrees, like: Tensor) -> tuple[Tensor, Tensor]:
    """(B, J) lower and upper joint limits of the trees of ``flat``, zero-padded to the
    width and in the dtype of ``like`` (B, J)."""
    width = like.shape[1]
    return (
        flat.joint_positions(flat.lower, width).to(like),
        flat.joint_positions(flat.upper, width).to(like),
    )


def _angles(robots: Sequence[KinematicTree], angles: Tensor) -> Tensor:
    return _rows("angles", angles, len(robots), max(r.n_joints for r in robots))


def load_run(
    path: str | Path, device: torch.device | str | None = None, close_loops: bool = True
) -> LoadedRun:
    """Load a pretraining or training run directory made by ``robot-embed``.

    ``close_loops=False`` leaves a closed chain's loops open in a model that would close
    them on its learned kinematics (:attr:`TreeMultiTask.closes_loops`): its passive joints
    are the head's guess, as in training (an ablation).

    Raises:
        InputError: not a run, or a checkpoint that does not match its config.
    """
    path = Path(path)
    config = read_run_config(path)
    model = build_model(config)
    state = load_weights(path, model)
    if isinstance(model, MultiTaskModel):
        model.weights = tuple(state["weights"])
    if isinstance(model, TreeMultiTask):
        model.closes_loops = model.closes_loops and close_loops
    target = torch.device(device) if device is not None else default_device()
    return LoadedRun(path, config, model.to(target), target)
