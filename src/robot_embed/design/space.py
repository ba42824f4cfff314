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

from robot_embed.configs import DesignConfig
from robot_embed.robots.tree import NONE, PRISMATIC, REVOLUTE, KinematicTree
from robot_embed.robots.urdf import rpy_to_matrix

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


def _offsets(config: DesignConfig, design: Design) -> np.ndarray:
    """(dof + 1, 3) offsets, each clipped to ``max_link``: the joints', then the flange's."""
    p = design.parameters
    joints = p[: PER_JOINT * design.dof].reshape(design.dof, PER_JOINT)[:, :3]
    offsets = np.concatenate([joints, p[None, PER_JOINT * design.dof :]])
    norm = np.linalg.norm(offsets, axis=1, keepdims=True)
    return offsets * np.minimum(1.0, config.max_link / np.maximum(norm, 1e-12))


def size(config: DesignConfig, design: Design) -> float:
    """Total link length in metres."""
    return float(np.linalg.norm(_offsets(config, design), axis=1).sum())


def decode(config: DesignConfig, design: Design, name: str = "design") -> KinematicTree:
    """The kinematic tree of ``design``: ``dof`` joints and an EE leaf, in pre-order."""
    if design.parameters.shape != (width(design.dof),):
        raise ValueError(
            f"expected {width(design.dof)} parameters for {design.dof} joints, "
            f"got {design.parameters.shape}"
        )
    offsets = _offsets(config, design)
    genes = design.parameters[: PER_JOINT * design.dof].reshape(design.dof, PER_JOINT)
    limit = math.radians(config.joint_limit_deg)
    slides = config.prismatic & (genes[:, 4] > 0)
    n = design.dof + 1
    rotation = np.stack([rpy_to_matrix(t, 0.0, 0.0) for t in genes[:, 3]] + [np.eye(3)])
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


def sample(config: DesignConfig, rng: np.random.Generator, count: int) -> list[Design]:
    """``count`` designs drawn uniformly: a joint count from the range, then every
    parameter within its bounds."""
    out = []
    for dof in rng.choice(np.asarray(config.dof), size=count):
        low, high = bounds(config, int(dof))
        out.append(Design(int(dof), rng.uniform(low, high)))
    return out
