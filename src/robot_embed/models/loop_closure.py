"""Closing a closed chain's loops on the learned kinematics.

The spatial tree model's FK composes learned joint transforms along the spanning tree; a
closed chain's passive joints come from a head that predicts them from the inputs, and
nothing makes that guess close the loops. :func:`close_loops` does: a few damped
Gauss–Newton steps on the loop residual of the *learned* transforms (the anchors, kinds
and couplings are the robot's own, from its structure), started from the head's guess, so
that the branch is the head's and the closure the learned geometry's. The FK the model
answers is then a closed chain of its own joints, as the exact one is. The learned
geometry misses by millimetres, and a loop whose passive joints sit on short levers (a
leg's ankle 6 cm behind its rod) turns each millimetre into degrees: a ``prior`` holds each
joint toward the head's guess by the ratio of the model's own error scales (its loops' and
the guess's, :class:`~robot_embed.models.multitask.Spread`), the most likely pose where
both miss.

Hand-written like :mod:`robot_embed.kinematics.loops` (whose rows and Jacobian it follows:
``ω × (x − p)`` for a turning joint, ``ω`` for a sliding one, both read off the learned
world frames), because it runs on a flat batch of mixed robots, each with its own learned
transforms: per tree a dense system of its loop rows over its passive joints.
"""

from __future__ import annotations

import torch
from torch import Tensor

from robot_embed.batching.tree_batch import spatial_pose_features
from robot_embed.kinematics.fk import Frames, wrap_angle
from robot_embed.kinematics.table import LOOP_KINDS, FlatTrees
from robot_embed.models.heads import compose_links, joint_transforms
from robot_embed.robots.tree import LOOP_ROWS

#: Gauss–Newton steps from the head's guess (from a guess within a few degrees the
#: residual falls below a micrometre in three or four).
CLOSING_STEPS = 8
#: Levenberg damping of the normal equations (m²): a singular system's step is kept short.
DAMPING = 1e-6
#: The largest change of a passive joint in one step (rad, or m): the branch is the guess's.
MAX_STEP = 0.5
#: Under a ``prior`` the weight of a coupling's row (rad) against a frame loop's (m): a
#: coupling is exact (the structure's own polynomial, no learned geometry), so it is held
#: to a hundredth of a prior's pull on its joints (a prior of 1e-2 leaves it 1e-5 rad off).
COUPLING_WEIGHT = 10.0

_WELD, _JOINT = LOOP_KINDS.index("weld"), LOOP_KINDS.index("joint")


def close_loops(
    parameters: Tensor,
    joints: Tensor,
    flat: FlatTrees,
    steps: int = CLOSING_STEPS,
    prior: Tensor | None = None,
) -> Tensor:
    """The pose features (N, 3: sin, cos, stroke) of ``joints`` with every passive joint
    moved so that the loops of ``flat`` close on the transforms of the learned joint
    ``parameters`` (N, 12, :func:`~robot_embed.models.heads.joint_transforms`'), mimic
    joints following their sources, in ``steps`` Gauss–Newton steps (at least one is
    taken). Differentiable; the other joints are returned as given.

    ``prior`` (N,): a weight per node (m² per rad² or per m²) that holds each passive joint
    toward its value in ``joints``: the steps then minimise ``|loop residual|² + Σ prior ·
    (q − q_given)²``, the most likely pose where the loop rows miss by σ_r and the given
    joints by σ_q, with ``prior = (σ_r / σ_q)²``; a coupling's rows weigh
    :data:`COUPLING_WEIGHT` there, and a tree with no frame loop takes no prior."""
    system = _System(flat)
    if system.variables.numel() == 0 or flat.loop_rows.numel() == 0:
        return joints
    start = node_values(joints, flat)
    given = start[system.variables]
    value = given
    held = rows = None
    if prior is not None:  # each unknown's weight, and each row's
        # a tree whose loops are all couplings has no learned rows to weigh its guess
        # against (nor data for its loop scale): its exact rows close as without a prior
        learned = system.frame_row_mask().any(1, keepdim=True)
        held = system.pad(prior[system.variables].to(parameters.dtype)) * learned
        rows = torch.where(system.coupling_row_mask(), COUPLING_WEIGHT, 1.0).to(parameters.dtype)

    def step(value: Tensor) -> Tensor:
        current = system.features(joints, start, value)
        frames, _, _ = compose_links(*joint_transforms(parameters, current), flat)
        residual, jacobian = system.linearise(frames, parameters, current)
        if rows is not None:
            residual, jacobian = residual * rows, jacobian * rows[..., None]
        normal = jacobian.transpose(1, 2) @ jacobian
        damping = torch.full(normal.shape[:2], DAMPING, dtype=normal.dtype, device=normal.device)
        gradient = jacobian.transpose(1, 2) @ residual[..., None]
        if held is not None:
            damping = damping + held
            gradient = gradient + (held * system.pad(value - given))[..., None]
        delta = torch.linalg.solve(normal + torch.diag_embed(damping), -gradient)
        return value + delta[..., 0][system.tree, system.column].clamp(-MAX_STEP, MAX_STEP)

    # Every step but the last without a graph: at the solution one Newton step's derivative
    # is the implicit function's (the loops closed for any nearby parameters), so the
    # gradient flows through that step alone and costs one step, not ``steps``.
    with torch.no_grad():
        for _ in range(steps - 1):
            value = step(value)
    value = step(value.detach())
    return system.features(joints, start, value)


