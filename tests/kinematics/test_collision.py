import dataclasses

import numpy as np
import pybullet
import torch

from robot_embed.kinematics import forward_kinematics
from robot_embed.kinematics.collision import (
    CollisionPairs,
    min_link_distance,
    segment_distance,
    self_collides,
)
from robot_embed.robots import reacher, read_urdf, sample_reachers, to_urdf
from tests.conftest import pybullet_data_path


def _pairs(tree):
    pairs = CollisionPairs.from_trees([tree])
    first, second = pairs.first_end - 1, pairs.second_end - 1
    return [[int(a), int(b)] for a, b, ok in zip(first, second, pairs.valid[0], strict=True) if ok]


def _collides(tree, q, radius):
    positions = forward_kinematics(tree, q).position
    return self_collides(
        positions,
        CollisionPairs.from_trees([tree]),
        torch.zeros(q.shape[0], dtype=torch.long),
        radius,
    )


def test_segment_distance_cases():
    t = lambda *v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    assert segment_distance(t(0, 0, 0), t(1, 0, 0), t(0, 1, 0), t(1, 1, 0)) == 1.0
    assert segment_distance(t(0, 0, 0), t(1, 1, 0), t(0, 1, 0), t(1, 0, 0)) < 1e-15  # crossing
    assert segment_distance(t(0, 0, 0), t(1, 0, 0), t(2, 0, 0), t(3, 0, 0)) == 1.0  # collinear
    assert torch.isclose(
        segment_distance(t(0, 0, 0), t(1, 0, 0), t(0.5, 0.3, 0), t(0.5, 2, 0)), t(0.3)
    )
    # Skew lines in 3-D: x axis and a line along y at height 0.5.
    assert torch.isclose(
        segment_distance(t(-1, 0, 0), t(1, 0, 0), t(0, -1, 0.5), t(0, 1, 0.5)), t(0.5)
    )
    # A point (zero-length segment) against a segment.
    assert torch.isclose(segment_distance(t(0, 0, 1), t(0, 0, 1), t(-1, 0, 0), t(1, 0, 0)), t(1.0))


def test_nonadjacent_pairs_of_chain_and_fork(fork):
    assert _pairs(reacher([0.1, 0.1])) == []
    assert _pairs(reacher([0.1] * 4)) == [[1, 3], [1, 4], [2, 4]]
    # fork links: 1 (0→1), 2 (1→2), 3 (2→3), 4 (1→4); 2 and 4 are siblings (adjacent).
    assert _pairs(fork) == [[1, 3], [3, 4]]


def test_links_meeting_at_coincident_joints_are_adjacent():
    """Panda's joints 5 and 6 share a point: the links on either side never collide there."""
    panda = read_urdf(pybullet_data_path() / "franka_panda/panda.urdf", ["panda_hand"])
    q = torch.zeros(1, panda.n_joints, dtype=torch.float64)
    q[0, 3] = -1.5  # a natural, bent elbow
    assert not _collides(panda, q, 0.01).item()


def test_folded_arm_collides_and_straight_does_not():
    tree = reacher([0.3, 0.3, 0.3], joint_limit=np.pi)
    q = torch.tensor([[0.0, 0.0, 0.0], [0.0, np.pi - 0.01, np.pi - 0.01]], dtype=torch.float64)
    assert _collides(tree, q, 0.01).tolist() == [False, True]
    unfiltered = _collides(tree, q, 0.0)  # radius 0: no filter, the same boolean mask
    assert unfiltered.dtype == torch.bool and unfiltered.tolist() == [False, False]


def test_capsule_distance_matches_pybullet_closest_points(tmp_path):
    rng = np.random.default_rng(0)
    radius = 0.01
    client = pybullet.connect(pybullet.DIRECT)
    compared = 0
    try:
        for i, tree in enumerate(sample_reachers(4, 4, rng)):
            path = tmp_path / f"{i}.urdf"
            path.write_text(to_urdf(tree, radius))
            body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
            pairs = _pairs(tree)
            collision = CollisionPairs.from_trees([tree])
            for _ in range(25):
                q = rng.uniform(tree.joint_lower[:4], tree.joint_upper[:4])
                for node in range(4):
                    pybullet.resetJointState(body, node, float(q[node]), physicsClientId=client)
                pos = forward_kinematics(tree, torch.tensor(q[None])).position
                ours = (
                    min_link_distance(pos, collision, torch.zeros(1, dtype=torch.long)).item()
                    - 2 * radius
                )
                theirs = min(
                    min(
                        (
                            c[8]
                            for c in pybullet.getClosestPoints(
                                body,
                                body,
                                10.0,
                                int(tree.parents[a]),
                                int(tree.parents[b]),
                                physicsClientId=client,
                            )
                        ),
                        default=np.inf,
                    )
                    for a, b in pairs
                )
                assert abs(ours - theirs) < 1e-6, (ours, theirs)
                compared += 1
    finally:
        pybullet.disconnect(client)
    assert compared == 100


