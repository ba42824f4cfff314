import math

import numpy as np
import pybullet
import pytest
import torch

from robot_embed.kinematics import (
    RobotTable,
    TreeGroup,
    flat_forward_kinematics,
    forward_kinematics,
    wrap_angle,
)
from robot_embed.kinematics.fk import matrix_to_quaternion, quaternion_to_matrix
from robot_embed.robots import reacher, read_urdf, sample_family, sample_reachers, to_urdf
from tests.conftest import ALL_REAL_ROBOTS, pybullet_data_path

#: Files that Pinocchio's strict URDF parser (urdfdom) refuses though PyBullet loads them:
#: commas between numbers, a four-number rpy, and "-1.57." as a number.
PINOCCHIO_REFUSES = {
    "bicycle/bike.urdf",
    "biped/biped2d_pybullet.urdf",
    "quadruped/microtaur/microtaur.urdf",
}
#: PyBullet cannot find this file's meshes and refuses to load it.
PYBULLET_REFUSES = {"kuka_iiwa/model_for_sdf.urdf"}


def _random_positions(tree, count, rng):
    lower, upper = tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
    lower = np.where(np.isfinite(lower), lower, -1.0)
    upper = np.where(np.isfinite(upper), upper, 1.0)
    return torch.tensor(lower + (upper - lower) * rng.random((count, len(lower))))


def _node_positions(tree, q):
    """Every movable node's position, mimic joints following their source."""
    nodes = np.zeros((q.shape[0], tree.n_nodes))
    nodes[:, tree.joint_nodes] = q.numpy()
    for i in np.flatnonzero(tree.mimic_source >= 0):
        nodes[:, i] = (
            tree.mimic_multiplier[i] * nodes[:, tree.mimic_source[i]] + tree.mimic_offset[i]
        )
    return nodes


def test_hand_computed_poses():
    tree = reacher([0.3, 0.2])
    q = torch.tensor(
        [[0.0, 0.0], [math.pi / 2, 0.0], [math.pi / 2, -math.pi / 2]], dtype=torch.float64
    )
    ee = forward_kinematics(tree, q).position[:, tree.primary_end_effector]
    expected = torch.tensor([[0.5, 0, 0], [0, 0.5, 0], [0.2, 0.3, 0]], dtype=torch.float64)
    torch.testing.assert_close(ee, expected, atol=1e-15, rtol=0)


def test_branching_hand_computed(fork):
    q = torch.tensor([[math.pi / 2, 0.0, 0.0]], dtype=torch.float64)
    p = forward_kinematics(fork, q).position[0, :, :2]
    # node 1 at (0, 0.3) heading +90°; node 2 along 90°+0.4; EE 4 along 90°-0.6.
    torch.testing.assert_close(p[1], torch.tensor([0.0, 0.3], dtype=torch.float64))
    a2, a4 = math.pi / 2 + 0.4, math.pi / 2 - 0.6
    torch.testing.assert_close(
        p[2], torch.tensor([0.2 * math.cos(a2), 0.3 + 0.2 * math.sin(a2)], dtype=torch.float64)
    )
    torch.testing.assert_close(
        p[4], torch.tensor([0.25 * math.cos(a4), 0.3 + 0.25 * math.sin(a4)], dtype=torch.float64)
    )
    torch.testing.assert_close(
        p[3], p[2] + 0.15 * torch.tensor([math.cos(a2), math.sin(a2)], dtype=torch.float64)
    )


