"""The ``gradient`` method of the design search: multi-start gradient descent on the
exact kinematics, in two phases per design.

- Reach: each design's IK solutions (one per target, from its exact scoring) are held
  fixed while Adam moves its link parameters (offsets, twists, flange) through the
  library's FK, differentiable in them; the moved designs are then scored, which
  re-solves the IK from the old solutions. The loss is a smooth share of missed targets,
  ``r / (r + SOFT_REACH)`` for a residual ``r`` (metres; an orientation's angle counted at
  ``tolerance_mm / tolerance_deg``), plus ``size_weight`` × size: the objective's terms.
- Shrink: a design that reaches every target moves its link parameters and its joint
  positions together, on size + a penalty × the squared residuals (a penalty method for
  "the smallest arm that still reaches them all"); a shrunk design that lost a target
  is undone and shrunk again with the penalty tripled. Holding the joint positions while
  the links shrink would lose the targets that the links' shortening moves.

A design that stops improving for ``PATIENCE`` rounds is replaced by a new random one;
one population per joint count, scored in turn; types stay as drawn (discrete: no
gradient moves them).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from robot_embed.config.design import DesignConfig
from robot_embed.design.space import Design, bounds, geometry, prismatic, sample, sizes
from robot_embed.kinematics.fk import JointConstants, batch_first, compose
from robot_embed.kinematics.levels import LevelLayout, level_layout

if TYPE_CHECKING:
    from robot_embed.design.scoring import ExactScorer, Task

#: The residual (metres) at which a target counts as half missed in the gradient's loss.
SOFT_REACH = 0.05
#: Rounds without a better score before the gradient method redraws a design.
PATIENCE = 3
#: Adam's step on the parameters normalised to the unit box.
GRADIENT_LR = 0.02
#: The shrink's price of a squared residual (per m², summed over the targets) at the
#: start: it holds every target while the size falls (tripled after a shrink that lost one).
SHRINK_PENALTY = 1e3
#: The shrink's Adam step on the normalised parameters and on the joint positions, and
#: its steps between two exact scorings (slower and longer than the reach's: it must not
#: lose a target on the way).
SHRINK_LR = 3e-3
SHRINK_Q_LR = 5 * SHRINK_LR
SHRINK_STEPS = 100


@functools.cache
def _chain(nodes: int) -> LevelLayout:
    """The level layout of a serial chain of ``nodes`` nodes."""
    order = torch.arange(nodes)
    return level_layout(order - 1, order, order)


def arm_poses(
    config: DesignConfig, dof: int, parameters: Tensor, slides: Tensor, q: Tensor
) -> tuple[Tensor, Tensor]:
    """EE poses of arms of ``dof`` joints, differentiable in their ``parameters`` (D, W):
    ``slides`` (D, dof) which joints are prismatic, joint positions ``q`` (D, T, dof) →
    positions (D, T, 3), rotations (D, T, 3, 3). The library's FK (joint constants
    composed per level) on the design's own geometry (:func:`geometry`)."""
    count, targets = q.shape[:2]
    offsets, rotations = geometry(config, dof, parameters)
    axis = torch.zeros_like(offsets)
    axis[:, :dof, 2] = 1.0
    no_joint = slides.new_zeros((count, 1))
    slides = torch.cat([slides, no_joint], 1)
    rotates = torch.cat([~slides[:, :dof], no_joint], 1)
    constants = JointConstants.from_arrays(
        rotations, offsets, axis, rotates.to(offsets.dtype), slides.to(offsets.dtype)
    )
    robot = torch.arange(count).repeat_interleave(targets)
    nodes = torch.cat([q.reshape(count * targets, dof), q.new_zeros((count * targets, 1))], 1)
    rotation, position = constants.take(robot).local(nodes.T.to(offsets.dtype))
    frames = batch_first(*compose(rotation, position, _chain(dof + 1)))
    ee = frames.position[:, -1].view(count, targets, 3)
    return ee, frames.rotation[:, -1].view(count, targets, 3, 3)


def _miss(config: DesignConfig, task: Task, position: Tensor, rotation: Tensor) -> Tensor:
    """(D, T) squared residual of EE poses to the targets, metres² (an orientation's angle
    counted at ``tolerance_mm / tolerance_deg``)."""
    miss = (position - task.position).square().sum(-1)
    if task.rotation is not None:
        angle_scale = config.tolerance_mm * 1e-3 / math.radians(config.tolerance_deg)
        frobenius = (rotation - task.rotation).square().sum((-2, -1))
        miss = miss + angle_scale**2 * frobenius / 2  # |R - R*|² = 2 θ² for small θ
    return miss