def loop_residual(parameters: Tensor, joints: Tensor, flat: FlatTrees) -> Tensor:
    """(B,) each tree's largest loop residual row on the learned transforms (an anchor
    coordinate's miss in metres, a weld's half skew, a coupling's miss); 0 for a tree
    without loops."""
    frames, _, _ = compose_links(*joint_transforms(parameters, joints), flat)
    residual, _ = _System(flat).linearise(frames, parameters, joints)
    return residual.abs().amax(-1) if residual.shape[-1] else residual.new_zeros(len(residual))


def loop_rows(
    frames: Frames, parameters: Tensor, joints: Tensor, flat: FlatTrees
) -> tuple[Tensor, Tensor]:
    """Each tree's loop rows on the learned ``frames`` (composed from ``parameters`` at the
    pose features ``joints``): residuals (B, R), padded with zeros, and which (B, R) are
    rows of frame loops (``connect``, ``weld``; not the padding, nor a coupling's)."""
    b = flat.num_graphs
    if flat.loop_rows.numel() == 0:
        empty = frames.position.new_zeros((b, 0))
        return empty, empty.bool()
    system = _System(flat)
    residual, _ = system.linearise(frames, parameters, joints)
    return residual, system.frame_row_mask()


def _vee(r: Tensor) -> Tensor:
    """(..., 3, 3) → (..., 3) half the skew part of ``r`` (zero when ``r`` is I)."""
    return 0.5 * torch.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]],
        -1,
    )