def test_spatial_capsules_match_pybullet(tmp_path):
    """3-D capsules of an exported spatial arm against PyBullet's closest points."""
    from robot_embed.robots import sample_family
    from robot_embed.robots.tree import PRISMATIC

    rng = np.random.default_rng(5)
    radius = 0.02
    # A prismatic link's capsule stretches with its stroke here; a URDF's geometry cannot,
    # so only arms without one compare.
    arms = [t for t in sample_family("arm", 6, 4, rng) if PRISMATIC not in t.joint_types]
    assert len(arms) >= 2
    client = pybullet.connect(pybullet.DIRECT)
    try:
        for i, tree in enumerate(arms):
            path = tmp_path / f"{i}.urdf"
            path.write_text(to_urdf(tree, radius))
            body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
            collision = CollisionPairs.from_trees([tree])
            links = [(a, b) for a, b in _pairs(tree)]
            for _ in range(10):
                lower = tree.joint_lower[tree.joint_nodes]
                upper = tree.joint_upper[tree.joint_nodes]
                q = rng.uniform(lower, upper)
                for node, value in zip(tree.joint_nodes, q, strict=True):
                    pybullet.resetJointState(body, int(node), float(value), physicsClientId=client)
                pos = forward_kinematics(tree, torch.tensor(q[None])).position
                ours = min_link_distance(pos, collision, torch.zeros(1, dtype=torch.long)).item()
                # Capsule of link n hangs on its parent body: PyBullet link index parents[n].
                theirs = min(
                    (
                        c[8]
                        for a, b in links
                        for c in pybullet.getClosestPoints(
                            body,
                            body,
                            10.0,
                            int(tree.parents[a]),
                            int(tree.parents[b]),
                            physicsClientId=client,
                        )
                    ),
                    default=np.inf,
                )
                if np.isfinite(theirs):
                    assert abs((ours - 2 * radius) - theirs) < 1e-5, (ours, theirs)
    finally:
        pybullet.disconnect(client)


def test_a_floating_platform_is_held_by_its_loops_not_by_a_link():
    """A delta's platform is translated by three passive slides from the base: that offset
    is no link (it was a bar from the base to the platform, which 8 % of a sampled delta's random
    poses hit);
    a single slide's offset is."""
    from robot_embed.kinematics.loops import random_assembled
    from robot_embed.kinematics.table import TreeGroup
    from robot_embed.robots import linkages
    from robot_embed.robots.mjcf import parse_mjcf

    delta = parse_mjcf(linkages.delta(0.2, 0.05, 0.3, 0.8), "delta", ["ee"])
    platform = delta.link_names.index("platform")
    assert delta.link_lengths[platform] > 0 and not delta.has_link[platform]
    assert not any(platform in pair for pair in _pairs(delta))
    unnamed = dataclasses.replace(delta, actuated=None)  # a file without actuators
    assert not unnamed.has_link[platform] and unnamed.has_link.sum() == delta.has_link.sum()
    slider = parse_mjcf(
        '<mujoco><worldbody><body name="a" pos="0 0 0.3"><joint type="slide" axis="1 0 0"/>'
        '<geom size="0.01"/><body name="b" pos="0.2 0 0"/></body></worldbody></mujoco>',
        "slider",
    )
    assert slider.has_link.tolist() == [True, True]
    gantry = parse_mjcf(  # three driven axes in one body: its offset is the gantry's column
        '<mujoco><worldbody><body name="carriage" pos="0 0 0.5">'
        + "".join(
            f'<joint name="{a}" type="slide" axis="{v}"/>'
            for a, v in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1"))
        )
        + '<geom size="0.01"/><body name="tool" pos="0 0 -0.1"/></body></worldbody></mujoco>',
        "gantry",
    )
    assert gantry.has_link[0] and gantry.link_lengths[0] > 0
    group = TreeGroup.from_trees([delta])
    robot = torch.zeros(256, dtype=torch.long)
    q, _ = random_assembled(group, robot, torch.Generator().manual_seed(0))
    collides = self_collides(
        group.positions(robot, q), CollisionPairs.from_trees([delta], 0.01), robot, 0.01
    )
    assert collides.double().mean() < 0.03


def test_mujoco_collides_the_link_pairs_the_filter_checks():
    """``to_mjcf(..., self_collisions=checked_links(...))``: at random assembled poses of
    every closed-chain family, MuJoCo finds contacts exactly where the self-collision filter
    does (its default contacts collided links that always touch: a loop's joined links, a
    fixed base's children)."""
    import mujoco

    from robot_embed.kinematics.collision import checked_links
    from robot_embed.kinematics.loops import random_assembled
    from robot_embed.kinematics.table import TreeGroup
    from robot_embed.robots import linkages
    from robot_embed.robots.mjcf import node_positions, to_mjcf

    rng = np.random.default_rng(0)
    trees = [linkages.sample(family, rng) for family in linkages.RANGES]
    for tree, pairs in zip(trees, checked_links(trees, 0.01), strict=True):
        model = mujoco.MjModel.from_xml_string(to_mjcf(tree, 0.01, self_collisions=pairs))
        data = mujoco.MjData(model)
        group = TreeGroup.from_trees([tree])
        robot = torch.zeros(48, dtype=torch.long)
        q, _ = random_assembled(group, robot, torch.Generator().manual_seed(1))
        ours = self_collides(
            group.positions(robot, q), CollisionPairs.from_trees([tree], 0.01), robot, 0.01
        )
        theirs = []
        for row in node_positions(tree, q.numpy())[:, tree.movable]:
            data.qpos[:] = row
            mujoco.mj_forward(model, data)
            theirs.append(data.ncon > 0)
        assert ours.tolist() == theirs, tree.name
        default = mujoco.MjModel.from_xml_string(to_mjcf(tree, 0.01))
        assert default.npair == 0 and model.npair == len(pairs)
