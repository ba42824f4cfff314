"""Planar IK of the primary end effector: the fast path of the paper's reacher pipeline.

Levenberg–Marquardt in torch over a whole :class:`TreeGroup` of planar trees at once.
Each sample keeps its own damping λ (shrunk after a step that lowers the error, grown
after one that does not), so an unequal 2-link arm that makes fixed-damping DLS
oscillate still converges. Joint limits are enforced by projection (clamp; wrap for
continuous joints), and samples that stall are restarted from a fresh random pose.

A planar EE task is 2-D, so the LM system ``(J Jᵀ + λI) y = e`` is 2×2 and solved in
closed form; the step is ``Δq = Jᵀ y`` (equal to ``(JᵀJ + λI)⁻¹ Jᵀ e``). Starting poses
are seeded by the law of cosines. Measured against the spatial solver on the same arms
in ``benchmarks/bench_kinematics.py``; the planar datasets' bytes come from this path.
"""

from __future__ import annotations

import torch
from torch import Tensor

from robot_embed.config.ik import IKConfig
from robot_embed.kinematics.fk import planar_frames, wrap_angle
from robot_embed.kinematics.ik_setup import random_node_angles
from robot_embed.kinematics.table import TreeGroup

_MAX_DAMPING = 1e4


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
    q = q.view(count, candidates, -1)[rows, best]
    turn = torch.atan2(targets[:, 1], targets[:, 0]) - torch.atan2(ey[rows, best], ex[rows, best])
    base_free = group.wraps.index_select(0, robot)[:, 0]
    q[:, 0] = torch.where(base_free, wrap_angle(q[:, 0] + turn), q[:, 0])
    return q


def levenberg_marquardt(
    group: TreeGroup,
    robot: Tensor,
    targets: Tensor,
    q: Tensor,
    settings: IKConfig,
) -> tuple[Tensor, Tensor]:
    """Refine node angles ``q`` (B, N) towards ``targets`` (B, 2).

    Returns the best node angles (B, N) and their EE errors (B,) in metres.
    """
    ee, solve_tol = group.ee, settings.tolerance * 1e-3
    mask = (group.ancestors[:, ee] & (group.rotates[0] > 0)).to(
        q.dtype
    )  # (N,) joints moving the EE
    out_q, out_err = q.clone(), torch.empty(q.shape[0], dtype=q.dtype)
    alive = torch.arange(q.shape[0])
    lengths, yaw, direction = (
        group.link_lengths.index_select(0, robot),
        group.frame_yaw.index_select(0, robot),
        group.link_direction.index_select(0, robot),
    )
    lower, upper, unlimited = (
        group.lower.index_select(0, robot),
        group.upper.index_select(0, robot),
        group.wraps.index_select(0, robot),
    )
    tx, ty = targets[:, 0], targets[:, 1]

    def fk(q: Tensor) -> tuple[Tensor, Tensor]:
        _, x, y = planar_frames(
            q, lengths, yaw, direction, group.parents, group.layout, group.chain
        )
        return x, y

    x, y = fk(q)
    ex, ey = tx - x[:, ee], ty - y[:, ee]
    err = torch.hypot(ex, ey)
    damping = torch.full_like(err, settings.initial_damping)
    for iteration in range(settings.max_iterations):
        # Jacobian of the EE for revolute joints about z: ẑ × (p_ee − p_joint).
        jx = -(y[:, ee : ee + 1] - y) * mask  # (B, N)
        jy = (x[:, ee : ee + 1] - x) * mask
        a = (jx * jx).sum(-1) + damping
        b = (jx * jy).sum(-1)
        c = (jy * jy).sum(-1) + damping
        det = a * c - b * b
        y0, y1 = (c * ex - b * ey) / det, (a * ey - b * ex) / det
        q_new = q + jx * y0[:, None] + jy * y1[:, None]
        q_new = torch.where(unlimited, wrap_angle(q_new), torch.clamp(q_new, lower, upper))
        x_new, y_new = fk(q_new)
        ex_new, ey_new = tx - x_new[:, ee], ty - y_new[:, ee]
        err_new = torch.hypot(ex_new, ey_new)
        better = err_new < err
        keep = better[:, None]
        q, x, y = (
            torch.where(keep, q_new, q),
            torch.where(keep, x_new, x),
            torch.where(keep, y_new, y),
        )
        ex, ey, err = (
            torch.where(better, ex_new, ex),
            torch.where(better, ey_new, ey),
            torch.where(better, err_new, err),
        )
        damping = torch.where(better, damping * 0.3, damping * 4.0).clamp(1e-12, _MAX_DAMPING)
        finished = (err <= solve_tol) | (damping >= _MAX_DAMPING)
        last = iteration == settings.max_iterations - 1
        # Compact once enough samples are done: gathers cost as much as a step.
        if last or int(finished.sum()) * 8 > alive.numel():
            out_q[alive], out_err[alive] = q, err
            if last:
                break
            go = ~finished
            alive, q, x, y, ex, ey, err, damping = (
                t[go] for t in (alive, q, x, y, ex, ey, err, damping)
            )
            lengths, yaw, direction, lower, upper, unlimited = (
                t[go] for t in (lengths, yaw, direction, lower, upper, unlimited)
            )
            tx, ty = tx[go], ty[go]
            if alive.numel() == 0:
                break
    return out_q, out_err


def solve_planar(
    group: TreeGroup,
    robot: Tensor,
    targets: Tensor,
    generator: torch.Generator,
    settings: IKConfig,
) -> Tensor:
    q, err = levenberg_marquardt(
        group, robot, targets, initial_guess(group, robot, targets, generator), settings
    )
    for _ in range(settings.restarts):
        failed = torch.nonzero(err > settings.tolerance).squeeze(-1)
        if failed.numel() == 0:
            break
        sub = robot[failed]
        start = initial_guess(group, sub, targets[failed], generator)
        q_try, err_try = levenberg_marquardt(group, sub, targets[failed], start, settings)
        improved = err_try < err[failed]
        q[failed[improved]], err[failed[improved]] = q_try[improved], err_try[improved]
    return q[:, group.joint_nodes]


def workspace_radii(
    group: TreeGroup, generator: torch.Generator, starts: int = 16
) -> tuple[Tensor, Tensor]:
    """Inner and outer radius of each robot's primary-EE workspace, (R,) each.

    Found by LM from ``starts`` random poses towards the origin (closest approach) and
    towards a far point (farthest reach). With an unlimited base joint the workspace is
    the annulus between them.
    """
    count = len(group.trees)
    robot = torch.arange(count).repeat_interleave(starts)
    settings = IKConfig(max_iterations=60, restarts=0)
    radii = []
    for far in (0.0, 1e3):
        targets = torch.zeros(robot.shape[0], 2, dtype=group.link_lengths.dtype)
        targets[:, 0] = far
        q, _ = levenberg_marquardt(
            group, robot, targets, random_node_angles(group, robot, generator), settings
        )
        _, x, y = group.planar_frames(robot, q)
        radii.append(torch.hypot(x[:, group.ee], y[:, group.ee]).reshape(count, starts))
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
