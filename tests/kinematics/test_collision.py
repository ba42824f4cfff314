import numpy as np
import pybullet
import torch

from robot_embed.kinematics import forward_kinematics, min_link_distance, self_collides
from robot_embed.kinematics.collision import nonadjacent_link_pairs, segment_distance
from robot_embed.robots import reacher, sample_reachers, to_urdf


def test_segment_distance_cases():
    t = lambda *v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    assert segment_distance(t(0, 0), t(1, 0), t(0, 1), t(1, 1)) == 1.0
    assert segment_distance(t(0, 0), t(1, 1), t(0, 1), t(1, 0)) == 0.0  # crossing
    assert segment_distance(t(0, 0), t(1, 0), t(2, 0), t(3, 0)) == 1.0  # collinear
    assert torch.isclose(segment_distance(t(0, 0), t(1, 0), t(0.5, 0.3), t(0.5, 2)), t(0.3))


def test_nonadjacent_pairs_of_chain_and_fork(fork):
    assert nonadjacent_link_pairs(reacher([0.1, 0.1]).parents).shape == (0, 2)
    assert nonadjacent_link_pairs(reacher([0.1] * 4).parents).tolist() == [[1, 3], [1, 4], [2, 4]]
    # fork links: 1 (0→1), 2 (1→2), 3 (2→3), 4 (1→4); 2 and 4 are siblings (adjacent).
    assert nonadjacent_link_pairs(fork.parents).tolist() == [[1, 3], [3, 4]]


def test_folded_arm_collides_and_straight_does_not():
    tree = reacher([0.3, 0.3, 0.3], joint_limit=np.pi)
    q = torch.tensor([[0.0, 0.0, 0.0], [0.0, np.pi - 0.01, np.pi - 0.01]], dtype=torch.float64)
    collide = self_collides(forward_kinematics(tree, q), tree.parents, radius=0.01)
    assert collide.tolist() == [False, True]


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
            pairs = nonadjacent_link_pairs(tree.parents)
            for _ in range(25):
                q = rng.uniform(tree.joint_lower[:4], tree.joint_upper[:4])
                for node in range(4):
                    pybullet.resetJointState(body, node, float(q[node]), physicsClientId=client)
                pos = forward_kinematics(tree, torch.tensor(q[None]))
                ours = min_link_distance(pos, tree.parents).item() - 2 * radius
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
