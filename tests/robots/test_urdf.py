import numpy as np
import pybullet
import pytest

from robot_embed.robots import parse_urdf, reacher, read_urdf, to_urdf, write_urdf
from robot_embed.robots.urdf import MAX_URDF_BYTES

GOOD = to_urdf(reacher([0.3, 0.2]))


def test_round_trip_chain_is_exact(tmp_path):
    tree = reacher([0.123456789012345, 0.3, 0.1 + 1e-13])
    path = tmp_path / "r.urdf"
    write_urdf(tree, path, 0.01)
    back = read_urdf(path)
    assert back == tree
    assert back.link_lengths.tobytes() == tree.link_lengths.tobytes()


def test_round_trip_branching(fork):
    back = parse_urdf(to_urdf(fork))
    assert back.parents.tolist() == fork.parents.tolist()
    np.testing.assert_array_equal(back.link_angles, fork.link_angles)
    np.testing.assert_allclose(back.link_lengths, fork.link_lengths, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(back.joint_lower, fork.joint_lower)


def test_pybullet_loads_export(tmp_path, fork):
    client = pybullet.connect(pybullet.DIRECT)
    try:
        for i, tree in enumerate([reacher([0.3, 0.2, 0.1]), fork]):
            path = tmp_path / f"{i}.urdf"
            path.write_text(to_urdf(tree))
            body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
            assert pybullet.getNumJoints(body, physicsClientId=client) == tree.n_nodes
            movable = [
                j
                for j in range(tree.n_nodes)
                if pybullet.getJointInfo(body, j, physicsClientId=client)[2]
                == pybullet.JOINT_REVOLUTE
            ]
            assert movable == tree.joint_nodes.tolist()
    finally:
        pybullet.disconnect(client)


def _replace(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new, 1)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<robot><link name='a'>", "malformed XML"),
        (
            '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY x SYSTEM "file:///etc/passwd">]>'
            "<robot name='&x;'/>",
            "DTDs and entities",
        ),
        (
            '<!DOCTYPE r [<!ENTITY a "aaaa"><!ENTITY b "&a;&a;&a;&a;">]><robot name="&b;"/>',
            "DTDs and entities",
        ),
        ("<model/>", "expected a <robot>"),
        (_replace('type="revolute"', 'type="prismatic"'), "unsupported joint type 'prismatic'"),
        (
            _replace('<parent link="body_0"/>', '<parent link="ghost"/>'),
            "'ghost', which is not defined",
        ),
        (_replace('<axis xyz="0 0 1"/>', '<axis xyz="1 0 0"/>'), "about z"),
        (_replace('rpy="0.0 0.0 0.0"', 'rpy="0.3 0.0 0.0"'), "planar"),
        (_replace('xyz="0.3 0.0 0.0"', 'xyz="0.3 zero 0.0"'), "expected numbers"),
    ],
)
def test_bad_urdf_is_refused(text, message):
    with pytest.raises(ValueError, match=message):
        parse_urdf(text)


def test_closed_loop_is_refused():
    loop = GOOD.replace(
        "</robot>",
        '  <joint name="loop" type="fixed"><parent link="ee_link_2"/>'
        '<child link="body_0"/></joint>\n</robot>',
    )
    with pytest.raises(ValueError, match="closed loop"):
        parse_urdf(loop)


def test_oversized_file_is_refused(tmp_path):
    path = tmp_path / "big.urdf"
    path.write_bytes(b" " * (MAX_URDF_BYTES + 1))
    with pytest.raises(ValueError, match="larger than"):
        read_urdf(path)
