"""Targets files: what `inspect --poses` writes, `ik --targets` and `design --targets` read."""

import pytest
import torch

from robot_embed.errors import InputError
from robot_embed.kinematics.targets import (
    random_targets,
    read_targets,
    target_tensors,
    write_targets,
)
from robot_embed.robots import read_urdf
from robot_embed.robots.real import pybullet_data_path


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_written_targets_read_back_in_full_precision(tmp_path, suffix):
    a1 = read_urdf(pybullet_data_path() / "a1/a1.urdf")  # four EEs
    position, rotation = random_targets(a1, 5, seed=3)
    assert position.shape == (5, 4, 3) and rotation.shape == (5, 4, 3, 3)
    path = tmp_path / f"targets{suffix}"
    write_targets(path, position, rotation)
    back_position, back_rotation = target_tensors(read_targets(path, 4))
    assert torch.equal(back_position, position)  # no digit lost in the file
    assert float((back_rotation - rotation).abs().max()) < 1e-12
    write_targets(path, position, None)
    assert target_tensors(read_targets(path, 4))[1] is None


def test_random_targets_are_poses_of_the_robot_inside_its_limits():
    kuka = read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")
    position, rotation = random_targets(kuka, 64, seed=0)
    assert torch.equal(position, random_targets(kuka, 64, seed=0)[0])
    assert not torch.equal(position, random_targets(kuka, 64, seed=1)[0])
    distance = torch.linalg.vector_norm(position[:, 0], dim=-1)  # from the base, at the origin
    assert float(distance.max()) <= 1.2611  # the sum of its offsets: no farther
    assert float(distance.std()) > 0.1  # spread over the workspace
    assert float((rotation @ rotation.transpose(-1, -2) - torch.eye(3)).abs().max()) < 1e-12


def test_write_targets_refuses_an_unknown_suffix(tmp_path):
    kuka = read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")
    with pytest.raises(InputError, match="expected a .csv or .parquet"):
        write_targets(tmp_path / "targets.txt", *random_targets(kuka, 2, seed=0))
    assert not list(tmp_path.iterdir())


def test_every_leaf_keeps_the_aimed_targets_and_puts_the_others_at_the_pose():
    import numpy as np

    from robot_embed.kinematics import forward_kinematics
    from robot_embed.kinematics.loops import rest_positions
    from robot_embed.kinematics.targets import every_leaf
    from robot_embed.robots import linkages

    gripper = linkages.sample("parallel_gripper", np.random.default_rng(0))  # aimed: 0, 1
    q = torch.as_tensor(rest_positions(gripper))[None].expand(2, -1)
    position, rotation = torch.rand(2, 2, 3, dtype=torch.float64), None
    full, none = every_leaf(gripper, position, rotation, gripper.aimed.tolist(), q)
    at_rest = forward_kinematics(gripper, q).position[:, gripper.end_effectors[2:].tolist()]
    assert none is None and torch.equal(full[:, :2], position)
    assert torch.allclose(full[:, 2:], at_rest)
