"""Batched Levenberg–Marquardt IK on spatial trees: one or several EEs, position and
optionally orientation, many robots of one :class:`TreeGroup` in one batch.

Hand-written because no library solves IK for thousands of different robots at once:
pytorch_kinematics and Pinocchio hold one robot per model. The Jacobian is analytic
(``ω × (p_ee − p_j)`` and ``ω`` for revolute joints, ``ω`` for prismatic ones, mimic
joints folded into their source's column); each sample keeps its own damping λ, shrunk
after a step that lowers the error and grown after one that does not; joint limits are
enforced by projection (clamp; wrap for continuous joints); samples that converge or
stall leave the batch, so late iterations cost little.

The LM system is solved in the smaller of its two forms: ``(J Jᵀ + λI) y = e, Δq = Jᵀ y``
when the task has fewer rows than the robot has joints (a 7-joint arm's 6-D pose), else
``(JᵀJ + λI) Δq = Jᵀ e``. Everything runs in the structure-of-arrays layout of
:mod:`.fk` (batch last), where these tiny systems are a few elementwise ops over the
batch: torch's batched 6×6 Cholesky is several times slower on the CPU.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import torch
from torch import Tensor

from robot_embed.config.ik import IKConfig
from robot_embed.kinematics.fk import JointConstants, joints_to_nodes, wrap_angle
from robot_embed.kinematics.ik_setup import (
    IKTargets,
    norm0,
    random_joint_positions,
    rotation_error_soa,
)
from robot_embed.kinematics.table import TreeGroup

_MAX_DAMPING = 1e6
_STALL_WINDOW = 8
#: Random poses drawn per start; LM starts from the one nearest the target.
CANDIDATES = 8
_FULL_BATCH = 2048
#: Below this many samples torch's batched linear algebra beats the elementwise Cholesky.
SMALL_BATCH = 512


def cholesky_solve(a: Tensor, b: Tensor) -> Tensor:
    """Solve ``a x = b`` for symmetric positive-definite ``a`` (n, n, B), ``b`` (n, B).

    Columns of the factor are kept as separate (n - j, B) tensors: every op is a
    contiguous elementwise op over the batch.
    """
    n = a.shape[0]
    columns: list[Tensor] = []  # columns[k][r] = L[k + r, k]
    for j in range(n):
        column = a[j:, j]
        for k in range(j):
            column = torch.addcmul(column, columns[k][j - k :], columns[k][j - k], value=-1.0)
        columns.append(column / column[0].clamp(min=1e-300).sqrt())
    y: list[Tensor] = []
    for i in range(n):  # L y = b
        value = b[i]
        for k in range(i):
            value = torch.addcmul(value, columns[k][i - k], y[k], value=-1.0)
        y.append(value / columns[i][0])
    x: list[Tensor] = [b[0]] * n
    for i in range(n - 1, -1, -1):  # Lᵀ x = y
        value = y[i]
        for k in range(i + 1, n):
            value = torch.addcmul(value, columns[i][k - i], x[k], value=-1.0)
        x[i] = value / columns[i][0]
    return torch.stack(x)


@dataclass
class _Samples:
    """Per-sample arrays (batch last), gathered once and shrunk with the batch.

    Shapes: wraps, lower, upper (J, B); multiplier, offset (M, B) of the mimic nodes;
    target_position (3, K, B); target_rotation (3, 3, K, B) or None.
    """

    constants: JointConstants
    wraps: Tensor
    lower: Tensor
    upper: Tensor
    multiplier: Tensor
    offset: Tensor
    target_position: Tensor
    target_rotation: Tensor | None
    #: A solver's own per-sample arrays, with a ``keep(rows)``: a closed chain's loop data
    #: (:class:`~.loops.LoopArrays`), the planar kernel's links; else ``None``.
    extra: Any = None

    def keep(self, rows: Tensor) -> _Samples:
        changes: dict = {"constants": self.constants.keep(rows)}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Tensor):
                changes[f.name] = value.index_select(-1, rows)
            elif f.name == "extra" and value is not None:
                changes[f.name] = value.keep(rows)
        return replace(self, **changes)


def _cross(a: Tensor, b: Tensor) -> Tensor:
    """Cross products of (3, ...) vectors."""
    return torch.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


@dataclass
class _State:
    """Where every sample of the batch stands (batch last).

    Shapes: q (J, B); world_axis, position (3, N, B) (the planar kernel's: no axes, and
    positions (2, N, B)); ee_rotation (3, 3, K, B) or None; error (m, B); pos_err, ang_err,
    cost, damping, window (B,) float; steps (B,) LM iterations of this attempt; attempts
    (B,); best_* the best attempt so far.
    """

    q: Tensor
    world_axis: Tensor | None
    position: Tensor
    ee_rotation: Tensor | None
    error: Tensor
    pos_err: Tensor
    ang_err: Tensor
    cost: Tensor
    damping: Tensor
    window: Tensor
    steps: Tensor
    attempts: Tensor
    iterations: Tensor
    best_q: Tensor
    best_pos: Tensor
    best_ang: Tensor
    #: (J, J, B) the map from a joint step to a feasible one (a closed chain's: the
    #: passive joints follow the actuated), or ``None``: every step is feasible.
    step_map: Tensor | None = None

    def rows(self, index: Tensor) -> _State:
        return _State(*(None if v is None else v[..., index] for v in self._values()))

    def merge(self, mask: Tensor, other: _State) -> _State:
        """``other`` where ``mask`` (B,), else ``self`` (a field they share is kept as is)."""
        return _State(
            *(
                a if a is None or a is b else torch.where(mask, b, a)
                for a, b in zip(self._values(), other._values(), strict=True)
            )
        )

    def put(self, index: Tensor, other: _State) -> None:
        """Overwrite samples ``index`` with ``other`` (in place)."""
        for f, value in zip(fields(self), other._values(), strict=True):
            if value is not None:
                getattr(self, f.name)[..., index] = value

    def _values(self) -> list[Tensor | None]:
        return [getattr(self, f.name) for f in fields(self)]


class SpatialSolver:
    """LM for the targets of one :class:`IKTargets` on one :class:`TreeGroup`."""

    def __init__(self, group: TreeGroup, targets: IKTargets, settings: IKConfig) -> None:
        self.group, self.settings = group, settings
        self.ees = targets.end_effectors
        self.orientation = targets.rotation is not None
        self.mask = group.ancestors[:, self.ees].T.to(group.dtype)[..., None]  # (K, N, 1)
        self.mimic_nodes = group.mimic_nodes
        self.mimic_sources = group.mimic_source[self.mimic_nodes]
        column = torch.full((group.n_nodes,), -1, dtype=torch.long)
        column[group.joint_nodes] = torch.arange(group.n_joints)
        self.mimic_columns = column[self.mimic_sources]
        self.slides = bool(group.slides.any())
        # Where each EE sits in the level layout: (level, row).
        where = {
            int(n): (d, r)
            for d, level in enumerate(group.layout.levels)
            for r, n in enumerate(level.nodes.tolist())
        }
        self.ee_rows = [where[int(ee)] for ee in self.ees]

    def samples(self, robot: Tensor, targets: IKTargets) -> _Samples:
        g, joints = self.group, self.group.joint_nodes
        rotation = targets.rotation
        _, _, multiplier, offset = g.mimic(robot)
        return _Samples(
            constants=self.sample_constants(robot),
            wraps=g.wraps.index_select(0, robot)[:, joints].T.contiguous(),
            lower=g.lower.index_select(0, robot)[:, joints].T.contiguous(),
            upper=g.upper.index_select(0, robot)[:, joints].T.contiguous(),
            multiplier=multiplier.T.contiguous(),
            offset=offset.T.contiguous(),
            target_position=targets.position.to(g.dtype).permute(2, 1, 0).contiguous(),
            target_rotation=None
            if rotation is None
            else rotation.to(g.dtype).permute(2, 3, 1, 0).contiguous(),
        )

    def sample_constants(self, robot: Tensor) -> JointConstants:
        """The joint constants the kernel reads, per sample of robots ``robot`` (B,)."""
        return self.group.sample_constants(robot)

    def node_positions(self, s: _Samples, q: Tensor) -> Tensor:
        """(J, B) joint positions → (N, B) node positions."""
        g = self.group
        mimic = (self.mimic_nodes, self.mimic_sources, s.multiplier, s.offset)
        return joints_to_nodes(q, g.joint_nodes, g.n_nodes, mimic, dim=0)

    def kinematics(self, s: _Samples, q: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """What LM needs of FK at joint positions ``q`` (J, B): world joint axes and node
        positions (3, N, B), and the EE rotations (3, 3, K, B); composed level by level
        like :func:`~robot_embed.kinematics.fk.compose`, without assembling every rotation."""
        c = s.constants
        rotation, position = c.local(self.node_positions(s, q))
        layout = self.group.layout
        rotations: list[Tensor] = []
        axes: list[Tensor] = []
        positions: list[Tensor] = []
        for d, level in enumerate(layout.levels):
            r, p = level.take(rotation, 2), level.take(position, 1)
            if d:
                r_up, p_up = level.parents_of(rotations[-1], 2), level.parents_of(positions[-1], 1)
                p = (
                    torch.addcmul(p_up, r_up[:, 0], p[0])
                    .addcmul_(r_up[:, 1], p[1])
                    .addcmul_(r_up[:, 2], p[2])
                )
                r_new = r_up[:, 0, None] * r[None, 0]
                r = r_new.addcmul_(r_up[:, 1, None], r[None, 1]).addcmul_(
                    r_up[:, 2, None], r[None, 2]
                )
            a = level.take(c.axis, 1)
            axes.append(torch.addcmul(r[:, 0] * a[0], r[:, 1], a[1]).addcmul_(r[:, 2], a[2]))
            rotations.append(r)
            positions.append(p)
        ee_rotation = torch.stack([rotations[d][:, :, row] for d, row in self.ee_rows], 2)
        return layout.to_nodes(axes, 1), layout.to_nodes(positions, 1), ee_rotation

    def evaluate(self, s: _Samples, q: Tensor) -> tuple[Tensor, ...]:
        """(world_axis, position, ee_rotation, error (m, B), pos_err, ang_err, cost)."""
        world_axis, position, ee_rotation = self.kinematics(s, q)
        e_pos = s.target_position - position[:, self.ees]  # (3, K, B)
        pos_err = norm0(e_pos).amax(0)
        if s.target_rotation is None:
            error, ang_err, kept_rotation = e_pos.flatten(0, 1), torch.zeros_like(pos_err), None
        else:
            omega, angle = rotation_error_soa(s.target_rotation, ee_rotation)
            error = torch.cat([e_pos.flatten(0, 1), omega.flatten(0, 1)])
            ang_err, kept_rotation = angle.amax(0), ee_rotation
        return world_axis, position, kept_rotation, error, pos_err, ang_err, (error * error).sum(0)

    def step_map(self, s: _Samples, q: Tensor) -> Tensor | None:
        """(J, J, B) what a joint step becomes at ``q`` (see :class:`_State`); a tree's
        steps are all feasible (``None``)."""
        return None

    def jacobian(self, s: _Samples, state: _State) -> Tensor:
        """(m, J, B): d(task error)/dq, mimic joints folded into their source's column,
        through the state's step map where it has one."""
        jac = self.task_jacobian(s, state.world_axis, state.position)
        if state.step_map is None:
            return jac
        return (jac[:, :, None] * state.step_map[None]).sum(1)

    def task_jacobian(self, s: _Samples, world_axis: Tensor | None, position: Tensor) -> Tensor:
        """(m, J, B): d(task error)/dq at joint axes and node positions (3, N, B)."""
        assert world_axis is not None
        lever = position[:, self.ees, None] - position[:, None]  # (3, K, N, B)
        turn = world_axis[:, None] * (self.mask * s.constants.rotates)  # (3, K, N, B)
        linear = _cross(turn, lever)
        if self.slides:
            linear = linear + world_axis[:, None] * (self.mask * s.constants.slides)
        node_jacobian = linear.flatten(0, 1)  # (3K, N, B)
        if self.orientation:
            node_jacobian = torch.cat([node_jacobian, turn.flatten(0, 1)])
        return self.fold(s, node_jacobian)

    def fold(self, s: _Samples, node_jacobian: Tensor) -> Tensor:
        """(m, N, B) d(task error)/d(node position) → (m, J, B) per joint, each mimic
        node's column folded into its source's."""
        jac = node_jacobian[:, self.group.joint_nodes]
        if self.mimic_nodes.numel():
            folded = node_jacobian[:, self.mimic_nodes] * s.multiplier
            jac = jac.index_add(1, self.mimic_columns, folded)
        return jac

    @staticmethod
    def step(jac: Tensor, e: Tensor, damping: Tensor) -> Tensor:
        """The LM step Δq (J, B) for (J (m, J, B), e (m, B), λ (B,))."""
        m, n = jac.shape[0], jac.shape[1]
        if jac.shape[-1] < SMALL_BATCH:  # few samples: torch's batched solver, fewer ops
            j = jac.permute(2, 0, 1)  # (B, m, J)
            jt = j.transpose(1, 2)
            eye = torch.eye(min(m, n), dtype=jac.dtype)
            if m <= n:
                a = j @ jt + damping[:, None, None] * eye
                return (jt @ torch.linalg.solve(a, e.T[..., None]))[..., 0].T
            a = jt @ j + damping[:, None, None] * eye
            return torch.linalg.solve(a, jt @ e.T[..., None])[..., 0].T
        if m <= n:
            columns = jac.permute(1, 0, 2)  # (J, m, B)
            a = columns[0][:, None] * columns[0][None]
            for j in range(1, n):
                a.addcmul_(columns[j][:, None], columns[j][None])
            a.diagonal(0, 0, 1).add_(damping[:, None])
            return (jac * cholesky_solve(a, e)[:, None]).sum(0)
        a = jac[0][:, None] * jac[0][None]
        for i in range(1, m):
            a.addcmul_(jac[i][:, None], jac[i][None])
        a.diagonal(0, 0, 1).add_(damping[:, None])
        return cholesky_solve(a, (jac * e[:, None]).sum(0))

    def project(self, s: _Samples, q: Tensor) -> Tensor:
        """Joint positions ``q`` (J, B) made feasible: inside the limits (continuous joints
        wrapped)."""
        return torch.where(
            s.wraps, wrap_angle(q), torch.minimum(torch.maximum(q, s.lower), s.upper)
        )

    def start(self, s: _Samples, q: Tensor) -> _State:
        q = self.project(s, q)
        world_axis, position, ee_rotation, error, pos_err, ang_err, cost = self.evaluate(s, q)
        count = q.shape[1]
        zeros = torch.zeros(count, dtype=torch.long)
        return _State(
            q, world_axis, position, ee_rotation, error, pos_err, ang_err, cost,
            torch.full_like(cost, self.settings.initial_damping), cost.clone(), zeros,
            zeros.clone(), zeros.clone(), q.clone(), pos_err.clone(), ang_err.clone(),
            self.step_map(s, q),
        )  # fmt: skip

    def random_start(self, s: _Samples, robot: Tensor, generator: torch.Generator) -> Tensor:
        """(J, B) the best of several random poses per sample by the task error before any
        step: :data:`CANDIDATES` in a full batch, more for the few samples left at the end,
        where an FK of many costs no more than of one (per-op overhead dominates)."""
        count = robot.shape[0]
        candidates = max(CANDIDATES, min(64, _FULL_BATCH // max(count, 1)))
        many = self.random_poses(robot, candidates, generator)
        return self.best_of(s, many.view(candidates, count, -1))

    def random_poses(self, robot: Tensor, copies: int, generator: torch.Generator) -> Tensor:
        """(copies · B, J) random joint positions inside the limits, ``copies`` for each of
        the samples of robots ``robot`` (B,), copy-major."""
        return random_joint_positions(self.group, robot.repeat(copies), generator)

    def best_of(self, s: _Samples, candidates: Tensor) -> Tensor:
        """(J, B) each sample's candidate of least :meth:`start_cost` among ``candidates``
        (C, B, J), each inside the limits."""
        c, count, _ = candidates.shape
        wide = s.keep(torch.arange(count).repeat(c))
        q = candidates.flatten(0, 1).T.contiguous()
        cost = self.start_cost(wide, q).view(c, count)
        return q[:, cost.argmin(0) * count + torch.arange(count)].contiguous()

    def start_cost(self, s: _Samples, q: Tensor) -> Tensor:
        """(B,) what a start ``q`` (J, B) is judged by: its task error."""
        return self.evaluate(s, q)[-1]

    def iterate(self, s: _Samples, state: _State) -> _State:
        """One LM iteration of every sample."""
        jac = self.jacobian(s, state)
        q, damping = state.q, state.damping
        delta = self.step(jac, state.error, damping)
        # A joint at a limit that the step pushes outwards is taken out of the step, so
        # that the others make up for it (projection alone stalls there).
        blocked = ~s.wraps & (((q <= s.lower) & (delta < 0)) | ((q >= s.upper) & (delta > 0)))
        if bool(blocked.any()):
            free = (~blocked).to(jac.dtype)
            delta = self.step(jac * free, state.error, damping) * free
        q_new = self.project(s, q + delta)
        world_axis, position, ee_rotation, error, pos_err, ang_err, cost = self.evaluate(s, q_new)
        better = cost < state.cost
        moved = _State(
            q_new, world_axis, position, ee_rotation, error, pos_err, ang_err, cost,
            damping * 0.3, state.window, state.steps, state.attempts, state.iterations,
            state.best_q, state.best_pos, state.best_ang, self.step_map(s, q_new),
        )  # fmt: skip
        out = state.merge(better, moved)
        out.damping = torch.where(better, damping * 0.3, damping * 4.0).clamp(1e-12, _MAX_DAMPING)
        out.steps = state.steps + 1
        out.iterations = state.iterations + 1
        return out

    def solve(
        self,
        s: _Samples,
        q: Tensor,
        generator: torch.Generator,
        robot: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Refine joint positions ``q`` (J, B), restarting stalled samples from random
        poses in the same batch; returns (q (J, B), position error (B,), angle error
        (B,), iterations (B,)), each sample the best attempt it made."""
        settings = self.settings
        pos_tol, ang_tol = settings.tolerance * 1e-2, settings.angle_tolerance * 1e-2
        count = q.shape[1]
        out_q, out_pos, out_ang = q.clone(), q.new_empty(count), q.new_empty(count)
        out_it = torch.zeros(count, dtype=torch.long)
        alive = torch.arange(count)
        state = self.start(s, q)
        while True:
            converged = (state.pos_err <= pos_tol) & (state.ang_err <= ang_tol)
            window_end = state.steps % _STALL_WINDOW == 0
            stalled = ~converged & (
                (state.damping >= _MAX_DAMPING)
                | (state.steps >= settings.max_iterations)
                | (window_end & (state.steps > 0) & (state.cost > 0.25 * state.window))
            )
            state.window = torch.where(window_end, state.cost, state.window)
            score, best = state.pos_err + state.ang_err, state.best_pos + state.best_ang
            improved = (converged | stalled) & (score < best)
            state.best_q = torch.where(improved, state.q, state.best_q)
            state.best_pos = torch.where(improved, state.pos_err, state.best_pos)
            state.best_ang = torch.where(improved, state.ang_err, state.best_ang)
            state.attempts = state.attempts + stalled.long()
            finished = converged | (stalled & (state.attempts > settings.restarts))
            restart = torch.nonzero(stalled & ~finished).squeeze(-1)
            if restart.numel():  # a fresh random start, in the same batch
                sub = s.keep(restart)
                new = self.start(sub, self.random_start(sub, robot[alive[restart]], generator))
                new.attempts, new.iterations = state.attempts[restart], state.iterations[restart]
                new.best_q = state.best_q[:, restart]
                new.best_pos, new.best_ang = state.best_pos[restart], state.best_ang[restart]
                state.put(restart, new)
            # Compact once enough samples are done: gathers cost as much as a step.
            if int(finished.sum()) * 8 > alive.numel() or bool(finished.all()):
                done = torch.nonzero(finished).squeeze(-1)
                rows = alive[done]
                out_q[:, rows] = state.best_q[:, done]
                out_pos[rows], out_ang[rows] = state.best_pos[done], state.best_ang[done]
                out_it[rows] = state.iterations[done]
                go = torch.nonzero(~finished).squeeze(-1)
                if go.numel() == 0:
                    break
                alive, state, s = alive[go], state.rows(go), s.keep(go)
            state = self.iterate(s, state)
        return out_q, out_pos, out_ang, out_it


def solve_spatial(
    group: TreeGroup,
    robot: Tensor,
    targets: IKTargets,
    generator: torch.Generator,
    settings: IKConfig,
    seed: Tensor | None = None,
    solver_type: type[SpatialSolver] = SpatialSolver,
    seeds_only: bool = False,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(joint positions (B, J), position error (B,), angle error (B,), iterations (B,)):
    LM from the best of several random starts by the task error, or from a seed where one
    is closer (``seed``: (B, J), or (B, S, J) for S seeds per sample), with up to
    ``settings.restarts`` random restarts of the samples that stall; ``seeds_only``: from
    exactly ``seed`` (B, J), projected into the limits, no random candidate competing (where
    each start leads); ``solver_type``: the LM (a closed chain's,
    :class:`~.loops.ClosedChainSolver`, keeps its loops closed)."""
    solver = solver_type(group, targets, settings)
    samples = solver.samples(robot, targets)
    if seeds_only and seed is not None:
        start = solver.project(samples, seed.to(group.dtype).T.contiguous())
    else:
        start = solver.random_start(samples, robot, generator)
        if seed is not None:  # seeds compete with the random candidates
            count, width = robot.shape[0], group.n_joints
            seeds = seed.to(start.dtype).view(count, -1, width).transpose(0, 1)
            wide = samples.keep(torch.arange(count).repeat(seeds.shape[0]))
            seeds = solver.project(wide, seeds.flatten(0, 1).T).T.view_as(seeds)
            start = solver.best_of(samples, torch.cat([seeds, start.T[None]]))
    q, pos, ang, iterations = solver.solve(samples, start, generator, robot)
    return q.T.contiguous(), pos, ang, iterations
