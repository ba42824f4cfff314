import math
import os
import re
import threading

import numpy as np
import pybullet
import pytest
import torch

from robot_embed.errors import InputError
from robot_embed.kinematics import forward_kinematics
from robot_embed.robots import parse_urdf, reacher, read_urdf, sample_family, to_urdf, write_urdf
from robot_embed.robots.tree import PRISMATIC
from robot_embed.robots.urdf import MAX_URDF_BYTES, matrix_to_rpy, rpy_to_matrix
from tests.conftest import ALL_REAL_ROBOTS, REAL_ROBOTS, REFUSED_ROBOTS, pybullet_data_path

GOOD = to_urdf(reacher([0.3, 0.2]))


def _replace(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new, 1)


def _robot(joints: str, links: str = "") -> str:
    """A robot of ``joints`` with every link they name (all four when there are none)."""
    names = set(re.findall(r'link="([^"]+)"', joints)) or {"base", "a", "b", "c"}
    body = "".join(f'<link name="{n}"/>' for n in sorted(names)) + links
    return f'<?xml version="1.0"?><robot name="r">{body}{joints}</robot>'


def _joint(name: str, parent: str, child: str, kind: str = "revolute", extra: str = "") -> str:
    limit = '<limit lower="-1" upper="1"/>' if kind in ("revolute", "prismatic") else ""
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f"{limit}{extra}</joint>"
    )


def test_round_trip_chain_is_exact(tmp_path):
    tree = reacher([0.123456789012345, 0.3, 0.1 + 1e-13])
    path = tmp_path / "r.urdf"
    write_urdf(tree, path, 0.01)
    back = read_urdf(path)
    assert back.parents.tolist() == tree.parents.tolist()
    assert back.origin_xyz.tobytes() == tree.origin_xyz.tobytes()
    assert np.array_equal(back.joint_lower, tree.joint_lower)


