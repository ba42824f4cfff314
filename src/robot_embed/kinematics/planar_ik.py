"""The planar kernel of the exact IK: the paper's reachers, their primary EE in the plane.

:class:`PlanarSolver` is :class:`~.spatial_ik.SpatialSolver`'s loop (one stop and restart
policy for every robot: convergence, stalls, restarts in the batch, compaction) with the
planar pieces plugged in: planar FK of the (x, y) of every node, the 2×N Jacobian
``ẑ × (p_ee − p_j)``, and the LM system ``(J Jᵀ + λI) y = e``, which for a 2-D task is
2×2 and solved in closed form (the step is ``Δq = Jᵀ y``, equal to
``(JᵀJ + λI)⁻¹ Jᵀ e``). Starting poses are seeded by the law of cosines. Measured against
the spatial kernel on the same arms in ``benchmarks/bench_kinematics.py``; the paper's
datasets come from this kernel.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from robot_embed.config.ik import IKConfig
from robot_embed.kinematics.fk import JointConstants, planar_frames, wrap_angle
from robot_embed.kinematics.ik_setup import (
    IKTargets,
    planar_targets,
    random_joint_positions,
    random_node_angles,
)
from robot_embed.kinematics.spatial_ik import SpatialSolver, _Samples
from robot_embed.kinematics.table import TreeGroup


def initial_guess(
    group: TreeGroup,
    robot: Tensor,
    targets: Tensor,
    generator: torch.Generator,
    candidates: int = 2,
) -> Tensor:
    """(B, N) random starting poses, most of them already on the target.

    For each of ``candidates`` random poses, the joint J that carries the EE's link is
    turned so the EE lies at the target's distance from the base (law of cosines, either
    elbow at random), then the unlimited base joint turns the EE onto the target. The
    joints above J stay random, so redundant arms still get random solutions. Where no
    candidate can (J's limits, distance out of range), the one closest in distance is
    kept and LM does the rest.
    """
    count = robot.shape[0]
    many = robot.repeat_interleave(candidates)
    q = random_node_angles(group, many, generator)
    heading, x, y = group.planar_frames(many, q)
    ee, joint = group.ee, int(group.parents[group.ee])
    radius = torch.linalg.vector_norm(targets, dim=-1).repeat_interleave(candidates)
    length = group.link_lengths.index_select(0, many)[:, ee]
    jx, jy = x[:, joint], y[:, joint]
    j_norm = torch.hypot(jx, jy)
    cosine = (radius**2 - j_norm**2 - length**2) / (2 * length * j_norm)
    elbow = torch.where(torch.rand(radius.shape, generator=generator) < 0.5, 1.0, -1.0)
    link_heading = torch.atan2(jy, jx) + elbow * torch.acos(cosine.clamp(-1, 1))
    heading_in = heading[:, joint] - q[:, joint]  # J's frame before its own rotation
    direction = group.link_direction.index_select(0, many)[:, ee]
    q_joint = wrap_angle(link_heading - direction - heading_in)
    lower, upper = group.lower.index_select(0, many), group.upper.index_select(0, many)
    unlimited_joint = group.wraps.index_select(0, many)[:, joint]
    exact = (cosine.abs() <= 1) & (
        unlimited_joint | ((q_joint >= lower[:, joint]) & (q_joint <= upper[:, joint]))
    )
    q[:, joint] = torch.where(exact, q_joint, q[:, joint])
    _, x_ee, y_ee = group.planar_frames(many, q)
    ex, ey = x_ee[:, ee].view(count, candidates), y_ee[:, ee].view(count, candidates)
    gap = (torch.hypot(ex, ey) - radius.view(count, candidates)).abs()
    best = gap.argmin(dim=1)
    rows = torch.arange(count)
    q = q.view(count, candidates, q.shape[-1])[rows, best]
    turn = torch.atan2(targets[:, 1], targets[:, 0]) - torch.atan2(ey[rows, best], ex[rows, best])
    base_free = group.wraps.index_select(0, robot)[:, 0]
    q[:, 0] = torch.where(base_free, wrap_angle(q[:, 0] + turn), q[:, 0])
    return q


@dataclass
class _Links:
    """Each sample's planar links (N, B): length, frame yaw and link direction."""

    length: Tensor
    yaw: Tensor
    direction: Tensor

    def keep(self, rows: Tensor) -> _Links:
        return _Links(*(t.index_select(-1, rows) for t in (self.length, self.yaw, self.direction)))


class PlanarSolver(SpatialSolver):
    """The LM of :mod:`.spatial_ik` on planar trees and a position target of their primary
    EE (see the module's docstring); its state's positions are (x, y) (2, N, B), and it has
    no joint axes nor EE rotations."""

    def __init__(self, group: TreeGroup, targets: IKTargets, settings: IKConfig) -> None:
        super().__init__(group, targets, settings)
        self.ee = int(targets.end_effectors[0])

    def sample_constants(self, robot: Tensor) -> JointConstants:
        """One robot's, broadcast: the kernel reads only which nodes turn, and in a planar
        group every DOF node does."""
        return self.group.constants.take(robot[:1])

    def samples(self, robot: Tensor, targets: IKTargets) -> _Samples:
        """The spatial solver's, with each sample's links."""
        g = self.group
        links = (g.link_lengths, g.frame_yaw, g.link_direction)
        arrays = _Links(*(t.index_select(0, robot).T.contiguous() for t in links))
        return replace(super().samples(robot, targets), extra=arrays)

    def evaluate(self, s: _Samples, q: Tensor) -> tuple[Tensor | None, ...]:
        g, links = self.group, s.extra
        nodes = self.node_positions(s, q).T  # batch-last in memory: views of (N, B)
        _, x, y = planar_frames(
            nodes, links.length.T, links.yaw.T, links.direction.T, g.parents, g.layout, g.chain
        )
        position = torch.stack([x.T, y.T])  # (2, N, B)
        error = s.target_position[:2, 0] - position[:, self.ee]
        cost = (error * error).sum(0)
        return None, position, None, error, cost.sqrt(), torch.zeros_like(cost), cost

    def task_jacobian(self, s: _Samples, world_axis: Tensor | None, position: Tensor) -> Tensor:
        lever = position[:, self.ee, None] - position  # (2, N, B)
        turn = self.mask[0] * s.constants.rotates  # (N, B): the joints that move the EE
        return self.fold(s, torch.stack([-lever[1] * turn, lever[0] * turn]))

    @staticmethod
    def step(jac: Tensor, e: Tensor, damping: Tensor) -> Tensor:
        """``Δq = Jᵀ y`` with ``(J Jᵀ + λI) y = e`` solved as the 2×2 system it is."""
        jx, jy = jac[0], jac[1]  # (J, B)
        a = (jx * jx).sum(0) + damping
        b = (jx * jy).sum(0)
        c = (jy * jy).sum(0) + damping
        det = a * c - b * b
        y0, y1 = (c * e[0] - b * e[1]) / det, (a * e[1] - b * e[0]) / det
        return jx * y0 + jy * y1

    def random_start(self, s: _Samples, robot: Tensor, generator: torch.Generator) -> Tensor:
        """(J, B) law-of-cosines starts (:func:`initial_guess`)."""
        q = initial_guess(self.group, robot, s.target_position[:2, 0].T, generator)
        return q[:, self.group.joint_nodes].T.contiguous()


def workspace_radii(
    group: TreeGroup, generator: torch.Generator, starts: int = 16
) -> tuple[Tensor, Tensor]:
    """Inner and outer radius of each robot's primary-EE workspace, (R,) each.

    Found by 60 LM iterations from ``starts`` random poses towards the origin (closest
    approach) and towards a far point (farthest reach): a descent, not an IK solve (a far
    target is never reached, so nothing stops it early). With an unlimited base joint the
    workspace is the annulus between them.
    """
    count = len(group.trees)
    robot = torch.arange(count).repeat_interleave(starts)
    settings = IKConfig(max_iterations=60, restarts=0)
    radii = []
    for far in (0.0, 1e3):
        points = torch.zeros(robot.shape[0], 2, dtype=group.dtype)
        points[:, 0] = far
        targets = planar_targets(group, points)
        solver = PlanarSolver(group, targets, settings)
        s = solver.samples(robot, targets)
        state = solver.start(s, random_joint_positions(group, robot, generator).T.contiguous())
        for _ in range(settings.max_iterations):
            state = solver.iterate(s, state)
        x, y = state.position[:, group.ee]
        radii.append(torch.hypot(x, y).reshape(count, starts))
    return radii[0].min(dim=1).values, radii[1].max(dim=1).values


def sample_targets(
    r_min: Tensor, r_max: Tensor, generator: torch.Generator, margin: float = 1e-3
) -> Tensor:
    """One target per entry, uniform by area over the annulus r_min..r_max.

    The inner edge is widened by ``margin`` (LM's closest approach may stop a little
    short of the true one; unreachable targets fail IK and are dropped). The outer edge
    needs none: the farthest reach is found exactly, with the path stretched out.

    Shapes: r_min, r_max (B,) → (B, 2).
    """
    # A one-link arm reaches a circle only: its targets lie on it.
    inner = torch.where(r_max - r_min < margin, r_max, (r_min - margin).clamp(min=0.0))
    outer = r_max
    u = torch.rand(r_min.shape, generator=generator, dtype=r_min.dtype)
    radius = torch.sqrt(inner**2 + u * (outer**2 - inner**2))
    phi = (torch.rand(r_min.shape, generator=generator, dtype=r_min.dtype) * 2 - 1) * torch.pi
    return torch.stack([radius * torch.cos(phi), radius * torch.sin(phi)], dim=-1)
