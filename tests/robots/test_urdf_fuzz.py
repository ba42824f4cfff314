"""Property-based fuzzing of the URDF importer: random and mutated files never raise
anything but the one-line InputError, and random valid robots import with the right FK."""

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_embed.errors import InputError
from robot_embed.kinematics import forward_kinematics
from robot_embed.robots import parse_urdf
from robot_embed.robots.urdf import rpy_to_matrix
from tests.conftest import pybullet_data_path

FUZZ = settings(
    max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
SEEDS = [
    (pybullet_data_path() / name).read_bytes()
    for name in ("kuka_iiwa/model.urdf", "franka_panda/panda.urdf", "a1/a1.urdf", "r2d2.urdf")
]


def _parses_or_refuses(data: bytes) -> None:
    try:
        tree = parse_urdf(data)
    except InputError:
        return
    # What loads is a valid tree: every invariant holds and FK is finite.
    assert tree.n_nodes >= 2 and tree.n_joints >= 1
    q = torch.zeros(1, tree.n_joints, dtype=torch.float64)
    assert bool(torch.isfinite(forward_kinematics(tree, q).position).all())


@FUZZ
@given(st.binary(max_size=4096))
def test_random_bytes(data):
    _parses_or_refuses(data)


@FUZZ
@given(
    st.sampled_from(range(len(SEEDS))),
    st.lists(
        st.tuples(
            st.integers(0, 40_000),
            st.sampled_from(["flip", "delete", "insert"]),
            st.binary(min_size=1, max_size=8),
        ),
        min_size=1,
        max_size=6,
    ),
)
def test_mutated_real_robot_files(seed, edits):
    data = bytearray(SEEDS[seed])
    for position, kind, payload in edits:
        at = position % max(len(data), 1)
        if kind == "flip":
            data[at] ^= payload[0] or 1
        elif kind == "delete":
            del data[at : at + len(payload)]
        else:
            data[at:at] = payload
    _parses_or_refuses(bytes(data))


_TOKENS = [
    "0",
    "1",
    "-1",
    "0.5",
    "1e300",
    "nan",
    "inf",
    "",
    "a",
    "1 2",
    "1 2 3",
    "1,2,3",
    "$(x)",
    "1e-320",
]


@FUZZ
@given(
    st.lists(
        st.tuples(
            st.sampled_from(
                [
                    "revolute",
                    "continuous",
                    "prismatic",
                    "fixed",
                    "floating",
                    "spherical",
                    "planar",
                    None,
                ]
            ),
            st.integers(-1, 6),
            st.sampled_from(_TOKENS),
            st.sampled_from(_TOKENS),
            st.sampled_from(_TOKENS),
            st.sampled_from(_TOKENS),
            st.booleans(),
        ),
        min_size=0,
        max_size=8,
    )
)
def test_structured_hostile_robots(joints):
    """Joints with odd types, dangling or looping parents and odd numbers."""
    parts = ['<robot name="fuzz">'] + [f'<link name="l{i}"/>' for i in range(len(joints) + 1)]
    for i, (kind, parent, xyz, rpy, axis, limit, mimic) in enumerate(joints):
        kind_attr = "" if kind is None else f' type="{kind}"'
        parts.append(
            f'<joint name="j{i}"{kind_attr}><parent link="l{parent}"/><child link="l{i + 1}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
            f'<limit lower="-{limit}" upper="{limit}"/>'
            + ('<mimic joint="j0" multiplier="2"/>' if mimic else "")
            + "</joint>"
        )
    parts.append("</robot>")
    _parses_or_refuses("".join(parts).encode())


def _homogeneous(xyz, rpy):
    out = np.eye(4)
    out[:3, :3] = rpy_to_matrix(*rpy)
    out[:3, 3] = xyz
    return out


@settings(max_examples=120, deadline=None, derandomize=True)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["revolute", "prismatic", "fixed", "continuous"]),
            st.lists(st.floats(-0.5, 0.5, allow_subnormal=False), min_size=3, max_size=3),
            st.lists(st.floats(-3.0, 3.0, allow_subnormal=False), min_size=3, max_size=3),
            st.lists(st.floats(-1.0, 1.0, allow_subnormal=False), min_size=3, max_size=3).filter(
                lambda a: math.hypot(*a) > 0.1
            ),
            st.floats(-1.0, 1.0, allow_subnormal=False),
        ),
        min_size=1,
        max_size=7,
    )
)
def test_random_chains_import_with_the_fk_of_their_file(joints):
    """FK of the imported tree equals the product of the file's transforms, whatever mix of
    fixed and movable joints (the fixed ones merged away)."""
    if all(kind == "fixed" for kind, *_ in joints):
        joints = [("revolute", [0, 0, 0.1], [0, 0, 0], [0, 0, 1], 0.3), *joints]
    parts = ['<robot name="chain">'] + [f'<link name="l{i}"/>' for i in range(len(joints) + 1)]
    for i, (kind, xyz, rpy, axis, _) in enumerate(joints):
        parts.append(
            f'<joint name="j{i}" type="{kind}"><parent link="l{i}"/><child link="l{i + 1}"/>'
            f'<origin xyz="{" ".join(map(repr, xyz))}" rpy="{" ".join(map(repr, rpy))}"/>'
            f'<axis xyz="{" ".join(map(repr, axis))}"/><limit lower="-2" upper="2"/></joint>'
        )
    parts.append("</robot>")
    tree = parse_urdf("".join(parts), end_effectors=[f"l{len(joints)}"])
    movable = [j for j in joints if j[0] != "fixed"]
    q = torch.tensor([[value for *_, value in movable]], dtype=torch.float64)
    ours = forward_kinematics(tree, q).position[0, -1].numpy()
    pose = np.eye(4)
    for kind, xyz, rpy, axis, value in joints:
        pose = pose @ _homogeneous(xyz, rpy)
        a = np.asarray(axis) / np.linalg.norm(axis)
        motion = np.eye(4)
        if kind in ("revolute", "continuous"):
            k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            motion[:3, :3] = np.eye(3) + math.sin(value) * k + (1 - math.cos(value)) * k @ k
        elif kind == "prismatic":
            motion[:3, 3] = a * value
        pose = pose @ motion
    np.testing.assert_allclose(ours, pose[:3, 3], atol=1e-12)


def test_the_importer_raises_only_input_errors_on_the_hostile_classes():
    for text in ("", "<", "<robot/>", "<robot><joint/></robot>", "\ufeff<robot/>"):
        with pytest.raises(InputError):
            parse_urdf(text)