def test_spatial_hand_computed():
    """A prismatic joint along x after a revolute joint about z, by hand."""
    tree = sample_family("arm", 2, 1, np.random.default_rng(0))[0]
    tree = type(tree)(
        parents=np.array([-1, 0, 1]),
        joint_types=np.array([1, 3, 0]),
        origin_xyz=np.array([[0, 0, 0.1], [0.2, 0, 0], [0, 0, 0.05]], dtype=float),
        origin_rotation=np.broadcast_to(np.eye(3), (3, 3, 3)).copy(),
        axis=np.array([[0, 0, 1], [1, 0, 0], [0, 0, 0]], dtype=float),
        joint_lower=np.array([-3.0, 0.0, 0.0]),
        joint_upper=np.array([3.0, 0.5, 0.0]),
    )
    q = torch.tensor([[math.pi / 2, 0.3]], dtype=torch.float64)
    frames = forward_kinematics(tree, q)
    torch.testing.assert_close(
        frames.position[0, 1], torch.tensor([0.0, 0.5, 0.1], dtype=torch.float64)
    )
    torch.testing.assert_close(
        frames.position[0, 2], torch.tensor([0.0, 0.5, 0.15], dtype=torch.float64)
    )
    rz = torch.tensor([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    torch.testing.assert_close(frames.rotation[0, 2], rz, atol=1e-15, rtol=0)


def test_planar_fast_path_equals_the_se3_path(fork):
    for tree in (reacher([0.3, 0.2, 0.25]), fork):
        group = TreeGroup.from_trees([tree])
        q = torch.rand(32, tree.n_joints, dtype=torch.float64) * 6 - 3
        robot = torch.zeros(32, dtype=torch.long)
        fast = group.fk(robot, q)
        group.planar = False
        general = group.fk(robot, q)
        torch.testing.assert_close(fast.position, general.position, atol=1e-14, rtol=0)
        torch.testing.assert_close(fast.rotation, general.rotation, atol=1e-14, rtol=0)


@pytest.mark.parametrize("path", ALL_REAL_ROBOTS)
def test_fk_equals_pinocchio_on_real_robots(path):
    """float64 FK within 1e-9 m and 1e-9 rad of Pinocchio at random joint positions."""
    if path in PINOCCHIO_REFUSES:
        pytest.skip(f"Pinocchio's URDF parser refuses {path}; PyBullet checks it")
    import pinocchio

    file = pybullet_data_path() / path
    tree = read_urdf(file)
    q = _random_positions(tree, 8, np.random.default_rng(0))
    ours = forward_kinematics(tree, q)
    nodes = _node_positions(tree, q)
    model = pinocchio.buildModelFromUrdf(str(file))
    data = model.createData()
    for b in range(q.shape[0]):
        qp = pinocchio.neutral(model)
        for i in np.flatnonzero(tree.movable):
            joint = model.joints[model.getJointId(tree.joint_names[i])]
            if joint.nq == 2:  # continuous joints are (cos, sin) in Pinocchio
                qp[joint.idx_q : joint.idx_q + 2] = [math.cos(nodes[b, i]), math.sin(nodes[b, i])]
            else:
                qp[joint.idx_q] = nodes[b, i]
        pinocchio.forwardKinematics(model, data, qp)
        pinocchio.updateFramePlacements(model, data)
        for i in range(tree.n_nodes):
            if i == 0 and not tree.movable[0]:
                continue  # the fixed base
            frame = data.oMf[model.getFrameId(tree.link_names[i], pinocchio.BODY)]
            np.testing.assert_allclose(
                ours.position[b, i].numpy(), frame.translation, atol=1e-9, rtol=0
            )
            angle = np.linalg.norm(pinocchio.log3(frame.rotation.T @ ours.rotation[b, i].numpy()))
            assert angle < 1e-9


@pytest.mark.parametrize("path", ALL_REAL_ROBOTS)
def test_fk_equals_pybullet_on_real_robots(path):
    """Within 1e-6 m of PyBullet's link frames (kept in single precision, ~3e-8 m off)."""
    if path in PYBULLET_REFUSES:
        pytest.skip(f"PyBullet refuses {path} (its meshes are missing); Pinocchio checks it")
    file = pybullet_data_path() / path
    tree = read_urdf(file)
    q = _random_positions(tree, 8, np.random.default_rng(1))
    ours = forward_kinematics(tree, q).position.numpy()
    nodes = _node_positions(tree, q)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(file), useFixedBase=True, physicsClientId=client)
        info = [
            pybullet.getJointInfo(body, j, physicsClientId=client)
            for j in range(pybullet.getNumJoints(body, physicsClientId=client))
        ]
        joint_index = {i[1].decode(): i[0] for i in info}
        link_index = {i[12].decode(): i[0] for i in info}
        for b in range(q.shape[0]):
            for i in np.flatnonzero(tree.movable):
                pybullet.resetJointState(
                    body, joint_index[tree.joint_names[i]], nodes[b, i], physicsClientId=client
                )
            for i in range(tree.n_nodes):
                if tree.link_names[i] not in link_index:
                    continue  # the base
                state = pybullet.getLinkState(
                    body,
                    link_index[tree.link_names[i]],
                    computeForwardKinematics=True,
                    physicsClientId=client,
                )
                np.testing.assert_allclose(ours[b, i], state[4], atol=1e-6, rtol=0)
    finally:
        pybullet.disconnect(client)


def test_gradcheck_float64(fork):
    q = torch.rand(4, fork.n_joints, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: forward_kinematics(fork, a).position, (q,))
    arm = sample_family("arm", 5, 4, np.random.default_rng(3))
    arm = next(t for t in arm if (t.joint_types == 3).any())  # one with a prismatic joint
    q = torch.rand(3, arm.n_joints, dtype=torch.float64, requires_grad=True)
    frames = lambda a: tuple(forward_kinematics(arm, a).__dict__.values())  # noqa: E731
    assert torch.autograd.gradcheck(frames, (q,))
    table = RobotTable([arm, fork])
    flat = table.gather(torch.tensor([0, 1]))
    q = torch.rand(2, arm.n_joints, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda a: flat_forward_kinematics(flat, flat.node_positions(a)).position, (q,)
    )


def test_float32_matches_float64():
    tree = read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")
    q = _random_positions(tree, 16, np.random.default_rng(2))
    p64 = forward_kinematics(tree, q)
    p32 = forward_kinematics(tree, q.float())
    assert p32.position.dtype == torch.float32
    torch.testing.assert_close(p32.position.double(), p64.position, atol=1e-6, rtol=0)
    torch.testing.assert_close(p32.rotation.double(), p64.rotation, atol=1e-6, rtol=0)


def test_quaternions_round_trip():
    tree = read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")
    rotation = forward_kinematics(
        tree, _random_positions(tree, 256, np.random.default_rng(4))
    ).rotation
    quaternion = matrix_to_quaternion(rotation)
    assert torch.all(quaternion[..., 0] >= 0)
    torch.testing.assert_close(quaternion_to_matrix(quaternion), rotation, atol=1e-12, rtol=0)


def test_wrap_angle_range():
    q = torch.tensor([-math.pi, math.pi, 3 * math.pi, -26.0, 0.5], dtype=torch.float64)
    wrapped = wrap_angle(q)
    assert torch.all(wrapped > -math.pi) and torch.all(wrapped <= math.pi)
    torch.testing.assert_close(torch.cos(wrapped), torch.cos(q))
    assert wrapped[0] == math.pi and wrapped[4] == 0.5


def test_exported_planar_robots_match_pybullet_in_double_precision(tmp_path, fork):
    client = pybullet.connect(pybullet.DIRECT)
    rng = np.random.default_rng(0)
    try:
        for i, tree in enumerate([*sample_reachers(4, 3, rng), fork]):
            path = tmp_path / f"{i}.urdf"
            path.write_text(to_urdf(tree))
            body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
            for _ in range(5):
                q = rng.uniform(
                    tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
                )
                for node, angle in zip(tree.joint_nodes, q, strict=True):
                    pybullet.resetJointState(body, int(node), float(angle), physicsClientId=client)
                ours = forward_kinematics(tree, torch.tensor(q[None])).position[0]
                for node in range(1, tree.n_nodes):
                    # [0], the inertial frame (at the link origin in our URDFs), is kept in
                    # double precision; [4], worldLinkFramePosition, drifts by ~2e-8 m.
                    theirs = pybullet.getLinkState(
                        body, node, computeForwardKinematics=True, physicsClientId=client
                    )[0]
                    np.testing.assert_allclose(ours[node].numpy(), theirs, atol=1e-9, rtol=0)
    finally:
        pybullet.disconnect(client)


def test_composing_in_level_order_gives_the_node_order_frames():
    """A branched robot's frames composed with its nodes renumbered level by level (each
    level a slice, written in place) equal those composed in node order; with a gradient
    the composition takes the path that differentiates."""
    from robot_embed.kinematics.fk import compose
    from robot_embed.robots import linkages
    from robot_embed.robots.mjcf import parse_mjcf

    tree = parse_mjcf(linkages.delta(0.2, 0.05, 0.3, 0.8), "delta", ["ee"])
    group = TreeGroup.from_trees([tree])
    layout = group.layout
    levels = layout.in_level_order()
    assert not layout.identity and levels.identity
    assert all(level.start >= 0 for level in levels.levels)
    q = torch.randn(group.n_nodes, 5, dtype=torch.float64)
    local_r, local_p = group.constants.local(q)
    rotation, position = compose(local_r, local_p, layout)
    order = layout.order
    by_row = compose(local_r.index_select(2, order), local_p.index_select(1, order), levels)
    row = layout.position
    assert torch.allclose(by_row[0].index_select(2, row), rotation, atol=1e-14)
    assert torch.allclose(by_row[1].index_select(1, row), position, atol=1e-14)
    # a serial chain is numbered level by level already: composed in place, from
    # permuted (non-contiguous) inputs too
    kuka = TreeGroup.from_trees([read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")])
    assert kuka.layout.identity
    serial_q = torch.randn(kuka.n_nodes, 4, dtype=torch.float64)
    serial_r, serial_p = kuka.constants.local(serial_q)
    strided = serial_r.permute(3, 2, 0, 1).contiguous().permute(2, 3, 1, 0)
    assert not strided.is_contiguous()
    in_place = compose(strided, serial_p, kuka.layout)
    traced_r = serial_r.clone().requires_grad_(True)
    reference = compose(traced_r, serial_p, kuka.layout)  # the path that differentiates
    assert torch.allclose(in_place[0], reference[0].detach(), atol=1e-14)
    assert torch.allclose(in_place[1], reference[1].detach(), atol=1e-14)
    grad_p = local_p.index_select(1, order).clone().requires_grad_(True)
    _, traced = compose(local_r.index_select(2, order), grad_p, levels)
    traced.sum().backward()
    assert grad_p.grad is not None and bool(grad_p.grad.abs().sum() > 0)
