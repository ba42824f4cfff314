"""Closed chains: the passive joints from the actuated ones, exactly.

A closed chain is a :class:`~robot_embed.robots.tree.KinematicTree` with
:class:`~robot_embed.robots.tree.Loop` closures. Its forward kinematics start from the
actuated joints: the passive joints are solved from the loop residual ``r(q) = 0`` by a
batched damped Newton (Levenberg–Marquardt on the passive columns, each sample its own
damping), warm-started from a given pose (the previous sample of a sweep), so that a continuous
sweep of the inputs stays on one assembly branch. Without one, a pose is reached from the
rest pose along a straight path of its inputs (:func:`from_rest`): on the rest pose's
branch, as a mechanism assembled there and driven to those inputs would be. Every sample
reports its residual; one that cannot close is reported as not assembled (its best pose
kept), never NaN.

Hand-written, like :mod:`.spatial_ik`: no library assembles thousands of different
closed chains in one batch (Pinocchio and MuJoCo hold one model and solve one sample at a
time). Everything is batch last, as in :mod:`.fk`.

The residual rows: ``connect`` the difference of the two anchor points (3), ``weld`` that
and the skew part of ``R_a R_bᵀ`` (3 more, zero exactly when the frames align), ``joint``
``q_a - p(q_b) - Σ_j w_j q_j`` (1). The Jacobian is analytic (``ω × (x − p_j)`` for a
turning joint, ``ω`` for a sliding one, mimic joints folded into their source), and the
step solves the normal equations ``(GᵀG + λI) Δ = −Gᵀ r`` over the passive columns, so the
rows that a planar loop leaves dependent (its out-of-plane row) cost nothing.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields, replace
from functools import cached_property, lru_cache

import numpy as np
import torch
from torch import Tensor

from robot_embed.config.ik import IKConfig
from robot_embed.errors import InputError
from robot_embed.kinematics.fk import JointConstants, compose, joints_to_nodes, wrap_angle
from robot_embed.kinematics.ik_setup import IKTargets, random_joint_positions
from robot_embed.kinematics.levels import level_layout
from robot_embed.kinematics.spatial_ik import SMALL_BATCH, SpatialSolver, _Samples, cholesky_solve
from robot_embed.kinematics.table import TreeGroup, tree_groups
from robot_embed.robots.mjcf import joint_positions_from_qpos
from robot_embed.robots.tree import KinematicTree, coupling_terms, printable

#: A loop closes when its residual (metres, and radians for a weld) is at most this: a
#: micron, what the numbers of a file written to six or eight digits let a loop that
#: closes more than once over (a parallelogram of site connects) close to. The Newton goes
#: on to ``_STOP`` wherever it can.
ASSEMBLY_TOLERANCE = 1e-6
#: A joint direction that moves the loops by less than this per unit (a singular value of
#: the loop Jacobian) raises no rank (nor one below 100 times the loops' residual there:
#: :func:`_rank`).
_RANK_TOLERANCE = 1e-9
#: Newton stops once every residual row is below this (well past the tolerance).
_STOP = 1e-13
_MAX_DAMPING = 1e4
_MIN_DAMPING = 1e-14
#: Batches of at least this many samples go on with the unfinished ones alone once three
#: quarters have finished (:meth:`LoopSolver.assemble`).
_COMPACT = 256
#: Equal steps of the path from the rest pose's inputs to the asked ones (:func:`from_rest`):
#: fewer move a five-bar's path across its singularities (at 8, 6 % of its poses end on
#: another branch than at 64 steps; at 16, 3 %; four-bars, deltas, legs, grippers and
#: Stewart platforms agree with 64 steps from 4 on).
PATH_STEPS = 16
#: What IK's choice of a start adds to the task error of a candidate whose loops are open.
_OPEN_COST = 1e6
#: Newton iterations of each step before the last: a step this short closes in a few, and
#: one that has not closed within these has left the assembly (the path stops there).
_STEP_ITERATIONS = 12


def _cross(a: Tensor, b: Tensor) -> Tensor:
    return torch.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _matmul(a: Tensor, b: Tensor) -> Tensor:
    """(3, 3, ...) @ (3, 3, ...), batch last."""
    return sum(a[:, k, None] * b[None, k] for k in range(3))  # type: ignore[return-value]


def _apply(r: Tensor, v: Tensor) -> Tensor:
    """(3, 3, ...) @ (3, ...), batch last."""
    return r[:, 0] * v[0] + r[:, 1] * v[1] + r[:, 2] * v[2]


@dataclass
class LoopArrays:
    """Each sample's loop data, batch last (gathered and shrunk with the batch).

    Shapes (L frame closures, P joint couplings, T their most linear terms, B samples):
    rotation (3, 3, 2, L, B), xyz (3, 2, L, B) of the anchor frames in their nodes' frames;
    polynomial (5, P, B); weights (T, P, B) of the terms (0 where a coupling has fewer).
    """

    rotation: Tensor
    xyz: Tensor
    polynomial: Tensor
    weights: Tensor

    def take(self, rows: Tensor) -> LoopArrays:
        """Rows of the trailing axis."""
        return LoopArrays(*(getattr(self, f.name).index_select(-1, rows) for f in fields(self)))

    def keep(self, rows: Tensor) -> LoopArrays:
        """Rows of the trailing axis, unless it broadcasts (size 1)."""
        return self if self.xyz.shape[-1] == 1 else self.take(rows)


@dataclass
class _Plan:
    """The sparse Jacobian of :meth:`LoopSolver.plan`: for each (anchor, node) pair, the
    anchor (loop · 2 + side), the node, its row in the solver's level order, its flat
    target (loop · width + column), its mimic index (-1: none), its sign (+1 side 0, -1
    side 1), and for weld loops the same target among the weld rows; couplings: the
    (row, column) pairs of the followers, then of the drivers, that have a column among
    the plan's; terms: the (term, row, column) triples of the couplings' linear terms
    so. Where every pair's joint axis is a coordinate axis ±e_k, ``column`` holds each
    pair's k · rows + row (its world axis: column k of its frame) and the sign includes
    the axis's; else ``None``."""

    width: int
    anchor: Tensor
    node: Tensor
    row: Tensor
    column: Tensor | None
    target: Tensor
    mimic: Tensor
    sign: Tensor
    weld: Tensor
    weld_target: Tensor
    couplings: tuple[Tensor, Tensor, Tensor, Tensor]
    terms: tuple[Tensor, Tensor, Tensor]


@dataclass
class Assembly:
    """Closed-chain poses. Shapes: joint_positions (B, J) every joint, actuated and
    passive; residual (B,) the largest loop residual (metres, or radians for a weld's
    rotation); assembled (B,) bool: residual ≤ the tolerance; iterations (B,) Newton steps."""

    joint_positions: Tensor
    residual: Tensor
    assembled: Tensor
    iterations: Tensor


