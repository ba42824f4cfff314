import math

import numpy as np
import pybullet
import torch

from robot_embed.kinematics import TreeGroup, forward_kinematics, wrap_angle
from robot_embed.robots import reacher, sample_reachers, to_urdf


def test_hand_computed_poses():
    tree = reacher([0.3, 0.2])
    q = torch.tensor(
        [[0.0, 0.0], [math.pi / 2, 0.0], [math.pi / 2, -math.pi / 2]], dtype=torch.float64
    )
    ee = forward_kinematics(tree, q)[:, tree.primary_end_effector]
    expected = torch.tensor([[0.5, 0.0], [0.0, 0.5], [0.2, 0.3]], dtype=torch.float64)
    torch.testing.assert_close(ee, expected, atol=1e-15, rtol=0)


def test_branching_hand_computed(fork):
    q = torch.tensor([[math.pi / 2, 0.0, 0.0]], dtype=torch.float64)
    p = forward_kinematics(fork, q)[0]
    # node 1 at (0, 0.3) heading +90°; node 2 along 90°+0.4; EE 4 along 90°-0.6.
    torch.testing.assert_close(p[1], torch.tensor([0.0, 0.3], dtype=torch.float64))
    a2, a4 = math.pi / 2 + 0.4, math.pi / 2 - 0.6
    torch.testing.assert_close(
        p[2], torch.tensor([0.2 * math.cos(a2), 0.3 + 0.2 * math.sin(a2)], dtype=torch.float64)
    )
    torch.testing.assert_close(
        p[4], torch.tensor([0.25 * math.cos(a4), 0.3 + 0.25 * math.sin(a4)], dtype=torch.float64)
    )
    a3 = a2  # joint 2 at 0: the link to node 3 continues node 2's heading
    torch.testing.assert_close(
        p[3], p[2] + 0.15 * torch.tensor([math.cos(a3), math.sin(a3)], dtype=torch.float64)
    )


def test_batched_equals_one_by_one():
    trees = sample_reachers(3, 5, np.random.default_rng(1))
    group = TreeGroup.from_trees(trees)
    robot = torch.tensor([0, 3, 1, 4, 2, 0])
    q = torch.rand(6, 3, dtype=torch.float64) * 4 - 2
    batched = group.positions(robot, q)
    for row in range(6):
        single = forward_kinematics(trees[int(robot[row])], q[row : row + 1])[0]
        assert torch.equal(batched[row], single)


def test_gradcheck_float64(fork):
    q = torch.rand(4, fork.n_joints, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: forward_kinematics(fork, a), (q,))
    chain = reacher([0.3, 0.1, 0.25])
    q = torch.rand(4, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: forward_kinematics(chain, a), (q,))


def test_float32_matches_float64():
    tree = reacher([0.3, 0.2, 0.1])
    q = torch.rand(16, 3, dtype=torch.float64) * 6 - 3
    p64 = forward_kinematics(tree, q)
    p32 = forward_kinematics(tree, q.float())
    assert p32.dtype == torch.float32
    torch.testing.assert_close(p32.double(), p64, atol=1e-6, rtol=0)


def test_pybullet_fk_agrees_within_1e9(tmp_path, fork):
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
                ours = forward_kinematics(tree, torch.tensor(q[None]))[0]
                for node in range(1, tree.n_nodes):
                    # [0], the inertial frame (at the link origin in our URDFs), is kept in
                    # double precision; [4], worldLinkFramePosition, drifts by ~2e-8 m.
                    theirs = pybullet.getLinkState(
                        body, node, computeForwardKinematics=True, physicsClientId=client
                    )[0]
                    assert abs(theirs[2]) < 1e-12
                    np.testing.assert_allclose(ours[node].numpy(), theirs[:2], atol=1e-9, rtol=0)
    finally:
        pybullet.disconnect(client)


def test_wrap_angle_range():
    q = torch.tensor([-math.pi, math.pi, 3 * math.pi, -26.0, 0.5], dtype=torch.float64)
    wrapped = wrap_angle(q)
    assert torch.all(wrapped > -math.pi) and torch.all(wrapped <= math.pi)
    torch.testing.assert_close(torch.cos(wrapped), torch.cos(q))
    assert wrapped[0] == math.pi and wrapped[4] == 0.5
