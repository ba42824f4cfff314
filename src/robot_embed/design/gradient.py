"""The ``gradient`` method of the design search: multi-start gradient descent on the
exact kinematics.

Each design's IK solutions (one per target, from its exact scoring) are held fixed while
Adam moves its link parameters (offsets, twists, flange) through the library's FK,
differentiable in them; the moved designs are then scored, which re-solves the IK from
the old solutions. The loss is a smooth share of missed targets, ``r / (r + SOFT_REACH)``
for a residual ``r`` (metres; an orientation's angle counted at ``tolerance_mm /
tolerance_deg``), plus ``size_weight`` × size: the objective's terms. A design that stops
improving for ``PATIENCE`` rounds is replaced by a new random one; one population per
joint count, scored in turn; types stay as drawn (discrete: no gradient moves them).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from robot_embed.configs import DesignConfig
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


def descend(
    config: DesignConfig, task: Task, designs: list[Design], q: Tensor, steps: int
) -> list[Design]:
    """``designs`` after ``steps`` Adam steps each on the gradient method's loss, their IK
    solutions ``q`` (D, T, J) held fixed."""
    out = list(designs)
    angle_scale = config.tolerance_mm * 1e-3 / math.radians(config.tolerance_deg)
    for dof in sorted({d.dof for d in designs}):
        rows = [i for i, d in enumerate(designs) if d.dof == dof]
        low, high = (torch.as_tensor(b) for b in bounds(config, dof))
        start = torch.as_tensor(np.stack([designs[i].parameters for i in rows]))
        slides = torch.as_tensor(prismatic(config, dof, start.numpy()))
        unit = ((start - low) / (high - low)).requires_grad_()
        joints = q[rows, :, :dof].double()
        optimizer = torch.optim.Adam([unit], lr=GRADIENT_LR)
        for _ in range(steps):
            parameters = low + (high - low) * unit
            position, rotation = arm_poses(config, dof, parameters, slides, joints)
            miss = (position - task.position).square().sum(-1)
            if task.rotation is not None:
                frobenius = (rotation - task.rotation).square().sum((-2, -1))
                miss = miss + angle_scale**2 * frobenius / 2  # |R - R*|² = 2 θ² for small θ
            residual = (miss + 1e-12).sqrt()
            loss = residual / (residual + SOFT_REACH)
            loss = (loss.mean(-1) + config.size_weight * sizes(config, dof, parameters)).sum()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            with torch.no_grad():
                unit.clamp_(0.0, 1.0)
        moved = (low + (high - low) * unit).detach().numpy()
        for i, parameters in zip(rows, moved, strict=True):
            out[i] = Design(dof, parameters)
    return out


def gradient_search(
    config: DesignConfig, scorer: ExactScorer, rng: np.random.Generator
) -> Iterator[int]:
    # One population per joint count, scored in turn as cma's strategies are: each batch
    # is one IK call on arms of one shape.
    populations = {dof: sample(config, rng, config.population, dof) for dof in config.dof}
    seeds: dict[int, Tensor | None] = dict.fromkeys(config.dof)
    best = {dof: [-math.inf] * config.population for dof in config.dof}
    stale = {dof: [0] * config.population for dof in config.dof}
    while True:
        for dof, designs in populations.items():
            scored = scorer.score(designs, seeds[dof])
            yield len(scorer.history)
            if len(scored) < len(designs):
                return
            for i, record in enumerate(scored):
                better = record.score > best[dof][i] + 1e-9
                best[dof][i] = max(best[dof][i], record.score)
                stale[dof][i] = 0 if better else stale[dof][i] + 1
            assert scorer.solutions is not None
            q = scorer.solutions.clone()
            designs[:] = descend(config, scorer.task, designs, q, config.gradient_steps)
            for i in [i for i, count in enumerate(stale[dof]) if count >= PATIENCE]:
                designs[i] = sample(config, rng, 1, dof)[0]
                best[dof][i], stale[dof][i], q[i] = -math.inf, 0, 0.0
            seeds[dof] = q