class LoopSolver:
    """The loops of one :class:`TreeGroup` (its trees share the loop structure, the anchors
    may differ): residuals, their Jacobians and the Newton assembly."""

    def __init__(self, group: TreeGroup, split: np.ndarray | None = None) -> None:
        first = group.trees[0]
        self._given_split = split
        if not first.loops:
            raise InputError(f"{printable(first.name)} closes no loop; it is a tree")
        self.group = group
        frames = [lp for lp in first.loops if lp.kind != "joint"]
        joints = [lp for lp in first.loops if lp.kind == "joint"]
        n = group.n_nodes
        # Owners of the anchor frames; -1 (the base) becomes node n, an identity frame.
        self.owners = torch.as_tensor(
            [[o if o >= 0 else n for o in lp.nodes] for lp in frames], dtype=torch.long
        ).reshape(-1, 2)
        self.on_base = self.owners == n  # (L, 2)
        # Frames are composed for the anchors' nodes and their ancestors alone (the EEs and
        # other nodes that no loop reads left out), in level order (each level a slice: no
        # gathers in the composition), read back by row: `_row` of a node (-1: left out),
        # `_order` of a row.
        kept = torch.nonzero(group.ancestors[:, self.owners[~self.on_base]].any(1))[:, 0]
        self._row = torch.full((n,), -1, dtype=torch.long)
        self._row[kept] = torch.arange(kept.numel())
        parents = group.parents[kept]
        parents = torch.where(parents >= 0, self._row[parents.clamp(min=0)], parents)
        layout = level_layout(parents, torch.tensor(first.depth)[kept], torch.arange(kept.numel()))
        self._levels = layout.in_level_order()
        self._order = kept[layout.order]
        self._row[self._order] = torch.arange(kept.numel())
        owner_rows = self._row[self.owners.clamp(max=n - 1)]
        self._owner_rows = torch.where(self.on_base, 0, owner_rows).flatten()  # base: masked
        self.weld = torch.as_tensor([lp.kind == "weld" for lp in frames], dtype=torch.bool)
        self.n_welds = int(self.weld.sum())
        self.followers = torch.as_tensor([lp.nodes[0] for lp in joints], dtype=torch.long)
        self.drivers = torch.as_tensor([lp.nodes[1] for lp in joints], dtype=torch.long)
        self.terms = torch.as_tensor(coupling_terms(joints)[0]).T  # (T, P), -1 padded
        ancestors = torch.cat([group.ancestors, torch.zeros(n, 1, dtype=torch.bool)], 1)
        # (2, L, N, 1): which nodes move each anchor.
        self.moves = ancestors[:, self.owners].permute(1, 2, 0).to(group.dtype)[..., None]
        column = torch.full((n,), -1, dtype=torch.long)
        column[group.joint_nodes] = torch.arange(group.n_joints)
        self.mimic_nodes = group.mimic_nodes
        self.mimic_columns = column[group.mimic_source[self.mimic_nodes]]
        self.column = column  # each node's joint column, -1 where it has none
        self._per_robot = self._robot_arrays(group.trees)
        self._plans: dict[tuple[int, ...], _Plan] = {}

    @cached_property
    def _split(self) -> np.ndarray:
        """(J,) bool: the passive columns, :func:`passive`'s unless given (on first use:
        picking them by rank takes the loop Jacobian this solver computes)."""
        if self._given_split is not None:
            return self._given_split
        return passive(self.group.trees[0])

    @cached_property
    def passive(self) -> Tensor:
        """The columns of the passive joints."""
        return torch.as_tensor(np.flatnonzero(self._split), dtype=torch.long)

    @cached_property
    def actuated(self) -> Tensor:
        """The columns of the actuated joints."""
        return torch.as_tensor(np.flatnonzero(~self._split), dtype=torch.long)

    def _robot_arrays(self, trees: Sequence[KinematicTree]) -> LoopArrays:
        dtype = self.group.dtype

        def stack(key: str, joint: bool, shape: tuple[int, ...]) -> Tensor:
            per_tree = [
                [getattr(lp, key) for lp in t.loops if (lp.kind == "joint") == joint] for t in trees
            ]
            return torch.as_tensor(
                np.asarray(per_tree, dtype=np.float64).reshape(len(trees), -1, *shape),
                dtype=dtype,
            )

        rotation = stack("rotation", False, (2, 3, 3))  # (R, L, 2, 3, 3)
        xyz = stack("xyz", False, (2, 3))  # (R, L, 2, 3)
        polynomial = stack("polynomial", True, (5,))  # (R, P, 5)
        weights = torch.as_tensor(  # (R, P, T)
            np.stack(
                [coupling_terms([lp for lp in t.loops if lp.kind == "joint"])[1] for t in trees]
            ),
            dtype=dtype,
        )
        return LoopArrays(
            rotation.permute(3, 4, 2, 1, 0).contiguous(),
            xyz.permute(3, 2, 1, 0).contiguous(),
            polynomial.permute(2, 1, 0).contiguous(),
            weights.permute(2, 1, 0).contiguous(),
        )

    def arrays(self, robot: Tensor) -> LoopArrays:
        """The loop data of samples of robots ``robot`` (B,), broadcast (not gathered) when
        every sample has the same robot (as :meth:`TreeGroup.sample_constants`)."""
        if robot.numel() and bool((robot == robot[0]).all()):
            robot = robot[:1]
        return self._per_robot.take(robot)

    # ------------------------------------------------------------------ residual
    def plan(self, columns: Tensor) -> _Plan:
        """Which (anchor, node) pairs feed which of the joint ``columns`` (a mimic node
        into its source's column): the Jacobian is built over these pairs only."""
        key = tuple(columns.tolist())
        if key not in self._plans:
            g = self.group
            where = {int(c): k for k, c in enumerate(columns.tolist())}
            entries = [
                (int(n), where[k], -1) for k, n in enumerate(g.joint_nodes.tolist()) if k in where
            ]
            entries += [
                (int(n), where[int(c)], m)
                for m, (n, c) in enumerate(
                    zip(self.mimic_nodes.tolist(), self.mimic_columns.tolist(), strict=True)
                )
                if int(c) in where
            ]
            pairs = [
                (lp * 2 + k, n, out, m, 1.0 if k == 0 else -1.0, lp)
                for lp in range(self.owners.shape[0])
                for k in range(2)
                for n, out, m in entries
                if self.moves[lp, k, n, 0] > 0
            ]
            t = torch.as_tensor
            anchor, node, out, mimic, sign, loop = zip(*pairs, strict=True) if pairs else ((),) * 6
            width = len(where)
            weld_row = torch.full((max(self.owners.shape[0], 1),), -1, dtype=torch.long)
            weld_row[torch.nonzero(self.weld).squeeze(-1)] = torch.arange(self.n_welds)
            loop_t = t(loop, dtype=torch.long)

            def coupled(nodes: Tensor) -> tuple[Tensor, Tensor]:
                """(rows, columns) of the coupling rows whose ``nodes`` have a column here."""
                found = [
                    (row, where[int(self.column[n])])
                    for row, n in enumerate(nodes.tolist())
                    if n >= 0 and int(self.column[n]) in where
                ]
                return t(found, dtype=torch.long).reshape(-1, 2).unbind(1)  # type: ignore[return-value]

            couplings = (*coupled(self.followers), *coupled(self.drivers))
            found = [
                (k, *pair)
                for k, nodes in enumerate(self.terms)
                for pair in zip(*coupled(nodes), strict=True)
            ]
            terms = t(found, dtype=torch.long).reshape(-1, 3).unbind(1)
            nodes = t(node, dtype=torch.long)
            row = self._row[nodes]
            sign_t = t(sign, dtype=self.group.dtype)
            column = None
            coordinate = _coordinate_axes(g.constants.axis[:, nodes])
            if coordinate is not None and pairs:
                column = coordinate[0] * int(self._order.numel()) + row
                sign_t = sign_t * coordinate[1]
            self._plans[key] = _Plan(
                width=width,
                anchor=t(anchor, dtype=torch.long),
                node=nodes,
                row=row,
                column=column,
                target=loop_t * width + t(out, dtype=torch.long),
                mimic=t(mimic, dtype=torch.long),
                sign=sign_t[:, None],
                weld=self.weld[loop_t] if pairs else torch.zeros(0, dtype=torch.bool),
                weld_target=(weld_row[loop_t] * width + t(out, dtype=torch.long))
                if pairs
                else torch.zeros(0, dtype=torch.long),
                couplings=couplings,
                terms=terms,  # type: ignore[arg-type]
            )
        return self._plans[key]

    def residual(
        self, constants: JointConstants, loops: LoopArrays, q: Tensor, multiplier: Tensor,
        offset: Tensor, columns: Tensor | None = None,
    ) -> tuple[Tensor, Tensor | None]:  # fmt: skip
        """The loop residual (C, B) at joint positions ``q`` (J, B), and its Jacobian
        (C, len(columns), B) over the joint ``columns`` (``None``: no Jacobian);
        ``multiplier``, ``offset``: (M, B) mimic data."""
        g = self.group
        mimic = (self.mimic_nodes, g.mimic_source[self.mimic_nodes], multiplier, offset)
        nodes = joints_to_nodes(q, g.joint_nodes, g.n_nodes, mimic, dim=0)
        batch = q.shape[1]
        plan = None if columns is None else self.plan(columns)
        rows: list[Tensor] = []
        jac_rows: list[Tensor] = []
        frames = self.owners.shape[0]
        if frames:
            order = self._order
            local_r, local_p = constants.take_nodes(order).local(nodes.index_select(0, order))
            rotation, position = compose(local_r, local_p, self._levels)  # by row
            r_own = rotation.index_select(2, self._owner_rows).view(3, 3, frames, 2, batch)
            p_own = position.index_select(1, self._owner_rows).view(3, frames, 2, batch)
            if self.on_base.any():  # an anchor on the base frame: identity, origin
                eye = torch.eye(3, dtype=q.dtype)[:, :, None, None, None]
                r_own = torch.where(self.on_base[..., None], eye, r_own)
                p_own = torch.where(self.on_base[..., None], 0.0, p_own)
            x = p_own + _apply(r_own, loops.xyz.transpose(1, 2))  # (3, L, 2, B)
            rows.append((x[:, :, 0] - x[:, :, 1]).flatten(0, 1))
            if self.n_welds:
                anchor_r = loops.rotation.transpose(2, 3)  # (3, 3, L, 2, B)
                r_frame = _matmul(r_own[:, :, self.weld], anchor_r[:, :, self.weld])
                m = _matmul(r_frame[:, :, :, 0], r_frame[:, :, :, 1].transpose(0, 1))
                skew = 0.5 * torch.stack([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
                rows.append(skew.flatten(0, 1))
            if plan is not None:
                jac_rows += self._frame_jacobian(plan, constants, x, rotation, position, multiplier)
        if self.followers.numel():
            qa, qb = nodes[self.followers], nodes[self.drivers.clamp(min=0)]
            qb = torch.where(self.drivers[:, None] >= 0, qb, torch.zeros_like(qb))
            p = loops.polynomial  # (5, P, B)
            value = p[0] + qb * (p[1] + qb * (p[2] + qb * (p[3] + qb * p[4])))
            if self.terms.numel():  # a padded term's weight is 0
                value = value + (loops.weights * nodes[self.terms.clamp(min=0)]).sum(0)
            rows.append(qa - value)
            if plan is not None:
                slope = p[1] + qb * (2 * p[2] + qb * (3 * p[3] + qb * 4 * p[4]))
                row_a, column_a, row_b, column_b = plan.couplings
                jac = q.new_zeros(self.followers.numel(), plan.width, batch)
                jac[row_a, column_a] = 1.0
                jac.index_put_((row_b, column_b), -slope[row_b], accumulate=True)
                term, row_t, column_t = plan.terms
                if term.numel():
                    weights = -loops.weights[term, row_t]
                    jac.index_put_((row_t, column_t), weights, accumulate=True)
                jac_rows.append(jac)
        residual = torch.cat(rows)
        return residual, None if plan is None else torch.cat(jac_rows)

    def _frame_jacobian(
        self, plan: _Plan, constants: JointConstants, x: Tensor, rotation: Tensor,
        position: Tensor, multiplier: Tensor,
    ) -> list[Tensor]:  # fmt: skip
        """The connect and weld rows of the Jacobian over ``plan``'s columns (``rotation``,
        ``position``: the frames by row of the solver's level order)."""
        frames, batch = self.owners.shape[0], x.shape[-1]
        node, row = plan.node, plan.row
        # world axes (3, Pr, B), each pair's
        if plan.column is not None:
            omega = rotation.flatten(1, 2).index_select(1, plan.column)
        else:
            omega = _apply(rotation, constants.axis.index_select(1, self._order))[:, row]
        weight = plan.sign
        if plan.mimic.numel() and bool((plan.mimic >= 0).any()):
            factor = torch.where(
                plan.mimic[:, None] >= 0, multiplier[plan.mimic.clamp(min=0)], torch.ones(())
            )
            weight = weight * factor
        turn = omega * (constants.rotates[node] * weight)
        lever = x.flatten(1, 2).index_select(1, plan.anchor) - position.index_select(1, row)
        linear = _cross(turn, lever)
        if bool(self.group.slides.any()):
            linear = linear + omega * (constants.slides[node] * weight)
        out = [x.new_zeros(3, frames * plan.width, batch).index_add_(1, plan.target, linear)]
        if self.n_welds:
            w = plan.weld
            out.append(
                x.new_zeros(3, self.n_welds * plan.width, batch).index_add_(
                    1, plan.weld_target[w], turn[:, w]
                )
            )
        return [block.view(-1, plan.width, batch) for block in out]

    # ------------------------------------------------------------------ Newton
    def assemble(
        self, constants: JointConstants, loops: LoopArrays, q: Tensor, bounds: Bounds,
        multiplier: Tensor, offset: Tensor, max_iterations: int = 50,
    ) -> tuple[Tensor, Tensor, Tensor]:  # fmt: skip
        """Solve the passive joints of ``q`` (J, B) (the actuated ones held) for a zero
        loop residual, starting from ``q``'s passive values: (q (J, B), the largest residual
        (B,), Newton iterations (B,)).

        Once most samples have finished, the batch goes on with the others alone (a few
        that cannot close would otherwise keep every sample in each iteration); each
        sample's steps are the same either way, bit for bit (the linear solver is the one
        the whole batch's size picks)."""
        passive = self.passive
        q = q.clone()
        if not passive.numel():  # every joint held: nothing to solve
            r, _ = self.residual(constants, loops, q, multiplier, offset)
            return q, self.size(r), torch.zeros(q.shape[1], dtype=torch.long)
        r, jac = self.residual(constants, loops, q, multiplier, offset, passive)
        cost = (r * r).sum(0)
        damping = torch.full_like(cost, 1e-9)
        iterations = torch.zeros(q.shape[1], dtype=torch.long)
        stalled = torch.zeros(q.shape[1], dtype=torch.bool)  # closed, and no step gains
        large = q.shape[1] >= SMALL_BATCH
        done: tuple[Tensor, Tensor, Tensor, Tensor] | None = None  # (rows, q, r, iterations)
        for _ in range(max_iterations):
            error = r.abs().amax(0)
            alive = (error > _STOP) & (damping < _MAX_DAMPING) & ~stalled
            if not bool(alive.any()):
                break
            if 4 * int(alive.sum()) <= alive.numel() and alive.numel() >= _COMPACT:
                done = _written(done, q, r, iterations)
                keep = torch.nonzero(alive)[:, 0]
                done = (done[0][keep], *done[1:])
                q, r, cost, damping, iterations, alive, error, stalled = (
                    t[..., keep] for t in (q, r, cost, damping, iterations, alive, error, stalled)
                )
                jac = None if jac is None else jac[..., keep]
                constants, loops = constants.keep(keep), loops.keep(keep)
                multiplier, offset = multiplier[:, keep], offset[:, keep]
                bounds = Bounds(*(t[:, keep] for t in (bounds.wraps, bounds.lower, bounds.upper)))
            if jac is None:  # the last step was expected to finish and did not
                r, jac = self.residual(constants, loops, q, multiplier, offset, passive)
            delta = _normal_step(jac, -r, damping, large)
            trial = q.clone()
            trial[passive] = bounds.project(q[passive] + delta, passive)
            # Newton converges quadratically: from 1e-7 one step reaches the stop, so the
            # Jacobian there is not needed (one fewer of the costliest evaluation).
            final = bool((error[alive] < 1e-7).all())
            columns = None if final else passive
            r_new, jac_new = self.residual(constants, loops, trial, multiplier, offset, columns)
            cost_new = (r_new * r_new).sum(0)
            better = alive & (cost_new < cost)  # NaN compares false: never taken
            # A loop that closes more than once over, by a file's rounded numbers, has a
            # floor above the stop: there, within the tolerance, a step that gains less
            # than a thousandth of the cost, as its linear model foresaw (a step that
            # overshoots near a singularity is damped and tried again), ends the sample.
            flat = alive & (error <= ASSEMBLY_TOLERANCE) & ~(cost_new < 0.999 * cost)
            if bool(flat.any()):  # rare: most samples gain all in the step (a consistent loop)
                foreseen = (r + (jac * delta[None]).sum(1)).pow(2).sum(0)
                stalled |= flat & ~(foreseen < 0.999 * cost)
            if bool(better.all()):  # the common Newton step: every sample moves
                q, r, jac, cost = trial, r_new, jac_new, cost_new
            else:
                q = torch.where(better, trial, q)
                r = torch.where(better, r_new, r)
                jac = None if jac_new is None else torch.where(better, jac_new, jac)
                cost = torch.where(better, cost_new, cost)
            damping = torch.where(
                better, (damping * 0.1).clamp(min=_MIN_DAMPING), damping * 10.0
            ).where(alive, damping)
            iterations = iterations + alive.long()
        if done is not None:
            _, q, r, iterations = _written(done, q, r, iterations)
        return q, self.size(r), iterations

    def size(self, r: Tensor) -> Tensor:
        """(B,) the largest loop residual: the worst anchor distance, weld rotation or
        coupling error (not one coordinate)."""
        frames = self.owners.shape[0]
        parts = []
        if frames:
            parts.append(r[: 3 * frames].view(3, frames, -1).pow(2).sum(0).sqrt().amax(0))
        if self.n_welds:
            w = r[3 * frames : 3 * frames + 3 * self.n_welds].view(3, self.n_welds, -1)
            parts.append(w.pow(2).sum(0).sqrt().asin().amax(0))
        if self.followers.numel():
            parts.append(r[3 * frames + 3 * self.n_welds :].abs().amax(0))
        return torch.stack(parts).amax(0)


@dataclass
class Bounds:
    """Joint limits of a batch, batch last: wraps, lower, upper (J, B)."""

    wraps: Tensor
    lower: Tensor
    upper: Tensor

    def project(self, q: Tensor, columns: Tensor) -> Tensor:
        """Joint positions of ``columns`` inside their limits (continuous ones wrapped)."""
        wraps, lower, upper = self.wraps[columns], self.lower[columns], self.upper[columns]
        inside = torch.minimum(torch.maximum(q, lower), upper)
        return torch.where(wraps, wrap_angle(q), inside) if bool(wraps.any()) else inside


def _coordinate_axes(axis: Tensor) -> tuple[Tensor, Tensor] | None:
    """For joint axes (3, K, R) (each of K joints' in R robots) that are all coordinate axes
    ±e_k, the same in every robot: (k (K,), the sign (K,)); else ``None``. The world axis
    of such a joint is ± column k of its frame: one gather, bit for bit the product."""
    hot = axis.abs().argmax(0)  # (K, R)
    value = axis.gather(0, hot[None])[0]
    same = bool((hot == hot[:, :1]).all() and (value == value[:, :1]).all())
    if same and bool((value.abs() == 1).all() and (axis.abs().sum(0) == 1).all()):
        return hot[:, 0], value[:, 0]
    return None


def _written(
    done: tuple[Tensor, Tensor, Tensor, Tensor] | None, q: Tensor, r: Tensor, iterations: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The whole batch's (rows, q, r, iterations) with the current batch's written into its
    rows (``done`` ``None``: the current batch is the whole one)."""
    if done is None:
        return torch.arange(q.shape[1]), q.clone(), r.clone(), iterations.clone()
    rows, all_q, all_r, all_iterations = done
    all_q[:, rows], all_r[:, rows], all_iterations[rows] = q, r, iterations
    return rows, all_q, all_r, all_iterations


def _normal_step(jac: Tensor, e: Tensor, damping: Tensor, large: bool) -> Tensor:
    """Δ (P, B) of ``(JᵀJ + λI) Δ = Jᵀ e`` for J (C, P, B), e (C, B), λ (B,); ``large``:
    by the hand-written Cholesky (fastest for many samples), else torch's batched solver."""
    a = jac[0][:, None] * jac[0][None]  # (P, P, B), one row at a time (fewest ops)
    b = jac[0] * e[0]
    for i in range(1, jac.shape[0]):
        a.addcmul_(jac[i][:, None], jac[i][None])
        b.addcmul_(jac[i], e[i])
    a.diagonal(0, 0, 1).add_(damping[:, None])
    if large:
        return cholesky_solve(a, b)
    return torch.linalg.solve(a.permute(2, 0, 1), b.T[..., None])[..., 0].T


# ---------------------------------------------------------------------- passive joints
def passive(tree: KinematicTree) -> np.ndarray:
    """(J,) bool over the DOF columns: the passive joints of a closed chain (none of a tree),
    the ones the loops set: as many as the independent loop equations.

    Picked greedily from the deepest joint up, among the joints no actuator drives (where
    the tree names its actuated joints; else among all, so that the inputs are the joints
    nearest the base): a joint is passive when its column of the loop Jacobian at the rest
    pose raises the rank. Where the joints no actuator drives outnumber the equations (an
    underactuated chain: Menagerie's Cassie with its springs, the 2F-85 with its spring links),
    the rest of them are inputs too (*free*: :func:`summary`), so that the inputs always set
    the pose and IK moves every degree of freedom.
    """
    if not tree.loops:
        return np.zeros(tree.n_joints, dtype=bool)
    if tree.actuated is None:
        every = np.ones(tree.n_joints, dtype=bool)
        return _independent(*_rest_jacobian(tree, every), every)
    candidates = _undriven(tree)
    jac, residual = _loop_rows_at(tree, rest_positions(tree)[None])  # (1, C, J), (1,)
    if _rank(jac[0][:, candidates], residual[0]) == int(candidates.sum()):
        return candidates  # the loops fix every joint no actuator drives
    return _independent(*_rest_jacobian(tree, candidates), candidates)


def _loop_rows_at(tree: KinematicTree, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, C, J) the loop Jacobian and (P,) the loop residual at the joint positions
    ``poses`` (P, J): what the rank of the loops at a pose reads (:func:`_rank`)."""
    return loop_jacobian(tree, poses), loop_residual(tree, torch.as_tensor(poses)).numpy()


def _rank(jac: np.ndarray, residual: float) -> int:
    """The rank of a loop Jacobian (C, J) at a pose whose loops have ``residual``. A loop
    that closes more than once over (a parallelogram of site connects, as ToddlerBot's
    neck) has singular values of 0 where the file's numbers are exact; rounded to eight
    digits, of the order of its residual where it closes (1e-8), which are none either."""
    floor = 100.0 * float(residual) if residual <= ASSEMBLY_TOLERANCE else 0.0
    return int(np.linalg.matrix_rank(jac, tol=max(_RANK_TOLERANCE, floor)))


@lru_cache(maxsize=256)
def _near_rest(tree: KinematicTree) -> tuple[np.ndarray, np.ndarray]:
    """(P, C, J) the loop Jacobian, and (P,) the loop residual, at the rest pose, then at up
    to 8 poses assembled from the rest pose with every joint moved up to 0.1 rad (the
    actuated ones held there): a rest pose with links in line (a singular one) has a rank
    below the loops'."""
    rest = rest_positions(tree)
    rng = np.random.default_rng(0)
    moved = rest + rng.uniform(-0.1, 0.1, (8, rest.size))
    solver = _undriven_solver(tree)
    out = _assemble(solver, torch.as_tensor(moved), ASSEMBLY_TOLERANCE, 50)
    poses = np.concatenate([rest[None], out.joint_positions[out.assembled].numpy()])
    jacs, residuals = _loop_rows_at(tree, poses)
    rows = np.cumsum([0, *(lp.rows for lp in tree.loops)])
    bad = [
        lp.name
        for lp, start, end in zip(tree.loops, rows[:-1], rows[1:], strict=True)
        if not np.isfinite(jacs[0, start:end]).all()
    ]
    if bad or not np.isfinite(residuals[0]):  # a coupling's polycoef that overflows there
        names = ", ".join(printable(n) for n in bad or [lp.name for lp in tree.loops])
        raise InputError(
            f"{printable(tree.name)}: its loop equations ({names}) are not finite at the rest "
            "pose; check the numbers of those equalities (a polycoef or anchor too large)"
        )
    return jacs, residuals


def _rest_jacobian(tree: KinematicTree, columns: np.ndarray) -> tuple[np.ndarray, float]:
    """(C, J) the loop Jacobian at the rest pose, and its loop residual there, or near it
    where its ``columns`` there have a lower rank than at an assembled pose nearby
    (:func:`_near_rest`)."""
    jacs, residuals = _near_rest(tree)
    ranks = [_rank(jac[:, columns], r) for jac, r in zip(jacs, residuals, strict=True)]
    best = int(np.argmax(ranks))  # the rest pose's where none is larger
    return jacs[best], float(residuals[best])


@lru_cache(maxsize=64)
def _undriven_solver(tree: KinematicTree) -> LoopSolver:
    """The solver of one robot whose passive joints are all it has that no actuator
    drives (:func:`_undriven`): what finds the rest pose, before :func:`passive` picks."""
    return LoopSolver(TreeGroup.from_trees([tree]), _undriven(tree))


def _undriven(tree: KinematicTree) -> np.ndarray:
    """(J,) bool: the joints no actuator drives; where the tree names none, the passive
    joints by rank at ``qpos0``, where the loops close."""
    if tree.actuated is None:
        jac, residual = _loop_rows_at(tree, _qpos0(tree)[None])
        return _independent(jac[0], float(residual[0]), np.ones(tree.n_joints, dtype=bool))
    return ~tree.actuated_nodes[tree.joint_nodes]


def free_joints(tree: KinematicTree) -> np.ndarray:
    """(J,) bool: a closed chain's *free* inputs, the joints that no actuator drives and the
    loops do not set (an underactuated chain's springs, a ball-jointed rod's spin). Random
    poses hold them at their rest values: nothing drives them there."""
    if not tree.loops or tree.actuated is None:
        return np.zeros(tree.n_joints, dtype=bool)
    return _undriven(tree) & ~passive(tree)


def _independent(jac: np.ndarray, residual: float, candidates: np.ndarray) -> np.ndarray:
    """(J,) bool: of the ``candidates`` columns, from the last one back, those that raise
    the rank of the loop Jacobian ``jac`` (C, J) at a pose whose loops close to
    ``residual``."""
    chosen: list[int] = []
    rank = 0
    for column in np.flatnonzero(candidates)[::-1]:
        trial = _rank(jac[:, [*chosen, column]], residual)
        if trial > rank:
            chosen.append(int(column))
            rank = trial
    out = np.zeros(candidates.shape[0], dtype=bool)
    out[chosen] = True
    return out


def passive_nodes(tree: KinematicTree) -> np.ndarray:
    """(N,) bool: the nodes of a closed chain that are not its inputs: its passive joints
    (:func:`passive`, by rank where no actuator names the inputs, the ones the exact FK
    solves) and its mimic joints (their sources set them); none of a tree."""
    out = np.zeros(tree.n_nodes, dtype=bool)
    if not tree.loops:
        return out
    out[tree.joint_nodes] = passive(tree)
    return out | (tree.movable & (tree.mimic_source >= 0))


def rest_positions(tree: KinematicTree) -> np.ndarray:
    """(J,) the rest pose: the file's ``qpos0`` where it has one (MJCF), else 0, inside
    the limits; a closed chain's with its loops closed (:func:`_closed_rest`)."""
    if tree.loops:
        return _closed_rest(tree).copy()
    return np.clip(
        _qpos0(tree), tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
    )


def _rest_poses(group: TreeGroup) -> Tensor:
    """(R, J) float64 the rest pose of each robot of ``group``."""
    return torch.as_tensor(np.stack([rest_positions(t) for t in group.trees]))


def _qpos0(tree: KinematicTree) -> np.ndarray:
    """(J,) the file's ``qpos0`` (MJCF), else 0, limits or not."""
    if tree.source is None:
        return np.zeros(tree.n_joints)
    qpos = np.concatenate([np.asarray(v, dtype=np.float64) for v in tree.source.qpos0])
    return joint_positions_from_qpos(tree, qpos[None])[0]


@lru_cache(maxsize=4096)
def _closed_rest(tree: KinematicTree) -> np.ndarray:
    """A closed chain's rest pose: ``qpos0`` where it lies inside the limits and closes the
    loops (MuJoCo's compiler places the anchors of body ``connect``s and of ``weld``s at
    ``qpos0``: every family of :mod:`~robot_embed.robots.linkages`). Else an assembled pose
    inside the limits, the first of:

    - the file's first keyframe that assembles (Menagerie's Cassie: its ``qpos0`` puts the
      feet and foot cranks at 0, outside their range -140..-30°, and clipping it opens
      loops that no pose near it closes: a foot at -30° needs its crank at -26°);
    - where the loops close at ``qpos0``: its inputs moved to the middle of the limits of
      those outside, along :func:`from_rest`'s path with the limits held at its end only,
      on ``qpos0``'s branch (from a singular ``qpos0``, as Cassie's plantar rods in line
      with their cranks, no path starts);
    - ``qpos0`` clipped, its passive joints solved from there (the sites of a ``connect``
      that meet away from ``qpos0``);
    - else ``qpos0`` clipped (:func:`check_loops` then names the loops that do not close).

    The loops are solved for the joints no actuator drives (:func:`passive` picks among them
    at this pose)."""
    q0 = _qpos0(tree)
    inside = np.clip(q0, tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes])
    closes = float(loop_residual(tree, torch.as_tensor(q0)[None])[0]) <= ASSEMBLY_TOLERANCE
    if closes and np.array_equal(inside, q0):
        return inside
    solver = _undriven_solver(tree)
    keys = tree.source.keyframes if tree.source is not None else ()
    if keys:
        starts = joint_positions_from_qpos(tree, np.asarray(keys, dtype=np.float64))
        out = _assemble(solver, torch.as_tensor(starts), ASSEMBLY_TOLERANCE, 50)
        if bool(out.assembled.any()):
            return out.joint_positions[int(out.assembled.nonzero()[0, 0])].numpy()
    if closes:
        lower, upper = _input_range(solver)
        inputs = q0[solver.actuated.numpy()]
        goal = np.where((inputs >= lower) & (inputs <= upper), inputs, (lower + upper) / 2)
        out = from_rest(solver, torch.as_tensor(q0)[None], torch.as_tensor(goal)[None], free=True)
        if bool(out.assembled[0]):
            return out.joint_positions[0].numpy()
    out = _assemble(solver, torch.as_tensor(inside)[None], ASSEMBLY_TOLERANCE, 50)
    if bool(out.assembled[0]):
        return out.joint_positions[0].numpy()
    return inside


@lru_cache(maxsize=64)
def _solver(tree: KinematicTree) -> LoopSolver:
    """The loop solver of one robot (kept: sweeps and checks call it per pose)."""
    return LoopSolver(TreeGroup.from_trees([tree]))


def _setup(solver: LoopSolver, robot: Tensor) -> tuple[JointConstants, LoopArrays, Tensor, Tensor]:
    g = solver.group
    _, _, multiplier, offset = g.mimic(robot)
    return (
        g.sample_constants(robot),
        solver.arrays(robot),
        multiplier.T.contiguous(),
        offset.T.contiguous(),
    )


def loop_jacobian(tree: KinematicTree, joint_positions: np.ndarray) -> np.ndarray:
    """(B, C, J) the loop Jacobian at joint positions (B, J)."""
    solver = _solver(tree)
    q = torch.as_tensor(joint_positions, dtype=torch.float64).T.contiguous()
    robot = torch.zeros(q.shape[1], dtype=torch.long)
    constants, loops, multiplier, offset = _setup(solver, robot)
    _, jac = solver.residual(constants, loops, q, multiplier, offset, torch.arange(tree.n_joints))
    assert jac is not None
    return jac.permute(2, 0, 1).numpy()


def _rest_rank(tree: KinematicTree) -> int:
    """The rank of the loop Jacobian at the rest pose (or near it, where the rest pose is
    singular: :func:`_rest_jacobian`): the independent loop equations."""
    return _rank(*_rest_jacobian(tree, np.ones(tree.n_joints, dtype=bool)))


def mobility(tree: KinematicTree) -> int:
    """Degrees of freedom of the closed chain: joints minus the rank of the loop Jacobian
    at the rest pose (the joints of a tree)."""
    return tree.n_joints - (_rest_rank(tree) if tree.loops else 0)


def loop_residual(tree: KinematicTree, joint_positions: Tensor) -> Tensor:
    """(B,) the largest loop residual of ``tree`` at joint positions (B, J) (0: closed)."""
    if not tree.loops:
        return torch.zeros(joint_positions.shape[0], dtype=torch.float64)
    solver = _solver(tree)
    robot = torch.zeros(joint_positions.shape[0], dtype=torch.long)
    return loop_residuals(solver.group, robot, joint_positions, solver)


def loop_residuals(
    group: TreeGroup, robot: Tensor, joint_positions: Tensor, solver: LoopSolver | None = None
) -> Tensor:
    """(B,) the largest loop residual of each sample (robot (B,), joint positions (B, J))."""
    solver = solver or LoopSolver(group)
    constants, loops, multiplier, offset = _setup(solver, robot)
    q = joint_positions.to(group.dtype).T.contiguous()
    r, _ = solver.residual(constants, loops, q, multiplier, offset)
    return solver.size(r)


def bounds(group: TreeGroup, robot: Tensor) -> Bounds:
    """The joint limits of samples of robots ``robot`` (B,), batch last."""
    joints = group.joint_nodes
    return Bounds(
        group.wraps.index_select(0, robot)[:, joints].T.contiguous(),
        group.lower.index_select(0, robot)[:, joints].T.contiguous(),
        group.upper.index_select(0, robot)[:, joints].T.contiguous(),
    )


def assemble(
    tree: KinematicTree,
    actuated: Tensor,
    start: Tensor | None = None,
    tolerance: float = ASSEMBLY_TOLERANCE,
    max_iterations: int = 50,
) -> Assembly:
    """Closed-chain poses from the actuated joints: the passive ones solved exactly, warm
    from ``start`` (the previous pose of a sweep), or without one, on the rest pose's
    assembly branch (:func:`from_rest`).

    Shapes: actuated (B, A) the actuated joints' positions, in DOF order
        (``tree.dof_names`` with :func:`passive` false); start (B, J) or (J,) every joint's
        starting position (its passive values are the warm start).
    """
    solver = _solver(tree)
    count = actuated.shape[0]
    if actuated.ndim != 2 or actuated.shape[1] != solver.actuated.numel():
        raise InputError(
            f"expected actuated joint positions of shape (B, {solver.actuated.numel()}), "
            f"got {tuple(actuated.shape)}"
        )
    if start is None:
        rest = torch.as_tensor(rest_positions(tree)).expand(count, -1)
        return from_rest(solver, rest, actuated, None, tolerance, max_iterations)
    q = start.double().expand(count, tree.n_joints).clone()
    q[:, solver.actuated] = actuated.double()
    return _assemble(solver, q, tolerance, max_iterations)


def assemble_rows(
    trees: Sequence[KinematicTree], robot: Tensor, q: Tensor, rest: bool = False
) -> Assembly:
    """Joint positions ``q`` (B, J_max) of the robots ``trees[robot]`` (``robot`` (B,))
    with each closed chain's passive joints solved from its own (the warm start), the
    actuated joints held (clipped to their limits): the pose a (learned) answer's inputs
    command, its loops closed. ``rest``: each pose driven from its robot's rest pose
    towards the inputs instead, as far as its loops stay closed (:func:`from_rest` with
    ``stop``): on the rest pose's branch whatever ``q``'s passive joints, the inputs
    themselves where the path reaches them (a continuous one turned the short way), else
    the last point of the path that closed. A pose that cannot close keeps the solver's
    best try; a tree's row is as given (residual 0); the poses keep ``q``'s dtype. One
    solver per loop structure (:func:`~.table.tree_groups`), where :func:`assemble`
    builds one per robot."""
    out = q.clone()
    residual = torch.zeros(q.shape[0], dtype=torch.float64)
    iterations = torch.zeros(q.shape[0], dtype=torch.long)
    for rows, local, solver in _closed_rows(trees, robot):
        width = solver.group.n_joints
        start = q[rows, :width].double()
        if rest:  # a continuous input turns the short way from its rest value
            begin = _rest_poses(solver.group)[local]
            goal, at = start[:, solver.actuated], begin[:, solver.actuated]
            wraps = bounds(solver.group, local).wraps[solver.actuated].T
            goal = torch.where(wraps, at + wrap_angle(goal - at), goal)
            pose = from_rest(solver, begin, goal, local, stop=True)
        else:
            pose = _assemble(solver, start, ASSEMBLY_TOLERANCE, 50, local)
        out[rows, :width] = pose.joint_positions.to(out.dtype)
        residual[rows], iterations[rows] = pose.residual, pose.iterations
    return Assembly(out, residual, residual <= ASSEMBLY_TOLERANCE, iterations)


def residual_rows(trees: Sequence[KinematicTree], robot: Tensor, q: Tensor) -> Tensor:
    """(B,) the largest loop residual at joint positions ``q`` (B, J_max) of the robots
    ``trees[robot]``; 0 for a tree's row."""
    residual = torch.zeros(q.shape[0], dtype=torch.float64)
    for rows, local, solver in _closed_rows(trees, robot):
        width = solver.group.n_joints
        residual[rows] = loop_residuals(solver.group, local, q[rows, :width].double(), solver)
    return residual


def _closed_rows(
    trees: Sequence[KinematicTree], robot: Tensor
) -> Iterator[tuple[Tensor, Tensor, LoopSolver]]:
    """For each loop structure among the closed chains of ``trees[robot]``: its rows of
    ``robot`` (B,), their robots' indices in its group, and its solver."""
    closed = [r for r in robot.unique().tolist() if trees[r].loops]
    for members, group in tree_groups([trees[r] for r in closed]):
        ids = torch.as_tensor([closed[m] for m in members])
        rows = torch.nonzero(torch.isin(robot, ids))[:, 0]
        yield rows, torch.searchsorted(ids, robot[rows]), LoopSolver(group)  # ids ascending


def _assemble(
    solver: LoopSolver,
    q: Tensor,
    tolerance: float,
    max_iterations: int,
    robot: Tensor | None = None,
    free: bool = False,
) -> Assembly:
    """Assembled poses warm from ``q`` (B, J); ``free``: the joint limits not held."""
    if robot is None:
        robot = torch.zeros(q.shape[0], dtype=torch.long)
    constants, loops, multiplier, offset = _setup(solver, robot)
    limits = bounds(solver.group, robot)
    if free:
        limits = Bounds(limits.wraps, torch.full_like(limits.lower, -math.inf),
                        torch.full_like(limits.upper, math.inf))  # fmt: skip
    soa = q.T.contiguous()
    soa[solver.actuated] = limits.project(soa[solver.actuated], solver.actuated)
    out, residual, iterations = solver.assemble(
        constants, loops, soa, limits, multiplier, offset, max_iterations
    )
    return Assembly(out.T.contiguous(), residual, residual <= tolerance, iterations)


def from_rest(
    solver: LoopSolver,
    rest: Tensor,
    inputs: Tensor,
    robot: Tensor | None = None,
    tolerance: float = ASSEMBLY_TOLERANCE,
    max_iterations: int = 50,
    free: bool = False,
    stop: bool = False,
) -> Assembly:
    """Poses for the actuated ``inputs`` (B, A) on the assembly branch of the rest poses
    ``rest`` (B, J) (of robots ``robot`` (B,) of the solver's group): the inputs moved from
    the rest pose's to theirs along a straight line in :data:`PATH_STEPS` equal steps, each
    assembled warm from the step before, all samples in one batch. Newton from the rest
    pose alone lands on another branch for a sixth of four-bar inputs and a quarter of
    five-bar and leg ones. A sample whose loops do not close at some step stops there, not
    assembled (its pose and residual those of that step): its inputs cannot be reached
    from the rest pose without breaking a loop. ``free``: the joint limits are held at the
    last step only (a path from a pose outside them). ``stop``: such a sample keeps the
    pose of its last step that closed, assembled, its inputs that far along their path
    (where a mechanism driven towards them would jam)."""
    count, columns = inputs.shape[0], solver.actuated
    robot = torch.zeros(count, dtype=torch.long) if robot is None else robot
    q = rest.double().clone()
    begin, end = q[:, columns].clone(), inputs.double()
    residual = q.new_zeros(count)
    if stop:  # a sample that stops at once stays at its rest pose: its own residual
        residual = loop_residuals(solver.group, robot, q, solver)
    iterations = torch.zeros(count, dtype=torch.long)
    moving = torch.ones(count, dtype=torch.bool)
    for step in range(1, PATH_STEPS + 1):
        rows = torch.nonzero(moving)[:, 0]
        if not rows.numel():
            break
        trial = q[rows]
        trial[:, columns] = torch.lerp(begin[rows], end[rows], step / PATH_STEPS)
        last = step == PATH_STEPS
        budget = max_iterations if last else _STEP_ITERATIONS
        out = _assemble(solver, trial, tolerance, budget, robot[rows], free and not last)
        iterations[rows] += out.iterations
        moving[rows] = out.assembled
        if stop:  # the step that opened a loop is not taken
            kept = out.assembled
            q[rows[kept]], residual[rows[kept]] = out.joint_positions[kept], out.residual[kept]
        else:
            q[rows], residual[rows] = out.joint_positions, out.residual
    return Assembly(q, residual, residual <= tolerance if stop else moving, iterations)


def input_range(tree: KinematicTree) -> tuple[np.ndarray, np.ndarray]:
    """(A,) lower and upper bounds of a closed chain's inputs to draw from: their limits,
    ±π where a turn has none; a free input's both its rest value (:func:`free_joints`)."""
    return _input_range(_solver(tree))


def _input_range(solver: LoopSolver) -> tuple[np.ndarray, np.ndarray]:
    g, columns = solver.group, solver.actuated
    lower = g.lower[0, g.joint_nodes][columns].clamp(min=-math.pi).numpy()
    upper = g.upper[0, g.joint_nodes][columns].clamp(max=math.pi).numpy()
    tree, inputs = g.trees[0], columns.numpy()
    if tree.actuated is not None and _undriven(tree)[inputs].any():  # free inputs: at rest
        free = free_joints(tree)[inputs]  # (the rest pose's own search has none)
        lower[free] = upper[free] = rest_positions(tree)[inputs][free]
    return lower, upper


def _rest_inputs(tree: KinematicTree, solver: LoopSolver) -> np.ndarray:
    """(1, A) the actuated joints at the rest pose."""
    return rest_positions(tree)[None, solver.actuated.numpy()]


def _assemble_inputs(tree: KinematicTree, solver: LoopSolver, inputs: np.ndarray) -> Assembly:
    """Poses for actuated inputs (B, A), each on the rest pose's branch (:func:`from_rest`)."""
    rest = torch.as_tensor(rest_positions(tree)).expand(inputs.shape[0], -1)
    return from_rest(solver, rest, torch.as_tensor(inputs))


def sweep(
    tree: KinematicTree,
    actuated: Tensor,
    start: Tensor | None = None,
    tolerance: float = ASSEMBLY_TOLERANCE,
) -> Assembly:
    """A continuous sweep of the inputs (T, A), each pose warm-started from the one before
    (the first from ``start`` or the rest pose): the chain stays on one assembly branch."""
    solver = _solver(tree)
    q = torch.as_tensor(rest_positions(tree)) if start is None else start.double().reshape(-1)
    poses, residuals, iterations = [], [], []
    for row in actuated.double():
        q = q.clone()
        q[solver.actuated] = row
        one = _assemble(solver, q[None], tolerance, 50)
        q = one.joint_positions[0]
        poses.append(q)
        residuals.append(one.residual)
        iterations.append(one.iterations)
    residual = torch.cat(residuals)
    return Assembly(torch.stack(poses), residual, residual <= tolerance, torch.cat(iterations))


def check_loops(tree: KinematicTree, samples: int = 64) -> None:
    """Refuse a closed chain that cannot move or cannot close, in one line: one whose loops
    leave no joint free (over-constrained: mobility 0), or whose loops close neither at the
    rest pose nor at any of ``samples`` random inputs (each from the rest pose,
    :func:`from_rest`).

    Raises:
        InputError: naming the robot and why.
    """
    if not tree.loops:
        return
    rows = sum(lp.rows for lp in tree.loops)
    free = mobility(tree)
    if free < 1:
        raise InputError(
            f"{printable(tree.name)}: over-constrained: {len(tree.loops)} loop closure(s) add "
            f"{rows} equations and leave none of its {tree.n_joints} joints free to move; "
            "remove a closure or a weld"
        )
    solver = _solver(tree)
    lower, upper = _input_range(solver)
    u = np.random.default_rng(0).random((samples, lower.size))
    out = _assemble_inputs(
        tree, solver, np.concatenate([_rest_inputs(tree, solver), lower + (upper - lower) * u])
    )
    if not bool(out.assembled.any()):
        worst = [lp.name for lp in tree.loops]
        raise InputError(
            f"{printable(tree.name)}: its loops ({', '.join(printable(n) for n in worst)}) close "
            f"at no input tried (rest pose and {samples} random ones; smallest residual "
            f"{float(out.residual.min()):.3g}); check the anchors and link lengths"
        )


# ---------------------------------------------------------------------- IK
class ClosedChainSolver(SpatialSolver):
    """The LM of :mod:`.spatial_ik` on a closed chain, its loops held closed by projection:
    every pose it tries is assembled (the passive joints solved from the actuated ones by
    the Newton above, warm-started from the pose before), and its steps move the actuated
    joints through the reduced Jacobian ``J_a − J_p (G_pᵀG_p)⁻¹ G_pᵀ G_a`` (how the EEs move
    when the actuated joints do and the loops stay closed). A pose that does not assemble
    counts its loop residual as task error, so it is never taken nor reported solved."""

    def __init__(self, group: TreeGroup, targets: IKTargets, settings: IKConfig) -> None:
        super().__init__(group, targets, settings)
        self.loops = LoopSolver(group)
        self.every = torch.arange(group.n_joints)
        self.free = bool(free_joints(group.trees[0]).any())

    def samples(self, robot: Tensor, targets: IKTargets) -> _Samples:
        return replace(super().samples(robot, targets), extra=self.loops.arrays(robot))

    def project(self, s: _Samples, q: Tensor) -> Tensor:
        q = super().project(s, q)
        limits = Bounds(s.wraps, s.lower, s.upper)
        return self.loops.assemble(s.constants, s.extra, q, limits, s.multiplier, s.offset)[0]

    def evaluate(self, s: _Samples, q: Tensor) -> tuple[Tensor, ...]:
        world_axis, position, rotation, error, pos_err, ang_err, cost = super().evaluate(s, q)
        r, _ = self.loops.residual(s.constants, s.extra, q, s.multiplier, s.offset)
        size = self.loops.size(r)
        return (
            world_axis,
            position,
            rotation,
            error,
            pos_err.maximum(size),
            ang_err,
            cost + (r * r).sum(0),
        )

    def step_map(self, s: _Samples, q: Tensor) -> Tensor:
        _, g = self.loops.residual(s.constants, s.extra, q, s.multiplier, s.offset, self.every)
        assert g is not None
        passive, actuated = self.loops.passive, self.loops.actuated
        g_p, g_a = g[:, passive], g[:, actuated]  # (C, P, B), (C, A, B)
        a = (g_p[:, :, None] * g_p[:, None]).sum(0).permute(2, 0, 1)  # (B, P, P)
        a = a + 1e-12 * torch.eye(passive.numel(), dtype=q.dtype)
        b = (g_p[:, :, None] * g_a[:, None]).sum(0).permute(2, 0, 1)  # (B, P, A)
        follow = -torch.linalg.solve(a, b).permute(1, 2, 0)  # (P, A, B): dq_p / dq_a
        count, batch = q.shape[0], q.shape[1]
        out = q.new_zeros(count, count, batch)
        out[actuated, actuated] = 1.0
        out[passive[:, None], actuated[None, :]] = follow
        return out

    def random_poses(self, robot: Tensor, copies: int, generator: torch.Generator) -> Tensor:
        """As :meth:`SpatialSolver.random_poses` (each then assembled from itself by
        :meth:`best_of`, so on any branch). A chain with free inputs (:func:`free_joints`)
        draws half of the copies from :func:`random_assembled` instead (its free inputs at
        rest, reached from the rest pose): with the free inputs at random (Cassie's rods
        spun anywhere), hardly any candidate closed its loops, and the LM never started."""
        if not self.free:
            return super().random_poses(robot, copies, generator)
        half = copies // 2
        anywhere = super().random_poses(robot, copies - half, generator)
        rest, _ = random_assembled(self.group, robot.repeat(half), generator, self.loops)
        return torch.cat([anywhere, rest])

    def best_of(self, s: _Samples, candidates: Tensor) -> Tensor:
        """As :meth:`SpatialSolver.best_of`, each candidate assembled first."""
        c, count, width = candidates.shape
        wide = s.keep(torch.arange(count).repeat(c))
        q = self.project(wide, candidates.flatten(0, 1).T.contiguous())
        return super().best_of(s, q.T.reshape(c, count, width))

    def start_cost(self, s: _Samples, q: Tensor) -> Tensor:
        """The task error, and a start whose loops do not close loses to any that close (its
        loop residual alone, counted in its task error, can be smaller than another's
        distance to the targets)."""
        r, _ = self.loops.residual(s.constants, s.extra, q, s.multiplier, s.offset)
        return super().start_cost(s, q) + _OPEN_COST * (self.loops.size(r) > ASSEMBLY_TOLERANCE)


# ---------------------------------------------------------------------- poses, summary
def random_poses(tree: KinematicTree, count: int, seed: int) -> tuple[Tensor, int]:
    """(count, J) assembled poses of a closed chain, its inputs uniform inside their limits
    (±π where a turn has none; free inputs at rest: :func:`input_range`) from numpy's
    generator of ``seed``, each on the rest pose's branch (:func:`from_rest`); inputs that
    do not assemble are dropped and drawn again.
    Also returns how many were dropped.

    Raises:
        InputError: when fewer than one input in 100 assembles.
    """
    solver = _solver(tree)
    lower, upper = _input_range(solver)
    rng = np.random.default_rng(seed)
    kept: list[Tensor] = []
    have = dropped = 0
    while have < count:
        draw = max(2 * (count - have), 16)
        out = _assemble_inputs(
            tree, solver, lower + (upper - lower) * rng.random((draw, lower.size))
        )
        good = out.joint_positions[out.assembled][: count - have]
        kept.append(good)
        have += good.shape[0]
        dropped += int((~out.assembled).sum())
        if dropped > 100 * max(have, 1):
            raise InputError(
                f"{printable(tree.name)}: fewer than 1 in 100 random inputs assemble; "
                "narrow the actuated joints' limits"
            )
    return torch.cat(kept), dropped


def summary(tree: KinematicTree) -> dict:
    """A closed chain as plain data (``inspect``'s ``closed_chain``): its loops (kind,
    name, the links they join), the actuated, free (inputs no actuator drives: an
    underactuated chain's, :func:`passive`) and passive joints, the loop equations and
    their rank at the rest pose, and the mobility (joints minus that rank)."""
    split, free = passive(tree), free_joints(tree)
    driven = ~split & ~free
    rank = _rest_rank(tree)

    def link(node: int) -> str:
        return "base" if node < 0 else tree.link_names[node]

    return {
        "loops": [
            {
                "name": lp.name,
                "kind": lp.kind,
                "between": [
                    tree.joint_names[n] if lp.kind == "joint" and n >= 0 else link(n)
                    for n in (*lp.nodes, *lp.terms)
                ],
            }
            for lp in tree.loops
        ],
        "actuated": [n for n, a in zip(tree.dof_names, driven, strict=True) if a],
        "free": [n for n, f in zip(tree.dof_names, free, strict=True) if f],
        "passive": [n for n, p in zip(tree.dof_names, split, strict=True) if p],
        "equations": sum(lp.rows for lp in tree.loops),
        "rank": rank,
        "mobility": tree.n_joints - rank,
    }


def random_assembled(
    group: TreeGroup, robot: Tensor, generator: torch.Generator, solver: LoopSolver | None = None
) -> tuple[Tensor, Tensor]:
    """(B, J) random poses and their largest loop residuals (B,): a tree's uniform inside
    the limits (:func:`~.ik_setup.random_joint_positions`, residual 0); a closed chain's
    inputs so (its free inputs at rest, :func:`free_joints`), and the passive joints on
    each robot's rest-pose branch (:func:`from_rest`; a sample that cannot assemble keeps
    its best try, and its residual says so). ``solver``: the group's, if one is at hand."""
    q = random_joint_positions(group, robot, generator)
    if not group.trees[0].loops:
        return q, q.new_zeros(q.shape[0])
    solver = solver or LoopSolver(group)
    rest = _rest_poses(group)[robot]
    free = torch.as_tensor(free_joints(group.trees[0]))
    q[:, free] = rest[:, free]  # nothing drives them
    out = from_rest(solver, rest, q[:, solver.actuated], robot)
    return out.joint_positions, out.residual