def test_round_trip_branching(fork):
    back = parse_urdf(to_urdf(fork))
    assert back.parents.tolist() == fork.parents.tolist()
    np.testing.assert_allclose(back.frame_yaw, fork.frame_yaw, atol=1e-15)
    np.testing.assert_allclose(back.link_lengths, fork.link_lengths, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(back.joint_lower, fork.joint_lower)


@pytest.mark.parametrize("path", ALL_REAL_ROBOTS)
def test_every_real_robot_loads(path):
    tree = read_urdf(pybullet_data_path() / path)
    assert tree.n_joints >= 1 and len(tree.end_effectors) >= 1
    assert np.allclose(np.linalg.norm(tree.axis[tree.movable], axis=1), 1.0)


@pytest.mark.parametrize(("path", "word"), REFUSED_ROBOTS.items())
def test_files_it_cannot_represent_are_refused(path, word):
    with pytest.raises(ValueError, match=word):
        read_urdf(pybullet_data_path() / path)


def test_real_robot_structure():
    kuka = read_urdf(pybullet_data_path() / REAL_ROBOTS["arm"][0])
    assert kuka.n_joints == 7 and kuka.is_chain and kuka.ee_links == ("lbr_iiwa_link_7",)
    panda = read_urdf(pybullet_data_path() / "franka_panda/panda.urdf")
    # The second finger mimics the first: 7 arm joints + 1 finger DOF.
    assert panda.n_joints == 8 and int((panda.mimic_source >= 0).sum()) == 1
    assert set(panda.ee_links) == {"panda_leftfinger", "panda_rightfinger", "panda_grasptarget"}
    a1 = read_urdf(pybullet_data_path() / "a1/a1.urdf")
    assert a1.n_joints == 12 and a1.joint_types[0] == 0  # a branching base is a `none` root
    # The feet, not the collision-only shoulder links fixed to each hip.
    assert a1.ee_links == ("FR_toe", "FL_toe", "RR_toe", "RL_toe")


@pytest.mark.parametrize(("shape", "is_ee"), [("", True), ("<visual/>", False)])
def test_a_leaf_beside_a_moving_branch_is_an_ee_only_when_bare(shape, is_ee):
    text = f"""<robot name="r">
      <link name="base"/><link name="a"/><link name="b"/><link name="leaf">{shape}</link>
      <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
        <axis xyz="0 0 1"/><limit lower="-1" upper="1"/></joint>
      <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
        <origin xyz="0.2 0 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1"/></joint>
      <joint name="f" type="fixed"><parent link="a"/><child link="leaf"/>
        <origin xyz="0 0.1 0"/></joint>
    </robot>"""
    tree = parse_urdf(text)
    assert ("leaf" in tree.ee_links) == is_ee and "b" in tree.ee_links


def test_end_effectors_chosen_by_name_prune_the_rest():
    panda_path = pybullet_data_path() / "franka_panda/panda.urdf"
    hand = read_urdf(panda_path, ["panda_hand"])
    assert hand.n_joints == 7 and hand.ee_links == ("panda_hand",) and hand.is_chain
    full = read_urdf(panda_path)
    q = torch.rand(4, 7, dtype=torch.float64)
    q_full = torch.cat([q, torch.zeros(4, 1, dtype=torch.float64)], 1)
    node = int(full.end_effectors[full.ee_links.index("panda_grasptarget")])
    grasp = forward_kinematics(full, q_full).position[:, node]
    hand_pose = forward_kinematics(hand, q).position[:, -1]
    # The grasp target is fixed 0.105 m from the hand (panda_grasptarget_hand).
    torch.testing.assert_close(
        torch.linalg.vector_norm(grasp - hand_pose, dim=-1),
        torch.full((4,), 0.105, dtype=torch.float64),
    )
    with pytest.raises(ValueError, match="not a link"):
        read_urdf(panda_path, ["no_such_link"])
    with pytest.raises(ValueError, match="fixed base"):
        read_urdf(panda_path, ["panda_link0"])


def test_offsets_off_the_x_axis_are_kept_exactly():
    """A joint offset along y (once re-read as a link along x) gives PyBullet's FK."""
    text = _robot(
        _joint("j0", "base", "a", "continuous", '<axis xyz="0 0 1"/>')
        + _joint("j1", "a", "b", "revolute", '<origin xyz="0 0.1 0"/><axis xyz="0 0 1"/>')
        + _joint("j2", "b", "c", "revolute", '<origin xyz="0.2 0.05 0"/><axis xyz="0 0 1"/>')
        + '<joint name="e" type="fixed"><parent link="c"/><child link="tip"/>'
        '<origin xyz="0.1 0 0"/></joint>'
    )
    tree = parse_urdf(text)
    q = torch.tensor([[0.3, -0.5, 0.7]], dtype=torch.float64)
    ee = forward_kinematics(tree, q).position[0, tree.primary_end_effector]
    client = pybullet.connect(pybullet.DIRECT)
    try:
        path = f"/tmp/offset_{os.getpid()}.urdf"
        with open(path, "w") as handle:
            handle.write(text)
        body = pybullet.loadURDF(path, useFixedBase=True, physicsClientId=client)
        for j, value in enumerate(q[0].tolist()):
            pybullet.resetJointState(body, j, value, physicsClientId=client)
        state = pybullet.getLinkState(
            body, 3, computeForwardKinematics=True, physicsClientId=client
        )
        np.testing.assert_allclose(ee.numpy(), state[4], atol=1e-6)
    finally:
        pybullet.disconnect(client)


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
        ("<robot>\x00</robot>", "NUL byte"),
        (_replace('type="revolute"', 'type="floating"'), "unsupported joint type 'floating'"),
        (_replace('type="revolute"', 'type="planar"'), "unsupported joint type 'planar'"),
        (
            _replace('<parent link="body_0"/>', '<parent link="ghost"/>'),
            "'ghost', which is not defined",
        ),
        (_replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>'), "nonzero <axis"),
        (_replace('xyz="0.3 0.0 0.0"', 'xyz="0.3 zero 0.0"'), "expected numbers"),
        (_replace('xyz="0.3 0.0 0.0"', 'xyz="0.3 0.0"'), "expected 3 numbers"),
        (_replace('xyz="0.3 0.0 0.0"', 'xyz="0.3 inf 0.0"'), "finite"),
        (_replace('xyz="0.3 0.0 0.0"', 'xyz="3e9 0.0 0.0"'), "not a robot"),
        (
            _robot(_joint("j0", "base", "a", "prismatic").replace('upper="1"', 'upper="1e300"')),
            "prismatic limit beyond 1000 m",
        ),
        (_replace('xyz="0.3 0.0 0.0"', 'xyz="$(arg x) 0 0"'), "xacro"),
        (_replace('<link name="body_1">', '<link name="body_0">'), "two <link> elements"),
        (_replace('name="joint_1"', 'name="joint_0"'), "two <joint> elements"),
        (_replace('<link name="body_1">', "<link>"), "needs a name"),
        (
            '<robot name="r"><link name="base"/><link name="a"/><joint name="f" type="fixed">'
            '<parent link="base"/><child link="a"/></joint></robot>',
            "no movable joint",
        ),
        (_robot(""), "expected one root link, found 4"),
        (
            _robot(_joint("j0", "base", "a") + _joint("j1", "b", "c") + _joint("j2", "c", "b")),
            "not connected to the base",
        ),
        (_robot(_joint("j0", "base", "a") + _joint("j1", "base", "a")), "two parent joints"),
        (
            _robot(
                _joint("j0", "base", "a")
                + _joint("j1", "a", "b", extra='<mimic joint="nope"/>')
                + _joint("j2", "b", "c")
            ),
            "follows 'nope'",
        ),
    ],
)
def test_bad_urdf_is_refused(text, message):
    with pytest.raises(ValueError, match=message):
        parse_urdf(text)


