"""The design space: serial arms as parameter vectors, decoded to kinematic trees.

An arm of n joints is ``5n + 3`` numbers. Per joint: the offset (x, y, z) from the
previous joint's frame (the base for the first), its norm clipped to ``max_link``; a twist
about the new frame's x (the joint turns or slides along its local z, so twists span every
axis direction, as Denavit–Hartenberg's α does); and a type gene (> 0: prismatic, where
the space allows it). Then the flange: the EE's offset from the last joint. The base sits
at the origin. Size is the total link length, every offset's norm summed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from robot_embed.config.design import DesignConfig
from robot_embed.robots.tree import NONE, PRISMATIC, REVOLUTE, KinematicTree

#: Numbers per joint: offset x, y, z; twist; type gene.
PER_JOINT = 5
FLANGE = 3


@dataclass(frozen=True)
class Design:
    """One arm: its joint count and parameter vector (``5 * dof + 3``)."""

    dof: int
    parameters: np.ndarray


def width(dof: int) -> int:
    return PER_JOINT * dof + FLANGE


def bounds(config: DesignConfig, dof: int) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of every parameter of an arm of ``dof`` joints."""
    joint_low = [-config.max_link] * 3 + [-math.pi, -1.0]
    joint_high = [config.max_link] * 3 + [math.pi, 1.0]
    low = np.asarray(joint_low * dof + [-config.max_link] * FLANGE)
    high = np.asarray(joint_high * dof + [config.max_link] * FLANGE)
    return low, high


def geometry(config: DesignConfig, dof: int, parameters: Tensor) -> tuple[Tensor, Tensor]:
    """The fixed transforms of arms of ``dof`` joints from their parameters (D, 5 dof + 3):
    offsets (D, dof + 1, 3), each clipped to ``max_link``, and rotations (D, dof + 1, 3, 3),
    each joint's twist about x (the flange: none). Differentiable in ``parameters`` (the
    gradient method moves them); :func:`decode` and :func:`size` read the same."""
    joints = parameters[:, : PER_JOINT * dof].unflatten(1, (dof, PER_JOINT))
    offsets = torch.cat([joints[..., :3], parameters[:, None, PER_JOINT * dof :]], 1)
    norm = torch.linalg.vector_norm(offsets, dim=-1, keepdim=True)
    offsets = offsets * (config.max_link / norm.clamp(min=1e-12)).clamp(max=1.0)
    twist = torch.cat([joints[..., 3], torch.zeros_like(joints[:, :1, 3])], 1)
    cos, sin, one, zero = torch.cos(twist), torch.sin(twist), torch.ones_like(twist), 0 * twist
    rows = [one, zero, zero, zero, cos, -sin, zero, sin, cos]
    return offsets, torch.stack(rows, -1).unflatten(-1, (3, 3))


def _geometry(config: DesignConfig, design: Design) -> tuple[np.ndarray, np.ndarray]:
    parameters = torch.as_tensor(design.parameters, dtype=torch.float64)[None]
    offsets, rotations = geometry(config, design.dof, parameters)
    return offsets[0].numpy(), rotations[0].numpy()


def sizes(config: DesignConfig, dof: int, parameters: Tensor) -> Tensor:
    """(D,) total link length in metres of arms of ``dof`` joints (D, 5 dof + 3),
    differentiable."""
    return torch.linalg.vector_norm(geometry(config, dof, parameters)[0], dim=-1).sum(-1)


def size(config: DesignConfig, design: Design) -> float:
    """Total link length in metres."""
    parameters = torch.as_tensor(design.parameters, dtype=torch.float64)[None]
    return float(sizes(config, design.dof, parameters)[0])


def decode(config: DesignConfig, design: Design, name: str = "design") -> KinematicTree:
    """The kinematic tree of ``design``: ``dof`` joints and an EE leaf, in pre-order."""
    if design.parameters.shape != (width(design.dof),):
        raise ValueError(
            f"expected {width(design.dof)} parameters for {design.dof} joints, "
            f"got {design.parameters.shape}"
        )
    offsets, rotation = _geometry(config, design)
    limit = math.radians(config.joint_limit_deg)
    slides = prismatic(config, design.dof, design.parameters)
    n = design.dof + 1
    axis = np.zeros((n, 3))
    axis[:-1, 2] = 1.0
    return KinematicTree(
        parents=np.arange(n) - 1,
        joint_types=np.asarray([PRISMATIC if s else REVOLUTE for s in slides] + [NONE]),
        origin_xyz=offsets,
        origin_rotation=rotation,
        axis=axis,
        joint_lower=np.asarray([0.0 if s else -limit for s in slides] + [0.0]),
        joint_upper=np.asarray([config.stroke if s else limit for s in slides] + [0.0]),
        name=name,
    )


def prismatic(config: DesignConfig, dof: int, parameters: np.ndarray) -> np.ndarray:
    """(..., dof) which joints slide: a positive type gene, where the space allows it."""
    genes = parameters[..., : PER_JOINT * dof].reshape(*parameters.shape[:-1], dof, PER_JOINT)
    return config.prismatic & (genes[..., 4] > 0)


def sample(
    config: DesignConfig, rng: np.random.Generator, count: int, dof: int | None = None
) -> list[Design]:
    """``count`` designs drawn uniformly: a joint count from the range (or ``dof``), then
    every parameter within its bounds."""
    counts = rng.choice(np.asarray(config.dof), size=count) if dof is None else [dof] * count
    return [Design(int(d), rng.uniform(*bounds(config, int(d)))) for d in counts]
