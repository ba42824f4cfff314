import math

import numpy as np
import pybullet
import pytest
import torch

from robot_embed.config.design import DesignConfig
from robot_embed.design.space import Design, bounds, decode, sample, size, width
from robot_embed.kinematics import forward_kinematics
from robot_embed.robots import read_urdf, write_urdf
from robot_embed.robots.tree import NONE, PRISMATIC, REVOLUTE


def _design(dof: int, offset: list[float], twist: float = 0.0, gene: float = -1.0) -> Design:
    joint = [*offset, twist, gene]
    return Design(dof, np.asarray(joint * dof + [0.0, 0.0, 0.1]))


def test_decode_lays_out_a_serial_arm():
    config = DesignConfig(prismatic=True)
    params = _design(3, [0.0, 0.0, 0.2]).parameters
    params[4] = 1.0  # the first joint's type gene: prismatic
    tree = decode(config, Design(3, params))
    assert tree.parents.tolist() == [-1, 0, 1, 2]
    assert tree.joint_types.tolist() == [PRISMATIC, REVOLUTE, REVOLUTE, NONE]
    assert tree.joint_upper[0] == config.stroke and tree.joint_lower[0] == 0.0
    assert tree.joint_upper[1] == pytest.approx(math.radians(config.joint_limit_deg))
    # At zero: three 0.2 m links up z and a 0.1 m flange.
    ee = forward_kinematics(tree, torch.zeros(1, 3, dtype=torch.float64)).position[0, -1]
    torch.testing.assert_close(ee, torch.tensor([0.0, 0.0, 0.7], dtype=torch.float64))
    assert size(config, Design(3, params)) == pytest.approx(0.7)
    # Without prismatic joints in the space, the gene is ignored.
    assert decode(DesignConfig(), Design(3, params)).joint_types[0] == REVOLUTE


def test_offsets_are_clipped_to_the_longest_link_and_size_counts_them():
    config = DesignConfig(max_link=0.5)
    design = _design(2, [3.0, 4.0, 0.0])  # 5 m asked: 0.5 m given, the direction kept
    tree = decode(config, design)
    np.testing.assert_allclose(tree.origin_xyz[0], [0.3, 0.4, 0.0], atol=1e-15)
    assert size(config, design) == pytest.approx(0.5 + 0.5 + 0.1)


def test_twist_turns_the_next_axis():
    tree = decode(DesignConfig(), _design(2, [0.0, 0.0, 0.2], twist=math.pi / 2))
    q = torch.tensor([[0.0, 0.0]], dtype=torch.float64)
    frames = forward_kinematics(tree, q)
    # The second joint's z axis is the first's turned by 90° about x.
    relative = frames.rotation[0, 0].T @ frames.rotation[0, 1]
    torch.testing.assert_close(relative[:, 2], torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64))


def test_samples_stay_in_the_space():
    config = DesignConfig(dof=(2, 5))
    for design in sample(config, np.random.default_rng(0), 50):
        assert design.dof in (2, 5) and design.parameters.shape == (width(design.dof),)
        low, high = bounds(config, design.dof)
        assert np.all(design.parameters >= low) and np.all(design.parameters <= high)
    with pytest.raises(ValueError, match="expected 13 parameters"):
        decode(config, Design(2, np.zeros(12)))


def test_a_design_exports_to_pybullet_and_pinocchio_with_our_fk(tmp_path):
    import pinocchio

    config = DesignConfig(prismatic=True)
    design = sample(config, np.random.default_rng(3), 1)[0]
    tree = decode(config, design)
    path = tmp_path / "best.urdf"
    write_urdf(tree, path, 0.01)
    assert read_urdf(path).n_joints == tree.n_joints
    low, high = tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
    q = torch.as_tensor(low + (high - low) * np.random.default_rng(4).random((2, low.size)))
    ours = forward_kinematics(tree, q).position[:, -1]
    model = pinocchio.buildModelFromUrdf(str(path))
    data = model.createData()
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        ee = tree.n_nodes - 1
        for b in range(2):
            qp = pinocchio.neutral(model)
            for k, node in enumerate(tree.joint_nodes):
                qp[model.joints[model.getJointId(f"joint_{node}")].idx_q] = q[b, k]
                pybullet.resetJointState(body, int(node), float(q[b, k]), physicsClientId=client)
            pinocchio.forwardKinematics(model, data, qp)
            pinocchio.updateFramePlacements(model, data)
            frame = data.oMf[model.getFrameId(f"ee_link_{ee}", pinocchio.BODY)]
            np.testing.assert_allclose(frame.translation, ours[b], atol=1e-12)
            state = pybullet.getLinkState(body, ee, computeForwardKinematics=True)
            np.testing.assert_allclose(state[4], ours[b], atol=1e-5)  # PyBullet: float32
    finally:
        pybullet.disconnect(client)
