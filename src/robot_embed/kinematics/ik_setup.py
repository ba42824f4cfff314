"""What every IK solver shares: targets, results, random starts, rotation errors (their
settings: :class:`robot_embed.config.ik.IKConfig`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from robot_embed.config.ik import IKConfig
from robot_embed.errors import InputError
from robot_embed.kinematics.table import TreeGroup
from robot_embed.robots.mjcf import qpos_record
from robot_embed.robots.tree import KinematicTree

#: Where a prismatic joint has no limits, random starts and poses lie within ± this (m).
UNBOUNDED_STROKE = 1.0


def require_finite(position: Tensor, rotation: Tensor | None, what: str) -> None:
    """Refuse targets that hold a NaN or an infinite value."""
    finite = torch.isfinite(position).all()
    if rotation is not None:
        finite &= torch.isfinite(rotation).all()
    if not bool(finite):
        raise InputError(f"expected finite {what} (a NaN or infinite value was given)")


@dataclass
class IKTargets:
    """Targets of some EEs of every sample.

    Shapes: position (B, K, 3) metres in the base frame; rotation (B, K, 3, 3) or None
    (position only); ``end_effectors`` (K,) node indices of the EEs targeted.
    """

    position: Tensor
    end_effectors: Tensor
    rotation: Tensor | None = None

    def __post_init__(self) -> None:
        b, k = self.position.shape[:2]
        if self.position.ndim != 3 or self.position.shape[-1] != 3:
            raise InputError(
                f"expected target positions (B, K, 3), got {tuple(self.position.shape)}"
            )
        if self.end_effectors.shape != (k,):
            raise InputError(
                f"expected {k} end-effector nodes, got {tuple(self.end_effectors.shape)}"
            )
        if self.rotation is not None and self.rotation.shape != (b, k, 3, 3):
            raise InputError(
                f"expected target rotations (B, K, 3, 3), got {tuple(self.rotation.shape)}"
            )
        require_finite(self.position, self.rotation, "IK targets")

    def rows(self, index: Tensor) -> IKTargets:
        rotation = None if self.rotation is None else self.rotation[index]
        return IKTargets(self.position[index], self.end_effectors, rotation)


@dataclass
class IKResult:
    """Shapes: joint_positions (B, J) (continuous joints wrapped to (-π, π]); residual (B,)
    the largest EE position error in metres (our FK); angle_residual (B,) the largest
    rotation error in radians (0 where orientation was not asked); iterations (B,) LM
    iterations spent on each sample, restarts included."""

    joint_positions: Tensor
    residual: Tensor
    angle_residual: Tensor
    iterations: Tensor

    def solved(self, settings: IKConfig) -> Tensor:
        return (self.residual <= settings.tolerance) & (
            self.angle_residual <= settings.angle_tolerance
        )

    @property
    def joint_angles(self) -> Tensor:
        """The planar pipeline's name for ``joint_positions``."""
        return self.joint_positions

    def qpos(self, robots: Sequence[KinematicTree]) -> list[dict[str, Any] | None]:
        """Each answer as MuJoCo's joints by name (a number, a ball's quaternion
        ``w x y z``, the floating base's 7 numbers at its rest pose), ready for
        ``MjData.qpos``; ``None`` for a robot not read from MJCF."""
        q = self.joint_positions.detach().double().cpu().numpy()
        return [
            None if robot.source is None else qpos_record(robot, q[k : k + 1, : robot.n_joints])
            for k, robot in enumerate(robots)
        ]


def sampling_bounds(group: TreeGroup, robot: Tensor) -> tuple[Tensor, Tensor]:
    """(B, N) lower and upper bounds to draw random node positions from: the limits, and
    ± :data:`UNBOUNDED_STROKE` where a prismatic joint has none."""
    lower, upper = group.lower.index_select(0, robot), group.upper.index_select(0, robot)
    if group.bounded:
        return lower, upper
    lower = torch.where(torch.isfinite(lower), lower, -UNBOUNDED_STROKE)
    upper = torch.where(torch.isfinite(upper), upper, UNBOUNDED_STROKE)
    return lower, upper


def random_node_angles(group: TreeGroup, robot: Tensor, generator: torch.Generator) -> Tensor:
    """(B, N) node positions uniform within each joint's limits (0 at ``none`` nodes)."""
    lower, upper = sampling_bounds(group, robot)
    u = torch.rand(lower.shape, generator=generator, dtype=lower.dtype)
    return lower + (upper - lower) * u