def test_fixed_joints_merge_and_tolerate_a_zero_axis():
    text = _robot(
        _joint("j0", "base", "a", extra='<origin xyz="0 0 0.1"/><axis xyz="0 -1 6e-17"/>')
        + '<joint name="f" type="fixed"><parent link="a"/><child link="b"/>'
        '<origin xyz="0.2 0 0" rpy="0 0 1.5707963267948966"/><axis xyz="0 0 0"/></joint>'
        + _joint("j1", "b", "c", "prismatic", '<origin xyz="0.1 0 0"/><axis xyz="1 0 0"/>')
    )
    tree = parse_urdf(text)
    assert tree.n_joints == 2 and tree.joint_types[1] == PRISMATIC
    np.testing.assert_allclose(np.linalg.norm(tree.axis[0]), 1.0, rtol=0, atol=1e-15)
    # The fixed joint's translation and turn are folded into j1's origin.
    np.testing.assert_allclose(tree.origin_xyz[1], [0.2, 0.1, 0.0], atol=1e-15)


def test_pybullet_no_limit_convention():
    text = _robot(
        _joint("j0", "base", "a", "prismatic").replace(
            'lower="-1" upper="1"', 'lower="1" upper="-1"'
        )
        + _joint("j1", "a", "b").replace('lower="-1" upper="1"', 'lower="1" upper="-1"')
    )
    tree = parse_urdf(text)
    assert math.isinf(tree.joint_upper[0]) and tree.joint_types[1] == 2  # continuous


def test_no_limit_reading_is_said_once_per_joint(caplog):
    swapped = 'lower="1" upper="-1"'
    text = _robot(
        _joint("slide", "base", "a", "prismatic").replace('lower="-1" upper="1"', swapped)
        + _joint("turn", "a", "b").replace('lower="-1" upper="1"', swapped)
        + _joint("kept", "b", "c")
    )
    with caplog.at_level("WARNING", logger="robot_embed"):
        parse_urdf(text, source="swapped.urdf")
        parse_urdf(text, source="swapped.urdf")  # generate reads a file more than once
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2, lines
    assert "joint 'slide'" in lines[0] and "unbounded stroke" in lines[0]
    assert "joint 'turn'" in lines[1] and "continuous" in lines[1] and "swap" in lines[1]