class _System:
    """Each tree's loop rows over its passive joints: residuals (B, R) and Jacobians
    (B, R, P), padded with zero rows and columns (a zero column only takes the damping)."""

    def __init__(self, flat: FlatTrees) -> None:
        self.flat, loops = flat, flat.loops
        graph, b, device = flat.graph, flat.num_graphs, flat.graph.device
        # the unknowns: passive joints that follow no other (a passive mimic joint follows
        # its source, and its motion counts in its source's column, times its multiplier)
        source = flat.mimic_source
        self.variables = torch.nonzero(flat.passive & (source < 0)).squeeze(-1)
        self.mimic = torch.nonzero(flat.passive & (source >= 0)).squeeze(-1)
        self.tree = graph[self.variables]
        counts = torch.bincount(self.tree, minlength=b)
        first = (torch.cumsum(counts, 0) - counts)[self.tree]
        self.column = torch.arange(self.variables.numel(), device=device) - first
        self.node_column = torch.full((flat.num_nodes,), -1, dtype=torch.long, device=device)
        self.node_column[self.variables] = self.column
        self.scale = torch.ones(flat.num_nodes, dtype=torch.float64, device=device)
        if self.mimic.numel():
            self.node_column[self.mimic] = self.node_column[source[self.mimic]]
            self.scale[self.mimic] = flat.mimic_multiplier[self.mimic].double()
        self.width = int(counts.max()) if self.variables.numel() else 0
        # loops: their tree and first row in it
        nodes = loops.nodes
        self.loops = loops
        self.loop_tree = graph[torch.where(nodes[:, 0] >= 0, nodes[:, 0], nodes[:, 1]).clamp(min=0)]
        sizes = torch.as_tensor([LOOP_ROWS[k] for k in LOOP_KINDS], device=device)[loops.kind]
        self.sizes = sizes  # each loop's rows
        rows = torch.zeros(b, dtype=torch.long, device=device).index_add(0, self.loop_tree, sizes)
        order = torch.argsort(self.loop_tree, stable=True)
        ends = torch.zeros_like(sizes)
        ends[order] = torch.cumsum(sizes[order], 0)
        self.first_row = ends - sizes - (torch.cumsum(rows, 0) - rows)[self.loop_tree]
        self.height = int(rows.max())
        self.frame_loops = torch.nonzero(loops.kind != _JOINT).squeeze(-1)
        self.joint_loops = torch.nonzero(loops.kind == _JOINT).squeeze(-1)
        self.pairs = self._moving_ancestors()

    def frame_row_mask(self) -> Tensor:
        """(B, R) which rows belong to frame loops."""
        return self._rows_of(self.frame_loops)

    def coupling_row_mask(self) -> Tensor:
        """(B, R) which rows belong to couplings (``joint`` loops)."""
        return self._rows_of(self.joint_loops)

    def _rows_of(self, e: Tensor) -> Tensor:
        """(B, R) the rows of the loops ``e``."""
        mask = torch.zeros(
            (self.flat.num_graphs, self.height), dtype=torch.bool, device=self.tree.device
        )
        sizes = self.sizes[e]
        offsets = torch.arange(int(sizes.max()) if e.numel() else 0, device=mask.device)
        rows = self.first_row[e, None] + offsets
        inside = offsets < sizes[:, None]
        mask[self.loop_tree[e, None].expand_as(rows)[inside], rows[inside]] = True
        return mask

    def pad(self, values: Tensor) -> Tensor:
        """(B, P) the unknowns' ``values`` (V,) in their trees' columns, 0 elsewhere."""
        out = values.new_zeros((self.flat.num_graphs, max(self.width, 1)))
        return out.index_put((self.tree, self.column), values)[:, : self.width]

    def _moving_ancestors(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Every (frame loop, anchor side, unknown joint that moves the anchor), walked up
        the tree once, one level per step: the loop's index among the frame loops, the
        side, the joint's node, and its Jacobian weight (+1 side 0, -1 side 1, times a
        mimic joint's multiplier)."""
        flat = self.flat
        nodes = self.loops.nodes[self.frame_loops]
        none = torch.zeros(0, dtype=torch.long, device=nodes.device)
        found = [(none, none, none)]
        for side in (0, 1):
            node = nodes[:, side]
            while bool((node >= 0).any()):
                at = node.clamp(min=0)
                k = torch.nonzero((node >= 0) & (self.node_column[at] >= 0)).squeeze(-1)
                found.append((k, torch.full_like(k, side), at[k]))
                node = torch.where(node >= 0, flat.parent[at], node)
        loop, side, node = (torch.cat(parts) for parts in zip(*found, strict=True))
        weight = (1.0 - 2.0 * side.double()) * self.scale[node]
        return loop, side, node, weight

    def features(self, joints: Tensor, start: Tensor, value: Tensor) -> Tensor:
        """``joints`` (N, 3) with the unknowns at ``value`` (among node positions ``start``,
        N) and the passive mimic joints following their sources."""
        flat, nodes = self.flat, self.mimic
        positions = start.index_put((self.variables,), value)
        if nodes.numel():
            source = positions[flat.mimic_source[nodes]]
            multiplier = flat.mimic_multiplier[nodes].to(source.dtype)
            offset = flat.mimic_offset[nodes].to(source.dtype)
            positions = positions.index_put((nodes,), multiplier * source + offset)
        features = spatial_pose_features(positions, flat.rotates, flat.slides)
        return torch.where(flat.passive[:, None], features.to(joints.dtype), joints)

    def linearise(
        self, frames: Frames, parameters: Tensor, joints: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Residuals (B, R) and their Jacobian over the passive joints (B, R, P) at the
        learned ``frames`` (of the joints' pose features ``joints``, N × 3)."""
        flat, loops = self.flat, self.loops
        dtype, device = frames.position.dtype, frames.position.device
        b = flat.num_graphs
        residual = frames.position.new_zeros((b, self.height))
        jacobian = frames.position.new_zeros((b, self.height, max(self.width, 1)))
        axis = torch.nn.functional.normalize(parameters[:, 6:9], dim=-1, eps=1e-6)
        omega = (frames.rotation @ axis[..., None])[..., 0]  # (N, 3) world joint axes
        if self.frame_loops.numel():
            e = self.frame_loops
            tree, row = self.loop_tree[e], self.first_row[e]
            nodes = loops.nodes[e]  # (F, 2)
            owner = nodes.clamp(min=0)
            base = (nodes < 0)[..., None]
            eye = torch.eye(3, dtype=dtype, device=device)
            r_node = torch.where(base[..., None], eye, frames.rotation[owner])  # (F, 2, 3, 3)
            p_node = torch.where(base, 0.0, frames.position[owner])
            anchor = p_node + (r_node @ loops.xyz[e].to(dtype)[..., None])[..., 0]  # (F, 2, 3)
            three = torch.arange(3, device=device)
            _put(residual, tree[:, None], row[:, None] + three, anchor[:, 0] - anchor[:, 1])
            weld = loops.kind[e] == _WELD
            if bool(weld.any()):
                w = torch.nonzero(weld).squeeze(-1)
                r_anchor = r_node[w] @ loops.rotation[e][w].to(dtype)
                spin = _vee(r_anchor[:, 0] @ r_anchor[:, 1].transpose(-1, -2))
                _put(residual, tree[w, None], row[w, None] + 3 + three, spin)
            loop, side, node, weight = self.pairs
            axis_at, column = omega[node], self.node_column[node, None]
            weight = weight.to(dtype)[:, None]
            slides = flat.slides[node]
            lever = torch.linalg.cross(axis_at, anchor[loop, side] - frames.position[node])
            d_position = weight * torch.where(slides[:, None], axis_at, lever)
            _add(jacobian, tree[loop, None], row[loop, None] + three, column, d_position)
            turn = torch.nonzero(weld[loop] & ~slides).squeeze(-1)
            if turn.numel():  # a weld's rotation rows: the turning joints' axes
                rows = row[loop[turn], None] + 3 + three
                spin = weight[turn] * axis_at[turn]
                _add(jacobian, tree[loop[turn], None], rows, column[turn], spin)
        if self.joint_loops.numel():
            e = self.joint_loops
            tree, row = self.loop_tree[e], self.first_row[e]
            value = node_values(joints, flat)
            follower, driver = loops.nodes[e, 0], loops.nodes[e, 1]
            q_b = torch.where(driver >= 0, value[driver.clamp(min=0)], 0.0)
            c = loops.polynomial[e].to(dtype)
            order = torch.arange(5, dtype=dtype, device=device)
            powers = q_b[:, None] ** order
            terms, weights = loops.terms[e], loops.weights[e].to(dtype)  # (P, T)
            linear = (weights * value[terms.clamp(min=0)]).sum(-1)  # a padded weight is 0
            miss = value[follower] - (c * powers).sum(-1) - linear
            # the positions are read off sin and cos: a turning follower's miss, wrapped
            residual[tree, row] = torch.where(flat.rotates[follower], wrap_angle(miss), miss)
            slope = (c[:, 1:] * order[1:] * powers[:, :4]).sum(-1)
            derivatives = [(follower, torch.ones_like(slope)), (driver, -slope)]
            derivatives += [(terms[:, k], -weights[:, k]) for k in range(terms.shape[1])]
            for node, d in derivatives:
                at = node.clamp(min=0)
                column = torch.where(node >= 0, self.node_column[at], -1)
                k = torch.nonzero(column >= 0).squeeze(-1)
                d = d * self.scale[at].to(dtype)
                jacobian.index_put_((tree[k], row[k], column[k]), d[k], accumulate=True)
        return residual, jacobian[..., : self.width]


def node_values(joints: Tensor, flat: FlatTrees) -> Tensor:
    """(N,) each node's joint position from its pose features (angle or stroke)."""
    angle = torch.atan2(joints[:, 0], joints[:, 1])
    return torch.where(flat.slides, joints[:, 2], angle)


def _put(target: Tensor, tree: Tensor, rows: Tensor, values: Tensor) -> None:
    """``target[tree, rows] = values`` (rows (F, 3), values (F, 3))."""
    target[tree.expand_as(rows), rows] = values


def _add(target: Tensor, tree: Tensor, rows: Tensor, column: Tensor, values: Tensor) -> None:
    """``target[tree, rows, column] += values``, accumulating repeated entries."""
    target.index_put_((tree.expand_as(rows), rows, column.expand_as(rows)), values, accumulate=True)