def random_joint_positions(group: TreeGroup, robot: Tensor, generator: torch.Generator) -> Tensor:
    """(B, J) joint positions uniform within the limits (the DOF of :func:`random_node_angles`)."""
    return random_node_angles(group, robot, generator)[:, group.joint_nodes]


def norm0(v: Tensor) -> Tensor:
    """Euclidean norm over the first axis (``vector_norm(dim=0)`` is ~30x slower in torch
    on the CPU for these shapes)."""
    return (v * v).sum(0).sqrt()


def rotation_error_soa(target: Tensor, current: Tensor) -> tuple[Tensor, Tensor]:
    """The rotation vector ω (3, ...) that turns ``current`` onto ``target`` in the base
    frame (log of ``target · currentᵀ``), and its angle (...) in radians; rotations are
    (3, 3, ...) (structure of arrays, see :mod:`.fk`).

    Accurate at every angle: near π, where the skew part vanishes, the axis comes from the
    symmetric part instead.
    """
    e = target[:, 0, None] * current[None, :, 0]
    e = e.addcmul_(target[:, 1, None], current[None, :, 1])
    e = e.addcmul_(target[:, 2, None], current[None, :, 2])  # E = T Cᵀ, (3, 3, ...)
    skew = 0.5 * torch.stack([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
    cosine = (0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1)).clamp(-1.0, 1.0)
    sine = norm0(skew)
    angle = torch.atan2(sine, cosine)
    omega = skew * torch.where(sine > 1e-12, angle / sine.clamp(min=1e-300), 1.0)
    near_pi = cosine < -0.9
    if bool(near_pi.any()):
        # There the skew part vanishes: u uᵀ = (S − cos θ I) / (1 − cos θ), S = (E + Eᵀ) / 2;
        # its largest diagonal entry picks a well-conditioned column, the skew part the sign.
        eye = torch.eye(3, dtype=e.dtype, device=e.device).view(3, 3, *[1] * (e.ndim - 2))
        outer = (0.5 * (e + e.transpose(0, 1)) - cosine * eye) / (1 - cosine)
        diagonal = torch.stack([outer[0, 0], outer[1, 1], outer[2, 2]])
        first = (diagonal[0] >= diagonal[1]) & (diagonal[0] >= diagonal[2])
        second = ~first & (diagonal[1] >= diagonal[2])
        u = torch.where(first, outer[:, 0], torch.where(second, outer[:, 1], outer[:, 2]))
        u = u / norm0(u).clamp(min=1e-300)
        u = torch.where((u * skew).sum(0) < 0, -u, u)
        omega = torch.where(near_pi, u * angle, omega)
    return omega, angle


def rotation_error(target: Tensor, current: Tensor) -> tuple[Tensor, Tensor]:
    """Batch-first :func:`rotation_error_soa`: rotations (..., 3, 3) → ω (..., 3), angle (...)."""
    omega, angle = rotation_error_soa(
        torch.movedim(target, (-2, -1), (0, 1)), torch.movedim(current, (-2, -1), (0, 1))
    )
    return torch.movedim(omega, 0, -1), angle


def planar_targets(group: TreeGroup, targets: Tensor) -> IKTargets:
    """(B, 2) planar targets of the primary EE as :class:`IKTargets`."""
    position = torch.cat([targets, torch.zeros_like(targets[:, :1])], -1)[:, None, :]
    return IKTargets(position, group.end_effectors[:1])


def residuals(
    group: TreeGroup, robot: Tensor, joint_positions: Tensor, targets: IKTargets
) -> tuple[Tensor, Tensor]:
    """(largest EE position error (B,), largest rotation error (B,)) by this library's FK."""
    if targets.rotation is None:  # positions only (the planar fast path builds no rotations)
        reached = group.positions(robot, joint_positions)[:, targets.end_effectors]
        position = torch.linalg.vector_norm(reached - targets.position, dim=-1).amax(-1)
        return position, torch.zeros_like(position)
    frames = group.fk(robot, joint_positions)[targets.end_effectors]
    position = torch.linalg.vector_norm(frames.position - targets.position, dim=-1).amax(-1)
    _, angle = rotation_error(targets.rotation.to(frames.rotation.dtype), frames.rotation)
    return position, angle.amax(-1)