def test_leaf_frames_fixed_to_one_body_are_one_end_effector(caplog):
    tool = '<origin xyz="0 0 0.1" rpy="-1.5708 0 0"/>'
    text = _robot(
        _joint("j0", "base", "a")
        + _joint("j1", "a", "flange")
        + _joint("to_ee", "flange", "ee_link", "fixed", '<origin xyz="0 0 0.1"/>')
        + _joint("to_tool", "flange", "tool0", "fixed", tool)
    )
    with caplog.at_level("WARNING", logger="robot_embed"):
        tree = parse_urdf(text, source="ros_industrial.urdf")
    assert tree.ee_links == ("ee_link",)
    (line,) = [r.getMessage() for r in caplog.records]
    assert "'tool0'" in line and "--ee" in line
    assert parse_urdf(text, end_effectors=["tool0"]).ee_links == ("tool0",)
    # Leaves on different bodies stay end effectors of their own.
    forked = _robot(_joint("j0", "base", "a") + _joint("j1", "a", "b") + _joint("j2", "a", "c"))
    assert len(parse_urdf(forked).end_effectors) == 2


def test_pybullet_data_paths_resolve_and_say_where_from(tmp_path, monkeypatch, caplog):
    monkeypatch.chdir(tmp_path)
    with caplog.at_level("WARNING", logger="robot_embed"):
        tree = read_urdf("kuka_iiwa/model.urdf")
    assert tree.n_joints == 7
    assert "pybullet_data" in caplog.records[-1].getMessage()
    (tmp_path / "kuka_iiwa").mkdir()
    (tmp_path / "kuka_iiwa" / "model.urdf").write_text(GOOD)  # a file here wins
    assert read_urdf("kuka_iiwa/model.urdf").n_joints == 2
    with pytest.raises(ValueError, match="cannot read"):
        read_urdf("no_such_dir/robot.urdf")


def test_oversized_file_is_refused(tmp_path):
    path = tmp_path / "big.urdf"
    path.write_bytes(b" " * (MAX_URDF_BYTES + 1))
    with pytest.raises(ValueError, match="larger than"):
        read_urdf(path)


def test_devices_and_pipes_are_read_to_the_cap_only(tmp_path):
    with pytest.raises(ValueError, match="larger than"):
        read_urdf("/dev/zero")
    fifo = tmp_path / "pipe.urdf"
    os.mkfifo(fifo)

    def feed() -> None:
        with open(fifo, "wb") as handle:
            try:
                while True:
                    handle.write(b"x" * 65536)
            except BrokenPipeError:
                pass

    writer = threading.Thread(target=feed, daemon=True)
    writer.start()
    with pytest.raises(ValueError, match="larger than"):
        read_urdf(fifo)
    with pytest.raises(ValueError, match="directory"):
        read_urdf(tmp_path)


def test_rpy_round_trip():
    rng = np.random.default_rng(0)
    for roll, pitch, yaw in rng.uniform(-1.5, 1.5, size=(50, 3)):
        back = matrix_to_rpy(rpy_to_matrix(roll, pitch, yaw))
        np.testing.assert_allclose(
            rpy_to_matrix(*back), rpy_to_matrix(roll, pitch, yaw), atol=1e-14
        )


@pytest.mark.parametrize("family", ["arm", "hand", "legged"])
def test_export_of_spatial_trees_loads_with_the_same_fk(tmp_path, family):
    """An exported spatial tree gives our FK in PyBullet (single precision) and Pinocchio."""
    import pinocchio

    tree = sample_family(family, 3, 1, np.random.default_rng(1))[0]
    path = tmp_path / "robot.urdf"
    write_urdf(tree, path, 0.01)
    back = read_urdf(path)
    np.testing.assert_allclose(back.origin_xyz, tree.origin_xyz, atol=1e-15)
    np.testing.assert_allclose(back.origin_rotation, tree.origin_rotation, atol=1e-15)
    q = torch.rand(3, tree.n_joints, dtype=torch.float64) * 0.5
    ours = forward_kinematics(tree, q)
    model = pinocchio.buildModelFromUrdf(str(path))
    data = model.createData()
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        for b in range(3):
            qp = pinocchio.neutral(model)
            for k, node in enumerate(tree.joint_nodes):
                joint = model.joints[model.getJointId(f"joint_{node}")]
                if joint.nq == 2:  # continuous joints are (cos, sin) in Pinocchio
                    qp[joint.idx_q : joint.idx_q + 2] = [np.cos(q[b, k]), np.sin(q[b, k])]
                else:
                    qp[joint.idx_q] = q[b, k]
                pybullet.resetJointState(body, int(node), float(q[b, k]), physicsClientId=client)
            pinocchio.forwardKinematics(model, data, qp)
            pinocchio.updateFramePlacements(model, data)
            for node in range(tree.n_nodes):
                link = f"ee_link_{node}" if tree.is_end_effector[node] else f"body_{node}"
                frame = data.oMf[model.getFrameId(link, pinocchio.BODY)]
                np.testing.assert_allclose(frame.translation, ours.position[b, node], atol=1e-12)
                np.testing.assert_allclose(frame.rotation, ours.rotation[b, node], atol=1e-12)
                state = pybullet.getLinkState(
                    body, node, computeForwardKinematics=True, physicsClientId=client
                )
                np.testing.assert_allclose(state[4], ours.position[b, node], atol=1e-6)
    finally:
        pybullet.disconnect(client)