def _move(
    config: DesignConfig,
    task: Task,
    dof: int,
    start: Tensor,
    q: Tensor,
    steps: int,
    penalty: Tensor | None,
) -> tuple[Tensor, Tensor]:
    """Adam on arms of ``dof`` joints (parameters ``start`` (D, W), IK solutions ``q``
    (D, T, dof)): the reach loss with ``q`` held (``penalty`` None), or the shrink loss,
    ``q`` moving within the limits. Returns the moved parameters and joint positions."""
    low, high = (torch.as_tensor(b) for b in bounds(config, dof))
    slides = torch.as_tensor(prismatic(config, dof, start.numpy()))
    limit = math.radians(config.joint_limit_deg)
    q_low = torch.where(slides, 0.0, -limit).to(q.dtype)[:, None]
    q_high = torch.where(slides, config.stroke, limit).to(q.dtype)[:, None]
    unit = ((start - low) / (high - low)).requires_grad_()
    joints = q.clone().requires_grad_(penalty is not None)
    if penalty is None:
        optimizer = torch.optim.Adam([unit], lr=GRADIENT_LR)
    else:
        optimizer = torch.optim.Adam(
            [{"params": [unit]}, {"params": [joints], "lr": SHRINK_Q_LR}], lr=SHRINK_LR
        )
    for _ in range(steps):
        parameters = low + (high - low) * unit
        miss = _miss(config, task, *arm_poses(config, dof, parameters, slides, joints))
        if penalty is None:
            residual = (miss + 1e-12).sqrt()
            loss = (residual / (residual + SOFT_REACH)).mean(-1)
            loss = loss + config.size_weight * sizes(config, dof, parameters)
        else:
            loss = sizes(config, dof, parameters) + penalty * miss.sum(-1)
        optimizer.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimizer.step()
        with torch.no_grad():
            unit.clamp_(0.0, 1.0)
            joints.copy_(torch.maximum(torch.minimum(joints, q_high), q_low))
    return (low + (high - low) * unit).detach(), joints.detach()


def descend(
    config: DesignConfig,
    task: Task,
    designs: list[Design],
    q: Tensor,
    steps: int,
    penalty: Tensor | None = None,
) -> tuple[list[Design], Tensor]:
    """``designs`` moved, and their joint positions: the designs with ``penalty`` (D,) NaN
    by ``steps`` Adam steps on the reach loss, their IK solutions ``q`` (D, T, J) held
    fixed; the others (designs that reach every target) by :data:`SHRINK_STEPS` on the
    shrink loss (size + ``penalty`` × squared residuals summed), their joint positions
    moving to keep each target reached."""
    out, q = list(designs), q.clone()
    penalty = torch.full((len(designs),), math.nan) if penalty is None else penalty
    for dof in sorted({d.dof for d in designs}):
        for shrink in (False, True):
            rows = [
                i
                for i, d in enumerate(designs)
                if d.dof == dof and bool(penalty[i].isnan()) != shrink
            ]
            if not rows:
                continue
            start = torch.as_tensor(np.stack([designs[i].parameters for i in rows]))
            weight = penalty[rows].double()[:, None] if shrink else None
            moved, q[rows, :, :dof] = _move(
                config,
                task,
                dof,
                start,
                q[rows, :, :dof].double(),
                SHRINK_STEPS if shrink else steps,
                weight,
            )
            for i, parameters in zip(rows, moved.numpy(), strict=True):
                out[i] = Design(dof, parameters)
    return out, q


def gradient_search(
    config: DesignConfig, scorer: ExactScorer, rng: np.random.Generator
) -> Iterator[int]:
    # One population per joint count, scored in turn as cma's strategies are: each batch
    # is one IK call on arms of one shape. A slot whose best design reaches every target
    # shrinks from that design (a worse shrink is undone and retried with the penalty
    # tripled); the others descend on the reach loss from their latest design.
    populations = {dof: sample(config, rng, config.population, dof) for dof in config.dof}
    seeds: dict[int, Tensor | None] = dict.fromkeys(config.dof)
    best: dict[int, list[tuple[float, Design, Tensor] | None]] = {
        dof: [None] * config.population for dof in config.dof
    }
    stale = {dof: [0] * config.population for dof in config.dof}
    penalty = {dof: torch.full((config.population,), math.nan) for dof in config.dof}
    while True:
        for dof, designs in populations.items():
            scored = scorer.score(designs, seeds[dof])
            yield len(scorer.history)
            if len(scored) < len(designs):
                return
            assert scorer.solutions is not None
            q = scorer.solutions.clone()
            for i, record in enumerate(scored):
                kept = best[dof][i]
                if kept is None or record.score > kept[0] + 1e-9:
                    best[dof][i], stale[dof][i] = (record.score, record.design, q[i].clone()), 0
                    if record.reached == 1.0 and penalty[dof][i].isnan():
                        penalty[dof][i] = SHRINK_PENALTY
                else:
                    stale[dof][i] += 1
                    if not penalty[dof][i].isnan():  # undo the shrink, more firmly
                        designs[i], q[i] = kept[1], kept[2]
                        penalty[dof][i] *= 3.0
            designs[:], q = descend(
                config, scorer.task, designs, q, config.gradient_steps, penalty[dof]
            )
            for i in [i for i, count in enumerate(stale[dof]) if count >= PATIENCE]:
                designs[i] = sample(config, rng, 1, dof)[0]
                best[dof][i], stale[dof][i], q[i] = None, 0, 0.0
                penalty[dof][i] = math.nan
            seeds[dof] = q
