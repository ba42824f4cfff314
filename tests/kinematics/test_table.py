import numpy as np
import pytest
import torch

from robot_embed.config.ik import IKConfig
from robot_embed.errors import InputError
from robot_embed.kinematics import (
    RobotTable,
    TreeGroup,
    flat_forward_kinematics,
    forward_kinematics,
    tree_groups,
)
from robot_embed.kinematics.ik_setup import IKTargets
from robot_embed.kinematics.spatial_ik import SpatialSolver
from robot_embed.robots import read_urdf, sample_family, sample_reachers
from tests.conftest import pybullet_data_path


def _mixed(fork):
    rng = np.random.default_rng(0)
    return [
        *sample_family("arm", 5, 2, rng),
        *sample_family("hand", 3, 1, rng),
        *sample_family("legged", 4, 1, rng),
        read_urdf(pybullet_data_path() / "franka_panda/panda.urdf"),
        fork,
    ]


def test_batched_equals_one_by_one():
    trees = sample_reachers(3, 5, np.random.default_rng(1))
    group = TreeGroup.from_trees(trees)
    robot = torch.tensor([0, 3, 1, 4, 2, 0])
    q = torch.rand(6, 3, dtype=torch.float64) * 4 - 2
    batched = group.positions(robot, q)
    for row in range(6):
        single = forward_kinematics(trees[int(robot[row])], q[row : row + 1]).position[0]
        assert torch.equal(batched[row], single)


def test_flat_batch_of_mixed_robots_equals_each_robot(fork):
    rng = np.random.default_rng(0)
    trees = [
        *sample_family("arm", 5, 2, rng),
        *sample_family("hand", 3, 1, rng),
        *sample_family("legged", 4, 1, rng),
        read_urdf(pybullet_data_path() / "franka_panda/panda.urdf"),
        fork,
    ]
    table = RobotTable(trees)
    structure = torch.tensor([5, 0, 3, 1, 4, 2, 0])
    flat = table.gather(structure)
    width = max(t.n_joints for t in trees)
    q = torch.rand(len(structure), width, dtype=torch.float64)
    frames = flat_forward_kinematics(flat, flat.node_positions(q))
    for b, s in enumerate(structure.tolist()):
        tree = trees[s]
        single = forward_kinematics(tree, q[b : b + 1, : tree.n_joints])
        rows = flat.graph == b
        torch.testing.assert_close(frames.position[rows], single.position[0], atol=1e-14, rtol=0)
        torch.testing.assert_close(frames.rotation[rows], single.rotation[0], atol=1e-14, rtol=0)


def test_groups_read_from_one_table_equal_each_robot(fork):
    trees = _mixed(fork)
    groups = tree_groups(trees)
    assert sorted(i for members, _ in groups for i in members) == list(range(len(trees)))
    rng = np.random.default_rng(1)
    for members, group in groups:
        assert [t.name for t in group.trees] == [trees[i].name for i in members]
        robot = torch.arange(len(members)).repeat_interleave(3)
        q = torch.tensor(rng.uniform(-1, 1, (robot.numel(), group.n_joints)))
        frames = group.fk(robot, q)
        for row, r in enumerate(robot.tolist()):
            single = forward_kinematics(trees[members[r]], q[row : row + 1])
            torch.testing.assert_close(frames.position[row], single.position[0], atol=1e-14, rtol=0)


def test_a_group_of_two_topologies_is_refused(fork):
    table = RobotTable([fork, *sample_reachers(3, 1, np.random.default_rng(0))])
    with pytest.raises(InputError, match="one topology"):
        table.group([0, 1])


def test_every_layout_maps_joints_to_nodes_alike():
    """Dense group (B, J), flat batch and the LM solver's (J, B): one map, mimic included."""
    panda = read_urdf(pybullet_data_path() / "franka_panda/panda.urdf")
    group = TreeGroup.from_trees([panda])
    assert group.has_mimic
    robot = torch.zeros(4, dtype=torch.long)
    q = torch.rand(4, group.n_joints, dtype=torch.float64)
    dense = group.node_positions(robot, q)
    assert torch.equal(dense[:, group.mimic_nodes], dense[:, group.mimic_source[group.mimic_nodes]])
    flat = RobotTable([panda]).gather(robot)
    assert torch.equal(flat.node_positions(q).view(4, -1), dense)
    ee = group.end_effectors[:1]
    targets = IKTargets(torch.zeros(4, 1, 3, dtype=torch.float64), ee)
    solver = SpatialSolver(group, targets, IKConfig())
    assert torch.equal(solver.node_positions(solver.samples(robot, targets), q.T).T, dense)


def test_a_batch_carries_each_loops_anchors_kind_and_coupling():
    import dataclasses

    from robot_embed.kinematics.table import LOOP_KINDS, RobotTable
    from robot_embed.robots import linkages, reacher
    from robot_embed.robots.mjcf import parse_mjcf
    from robot_embed.robots.tree import Loop

    leg = parse_mjcf(linkages.biped_leg(0.5, 0.5, 0.1, 0.15), "leg", ["ee"])
    arm = reacher([0.3, 0.2])
    # a weld to the base frame and a coupling with a linear term, beside the leg's connects
    third = next(int(n) for n in leg.joint_nodes if n not in (1, 2))
    coupling = Loop("joint", (2, 1), polynomial=np.array([0.0, 2.0, 0.0, 0.0, 0.0]),
                    terms=(third,), weights=np.array([-0.5]))  # fmt: skip
    pinned = dataclasses.replace(
        leg,
        loops=(
            *leg.loops,
            Loop("weld", (-1, 3), xyz=np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]])),
            coupling,
        ),
    )
    with pytest.raises(InputError, match="distinct independent joints"):
        dataclasses.replace(leg, loops=(dataclasses.replace(coupling, terms=(1,)),))
    order = [2, 1, 0, 2]
    robots = [leg, arm, pinned]
    flat = RobotTable(robots).gather(torch.tensor(order))
    expected = [(tree_index, lp) for tree_index, r in enumerate(order) for lp in robots[r].loops]
    loops = flat.loops
    assert len(expected) == loops.kind.numel() == flat.loop_edges.shape[0]
    for row, (tree_index, lp) in enumerate(expected):
        start = int(flat.root[tree_index])
        nodes = [n if n < 0 else n + start for n in lp.nodes]
        assert loops.nodes[row].tolist() == nodes
        assert LOOP_KINDS[int(loops.kind[row])] == lp.kind
        assert np.allclose(loops.xyz[row].numpy(), lp.xyz)
        assert np.allclose(loops.rotation[row].numpy(), lp.rotation)
        assert np.allclose(loops.polynomial[row].numpy(), lp.polynomial)
        terms = [n + start for n in lp.terms]
        assert loops.terms[row].tolist() == terms + [-1] * (loops.terms.shape[1] - len(terms))
        assert loops.weights[row, : len(terms)].tolist() == lp.weights.tolist()