def test_reacher_export_is_byte_identical_to_the_planar_pipelines():
    """The planar datasets' URDF files keep the bytes they had before trees were spatial
    (sha256 of this export, as written by robot-embed 0.1.0's planar exporter)."""
    import hashlib

    text = to_urdf(reacher([0.3, 0.2, 0.25]))
    digest = hashlib.sha256(text.encode()).hexdigest()
    assert digest == "0e57a3ecbe57d0aca3d62a3f305f3007547678cf9d444162b38e99a6cf768baf"


def test_portable_urdf_loads_without_errors_in_urdfdom_and_mujoco(tmp_path, fork):
    """urdfdom (Pinocchio) prints "Could not parse collision element" for PyBullet's
    <capsule>; the portable spelling (cylinder and end spheres) it reads, as MuJoCo's URDF
    compiler does, with the same kinematics."""
    import subprocess
    import sys

    import mujoco

    path = tmp_path / "fork.urdf"
    path.write_text(to_urdf(fork, 0.02, portable=True))
    script = (
        "import sys, pinocchio as pin; m = pin.buildModelFromUrdf(sys.argv[1]); "
        "g = pin.buildGeomFromUrdf(m, sys.argv[1], pin.GeometryType.COLLISION); print(g.ngeoms)"
    )
    result = subprocess.run(
        [sys.executable, "-c", script, str(path)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0 and "Error" not in result.stderr, result.stderr
    links = np.flatnonzero(fork.link_lengths)
    starts = len(set(fork.parents[links].tolist()))  # one sphere where a body's links start
    assert int(result.stdout) == 2 * links.size + starts  # a cylinder and end sphere a link
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.njnt == fork.n_joints
    capsule = to_urdf(fork, 0.02)
    assert "<capsule" in capsule and "<capsule" not in path.read_text()


def test_an_ee_that_is_no_link_names_links_it_could_be():
    with pytest.raises(
        InputError,
        match=r"'hand' is not a link of the robot \(links a joint moves include: .*link_2",
    ):
        parse_urdf(GOOD, end_effectors=["hand"])


def test_a_missing_file_named_like_a_shipped_robot_says_where_it_is(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="pybullet_data has franka_panda/panda.urdf"):
        read_urdf("panda.urdf")
    with pytest.raises(InputError, match="cannot read the URDF"):
        read_urdf("no_robot_of_this_name.urdf")


def test_a_mimic_joint_whose_driver_is_on_a_side_branch_keeps_it_with_ee():
    """A joint that follows a motor on a body beside the chain (a gear drive): picking the
    chain's tip with ``--ee`` kept the joint and left out its driver, and the tree refused
    a mimic joint without one. The driver's branch is kept, ending in a leaf of its own."""
    text = _robot(
        _joint("drive", "base", "gear")
        + _joint("driven", "base", "a", extra='<mimic joint="drive" multiplier="-0.5"/>')
        + _joint("j1", "a", "tip", extra='<origin xyz="0.3 0 0"/>')
        + '<joint name="t" type="fixed"><parent link="tip"/><child link="tool"/>'
        '<origin xyz="0.1 0 0"/></joint>'
    )
    tree = parse_urdf(text, end_effectors=["tool"])
    assert tree.ee_links == ("tool", "gear") and tree.n_joints == 2
    assert tree.aimed.tolist() == [0] and tree.auxiliary.tolist()[-1]  # the gear's leaf
    driven = tree.joint_names.index("driven")
    assert tree.joint_names[tree.mimic_source[driven]] == "drive"
