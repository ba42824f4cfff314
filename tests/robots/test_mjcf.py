"""MJCF import, judged against MuJoCo's own ``mj_kinematics``: every model of the offline
wheels of gymnasium, dm_control and robosuite (test data, installed ``--no-deps``), and a
synthetic model for each orientation spelling, compiler setting and joint case."""

import logging
import math
import re
import warnings
from dataclasses import replace

import mujoco
import numpy as np
import pytest
import torch

from robot_embed.config.ik import IKConfig
from robot_embed.errors import InputError
from robot_embed.kinematics import forward_kinematics, frame_poses
from robot_embed.kinematics.against_mujoco import mujoco_deviation, mujoco_frames
from robot_embed.robots import (
    joint_positions_from_qpos,
    linkages,
    parse_mjcf,
    qpos_from_joint_positions,
    read_mjcf,
    read_robot,
    robot_format,
    to_mjcf,
    to_urdf,
)
from robot_embed.robots.mjcf import (
    FREE,
    MAX_MJCF_BYTES,
    euler_from_quaternion,
    load_mujoco,
    model_tree,
    qpos_record,
    quaternion_from_euler,
)
from robot_embed.robots.real import mjcf_label, mjcf_model_files
from tests.conftest import TENDON_TERMS, branching_tree, hinge_chain

MODELS = mjcf_model_files()
SAMPLES = 64


def _random_joint_positions(tree, rng, count=SAMPLES):
    joints = tree.joint_nodes
    low = np.where(np.isfinite(tree.joint_lower[joints]), tree.joint_lower[joints], -1.0)
    high = np.where(np.isfinite(tree.joint_upper[joints]), tree.joint_upper[joints], 1.0)
    return low + (high - low) * rng.random((count, joints.size))


def _random_base(rng, count=SAMPLES):
    quaternion = rng.normal(size=(count, 4))
    return np.concatenate([rng.normal(size=(count, 3)), quaternion], 1)


def assert_matches_mujoco(model, tree, seed=0, tolerance=1e-9):
    """The tree's FK of every body and site equals MuJoCo's, at random joint positions
    mapped to qpos and (where no joint is coupled) at random qpos mapped to joint
    positions; the joint map matches MuJoCo's joints."""
    source, rng = tree.source, np.random.default_rng(seed)
    names = [
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
        for j in range(model.njnt)
    ]
    assert source.joint_names == tuple(names)
    assert source.nq == model.nq
    held = [n for nodes in source.joint_nodes for n in nodes]
    assert held == sorted(held)  # MuJoCo's joint order is the tree's pre-order
    q = _random_joint_positions(tree, rng)
    base = _random_base(rng) if source.base is not None else None
    assert mujoco_deviation(model, tree, q, base) <= tolerance
    if np.any(tree.mimic_source >= 0):
        return
    # The other way: MuJoCo's qpos (random unit quaternions for balls) into joint positions.
    qpos = qpos_from_joint_positions(tree, q, base)  # a base pose per row
    for kind, at in zip(source.joint_kinds, source.qpos_address, strict=True):
        if kind == "ball":
            turn = rng.normal(size=(len(q), 4))
            qpos[:, at : at + 4] = turn / np.linalg.norm(turn, axis=1, keepdims=True)
    back = joint_positions_from_qpos(tree, qpos)
    position, rotation = mujoco_frames(model, tree, qpos)
    base = None if base is None else torch.as_tensor(base)
    again = frame_poses(tree, torch.as_tensor(back), base)
    assert np.abs(again.position.numpy() - position).max() <= tolerance
    assert np.abs(again.rotation.numpy() - rotation).max() <= tolerance


def _expected_bodies(model, tree):
    """Bodies the robot's frames must cover: all but the world, the loose objects, the
    mocap bodies (targets the simulation moves) and, for a floating robot, what lies
    outside its subtree."""
    roots = model.body_rootid
    loose = {int(model.jnt_bodyid[j]) for j in range(model.njnt) if model.jnt_type[j] == FREE}
    loose |= set(np.flatnonzero(model.body_mocapid >= 0).tolist())
    if tree.source.base is not None:
        base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, tree.source.base)
        return {b for b in range(1, model.nbody) if roots[b] == base}
    return {b for b in range(1, model.nbody) if roots[b] not in loose}


@pytest.mark.skipif(
    not MODELS,
    reason="the MJCF test data (gymnasium, dm_control, robosuite) "
    "is not installed: `make setup` installs it",
)
def test_every_wheel_model_loads_exactly_or_is_refused_for_a_reason():
    loaded, refused = 0, {}
    for path in MODELS:
        try:
            model = load_mujoco(path)
        except InputError as error:
            refused[path] = str(error)
            continue
        movable = [j for j in range(model.njnt) if model.jnt_type[j] != FREE]
        if not movable:
            with pytest.raises(InputError, match="no joints|free joint of a loose object"):
                model_tree(model, str(path))
            refused[path] = "no joints"
            continue
        tree = model_tree(model, str(path))
        assert_matches_mujoco(model, tree)
        bodies = sum(k == "body" for k in tree.source.frame_kinds)
        assert bodies == len(_expected_bodies(model, tree)), path
        loaded += 1
    # What MuJoCo itself cannot read or compile (fragments, schemas, broken test files)
    # is refused with MuJoCo's message or the include that is missing.
    for path, why in refused.items():
        assert (
            why == "no joints"
            or "MuJoCo cannot" in why
            or "MJCF model" in why
            or ("names no file" in why)
        ), (path, why)
    assert loaded >= 60  # of 137 files in the pinned wheels: 81 robots


# ---------------------------------------------------------------------- synthetic models
def _model(body: str, head: str = "", extra: str = "") -> str:
    return f"<mujoco>{head}<worldbody>{body}</worldbody>{extra}</mujoco>"


def _check(xml: str, **kwargs):
    tree = parse_mjcf(xml, **kwargs)
    model = mujoco.MjModel.from_xml_string(xml)
    assert_matches_mujoco(model, tree)
    return tree, model


_GEOM = '<geom size="0.05"/>'
_CHAIN = (
    '<body name="a" {orient} pos="0.1 0.2 0.3"><joint name="j1" axis="0 1 0" pos="0 0 0.1"/>'
    + _GEOM
    + '<body name="b" pos="0.3 0 0" {orient}><joint name="j2" axis="1 1 0"/>'
    + _GEOM
    + '<site name="tip" pos="0.2 0 0" {orient}/></body></body>'
)


@pytest.mark.parametrize(
    "orient",
    [
        'quat="0.9 0.1 -0.3 0.2"',
        'axisangle="1 2 3 40"',
        'euler="10 -20 30"',
        'xyaxes="1 1 0 -1 1 1"',
        'zaxis="1 -1 2"',
    ],
)
@pytest.mark.parametrize("angle", ["degree", "radian"])
@pytest.mark.parametrize("eulerseq", ["xyz", "ZYX", "zxy"])
def test_every_orientation_spelling_and_angle_unit(orient, angle, eulerseq):
    if "euler=" not in orient and eulerseq != "xyz":
        return  # the sequence changes euler alone
    head = f'<compiler angle="{angle}" eulerseq="{eulerseq}"/>'
    tree, _ = _check(_model(_CHAIN.format(orient=orient), head))
    assert tree.dof_names == ("j1", "j2")


def test_defaults_childclass_and_autolimits():
    head = (
        '<compiler autolimits="true"/><default><default class="arm">'
        '<joint axis="0 0 1" range="-30 60" pos="0.05 0 0"/><geom size="0.04"/></default>'
        "</default>"
    )
    body = (
        '<body name="base" childclass="arm"><joint name="j1"/><geom/>'
        '<body name="link" pos="0.4 0 0"><joint name="j2" axis="0 1 0"/><geom/></body></body>'
    )
    tree, _ = _check(_model(body, head))
    assert tree.joint_types[tree.joint_nodes].tolist() == [1, 1]  # autolimits: limited
    assert np.allclose(tree.joint_upper[tree.joint_nodes], math.radians(60))
    assert np.allclose(tree.axis[tree.joint_nodes[0]], [0, 0, 1])


def test_include_resolves_in_the_models_folder(tmp_path):
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "arm.xml").write_text(
        "<mujoco><worldbody>" + _CHAIN.format(orient="") + "</worldbody></mujoco>"
    )
    main = tmp_path / "robot.xml"
    main.write_text('<mujoco><include file="parts/arm.xml"/></mujoco>')
    tree = read_mjcf(main)
    assert_matches_mujoco(load_mujoco(main), tree)
    assert tree.ee_links == ("tip",) or tree.ee_links == ("b",)


def test_hinge_turns_about_its_pivot_from_ref_and_slide_moves_from_ref():
    body = (
        '<body name="a" pos="0 0 0.5"><joint name="h" axis="0 0 1" pos="0.2 0 0" ref="30" '
        'range="-90 90"/>' + _GEOM + '<body name="b" pos="0.4 0 0"><joint name="s" '
        'type="slide" axis="1 0 0" ref="0.1" range="-0.2 0.3"/>' + _GEOM + "</body></body>"
    )
    tree, _ = _check(_model(body))
    # at qpos = ref the bodies are at their rest frames (qpos0)
    frames = frame_poses(tree, torch.tensor([[math.radians(30), 0.1]], dtype=torch.float64))
    b = tree.source.frame_names.index("b")
    assert np.allclose(frames.position[0, b].numpy(), [0.4, 0, 0.5])
    assert tree.joint_lower[tree.joint_nodes].tolist() == pytest.approx([-math.pi / 2, -0.2])


def test_several_joints_in_one_body_apply_in_order():
    body = (
        '<body name="hip" pos="0 0 1"><joint name="rz" axis="0 0 1" pos="0 0 0.1"/>'
        '<joint name="ry" axis="0 1 0" pos="0.05 0 0"/><joint name="sx" type="slide" axis="1 0 0"/>'
        '<joint name="rx" axis="1 0 0" pos="0 0.1 0"/>'
        + _GEOM
        + '<body name="foot" pos="0 0 -0.5">'
        + _GEOM
        + "</body></body>"
    )
    tree, _ = _check(_model(body))
    assert tree.dof_names == ("rz", "ry", "sx", "rx")
    assert tree.is_chain


def test_ball_joint_is_three_euler_nodes_with_an_exact_map_to_its_quaternion():
    body = (
        '<body name="upper" pos="0 0 1"><joint name="shoulder" type="ball" pos="0 0 0.1"/>'
        + _GEOM
        + '<body name="lower" pos="0 0 -0.3"><joint name="elbow" axis="0 1 0"/>'
        + _GEOM
        + '<site name="hand" pos="0 0 -0.3"/></body></body>'
    )
    tree, model = _check(_model(body), end_effectors=["hand"])
    assert tree.dof_names == ("shoulder:x", "shoulder:y", "shoulder:z", "elbow")
    assert model.nq == 5 and tree.source.nq == 5
    quaternion = np.random.default_rng(1).normal(size=(200, 4))
    quaternion /= np.linalg.norm(quaternion, axis=1, keepdims=True)
    quaternion *= np.sign(quaternion[:, :1])
    assert np.allclose(quaternion_from_euler(euler_from_quaternion(quaternion)), quaternion)
    locked = quaternion_from_euler(np.array([[0.3, math.pi / 2, -0.2]]))
    again = quaternion_from_euler(euler_from_quaternion(locked))
    assert np.allclose(again, locked)  # the gimbal lock maps to the same rotation
    record = qpos_record(tree, np.array([[0.1, 0.2, 0.3, 0.4]]))
    assert set(record) == {"shoulder", "elbow"} and len(record["shoulder"]) == 4


def test_free_root_is_the_floating_base_and_free_objects_are_left_out(caplog):
    body = (
        '<body name="torso" pos="0 0 1.2" euler="0 0 40"><freejoint name="root"/>'
        + _GEOM
        + '<body name="thigh" pos="0.1 0 -0.2"><joint name="hip" axis="0 1 0"/>'
        + _GEOM
        + "</body></body>"
        '<body name="box" pos="1 1 0"><freejoint/><geom size="0.1"/></body>'
    )
    with caplog.at_level(logging.WARNING, logger="robot_embed"):
        tree, model = _check(_model(body))
    assert tree.source.base == "torso" and tree.dof_names == ("hip",)
    assert any("left out 1: the loose object 'box'" in r.getMessage() for r in caplog.records)
    # relative kinematics by default: the root body is the base frame
    frames = frame_poses(tree, torch.zeros(1, 1, dtype=torch.float64))
    torso = tree.source.frame_names.index("torso")
    assert np.allclose(frames.position[0, torso].numpy(), 0.0)
    qpos = qpos_from_joint_positions(tree, np.zeros((1, 1)))
    assert np.allclose(qpos[0, :7], model.qpos0[:7])  # the base held at its rest pose


def test_linear_joint_equality_is_a_mimic_joint_and_a_connect_is_a_loop(caplog):
    body = (
        '<body name="a"><joint name="drive" axis="0 0 1" ref="10"/>'
        + _GEOM
        + '<body name="b" pos="0.3 0 0"><joint name="follow" axis="0 0 1" ref="-5"/>'
        + _GEOM
        + '<body name="c" pos="0.2 0 0"><joint name="free_j" axis="0 1 0"/>'
        + _GEOM
        + "</body></body></body>"
    )
    extra = (
        '<equality><joint name="couple" joint1="follow" joint2="drive" polycoef="0.1 -0.5 0 0 0"/>'
        '<connect name="loop" body1="a" body2="c" anchor="0 0 0"/></equality>'
    )
    with caplog.at_level(logging.WARNING, logger="robot_embed"):
        tree, model = _check(_model(body, extra=extra))
    assert tree.dof_names == ("drive", "free_j")
    follow = tree.joint_names.index("follow")
    assert tree.mimic_multiplier[follow] == -0.5
    # q_follow - ref_f = c0 + c1 (q_drive - ref_d): MuJoCo's equality residual is 0
    data = mujoco.MjData(model)
    data.qpos[:] = qpos_from_joint_positions(tree, np.array([[0.7, 0.2]]))[0]
    mujoco.mj_forward(model, data)
    joint_rows = model.eq_type[data.efc_id[: data.nefc]] == 2
    assert np.abs(data.efc_pos[: data.nefc][joint_rows]).max() < 1e-12
    assert [(lp.kind, lp.name) for lp in tree.loops] == [("connect", "loop")]
    a, c = (tree.link_names.index(n) for n in ("a", "c"))
    assert set(tree.loops[0].nodes) == {a, c} and tree.source.left_out == ()
    assert not any("left out" in r.getMessage() for r in caplog.records)


def test_an_inactive_equality_is_no_loop_and_is_named():
    from robot_embed.robots import linkages

    text = linkages.four_bar(0.1, 0.3, 0.25, 0.3).replace("<connect ", '<connect active="false" ')
    tree = parse_mjcf(text, "four_bar")
    assert not tree.loops and len(tree.source.left_out) == 1
    assert "inactive" in tree.source.left_out[0]


@pytest.mark.parametrize("on", ["body", "site"])
def test_an_equality_to_a_mocap_body_is_a_target_not_a_loop(on):
    # a weld (or site connect) to a mocap body drags the robot to a target the simulation
    # moves (robosuite's and Menagerie's teleoperation scenes); read as a loop to a fixed
    # body it froze the arm (every joint driven: "name its inputs alone with --actuated")
    mocap = '<body name="target" mocap="true" pos="0.3 0 0.2"><site name="goal"/></body>'
    body = mocap + _CHAIN.format(orient="")
    weld, connect = '<weld body1="target" body2="b"/>', '<connect site1="tip" site2="goal"/>'
    equality = weld if on == "body" else connect
    actuators = '<actuator><motor joint="j1"/><motor joint="j2"/></actuator>'
    tree, _ = _check(_model(body, extra=f"<equality>{equality}</equality>{actuators}"))
    assert not tree.loops and tree.dof_names == ("j1", "j2")
    assert "target" not in tree.source.frame_names
    (phrase,) = tree.source.left_out
    assert "mocap body 'target'" in phrase
    # a robot mounted on a mocap base is a robot still: its base is its own
    mounted = _model(f'<body name="base" mocap="true">{_CHAIN.format(orient="")}</body>')
    assert _check(mounted)[0].dof_names == ("j1", "j2")


def test_site_and_body_end_effectors_by_name():
    xml = _model(_CHAIN.format(orient='euler="10 20 30"'))
    tree = parse_mjcf(xml, end_effectors=["tip", "a"])
    assert tree.ee_links == ("a", "tip") or set(tree.ee_links) == {"a", "tip"}
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    q = np.array([[0.4, -0.8]])
    data.qpos[:] = qpos_from_joint_positions(tree, q)[0]
    mujoco.mj_kinematics(model, data)
    frames = forward_kinematics(tree, torch.as_tensor(q))
    tip = tree.end_effectors[list(tree.ee_links).index("tip")]
    assert np.allclose(frames.position[0, tip].numpy(), data.site_xpos[0], atol=1e-12)
    assert np.allclose(frames.rotation[0, tip].numpy().ravel(), data.site_xmat[0], atol=1e-12)


def test_missing_meshes_and_textures_do_not_stop_a_load(tmp_path, caplog):
    path = tmp_path / "arm.xml"
    path.write_text(
        '<mujoco><asset><mesh name="m" file="nowhere/link.stl"/>'
        '<texture name="t" type="2d" file="gone.png"/><material name="mat" texture="t"/>'
        '</asset><worldbody><body name="a"><joint name="j" axis="0 0 1"/>'
        '<geom type="mesh" mesh="m" material="mat"/><body name="b" pos="0.3 0 0">'
        '<geom size="0.02"/></body></body></worldbody></mujoco>'
    )
    with caplog.at_level(logging.WARNING, logger="robot_embed"):
        tree = read_mjcf(path)
    assert tree.dof_names == ("j",)
    assert any("2 asset file(s) absent" in r.getMessage() for r in caplog.records)


# ---------------------------------------------------------------------- bad input
def test_read_robot_picks_the_reader_by_suffix_and_content(tmp_path):
    urdf_as_xml = tmp_path / "fork.xml"
    urdf_as_xml.write_text(to_urdf(branching_tree()))
    assert robot_format(urdf_as_xml) == "urdf"
    assert read_robot(urdf_as_xml).n_joints == branching_tree().n_joints
    mjcf = tmp_path / "arm.xml"
    mjcf.write_text(
        '<?xml version="1.0"?>\n<!-- a <robot> of MuJoCo -->\n' + _model(_CHAIN.format(orient=""))
    )
    assert robot_format(mjcf) == "mjcf"
    assert read_robot(mjcf).dof_names == ("j1", "j2")
    assert robot_format(tmp_path / "x.mjcf") == "mjcf"


@pytest.mark.parametrize(
    ("xml", "message"),
    [
        ("<mujoco><worldbody><body><geom size='x'/></body></worldbody></mujoco>", "MuJoCo cannot"),
        ("<mujoco><worldbody><body><geom size='.1'/></body></worldbody></mujoco>", "no joints"),
        (
            "<mujoco><worldbody><body><freejoint/><geom size='.1'/></body></worldbody></mujoco>",
            "free joint of a loose object",
        ),
        (
            '<!DOCTYPE m [<!ENTITY e "x">]><mujoco model="&e;"/>',
            "DTDs and entities are not allowed",
        ),
        ("<robot name='r'/>", "expected a <mujoco> root"),
        ("<mujoco><worldbody>", "malformed XML"),
    ],
)
def test_bad_models_are_one_line_errors(xml, message):
    with pytest.raises(InputError, match=message) as error:
        parse_mjcf(xml)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('<body name="b" pos="0.3 0 0"', '<body name="b" pos="1e300 0 0"', "offset beyond 1000 m"),
        (
            '<joint name="j2" axis="1 1 0"/>',
            '<joint name="j2" type="slide" range="0 1e300"/>',
            "prismatic limit beyond 1000 m",
        ),
        (
            "</worldbody>",
            '</worldbody><equality><connect body1="b" anchor="2e3 0 0"/></equality>',
            "anchor beyond 1000 m",
        ),
    ],
)
def test_sizes_no_robot_has_are_refused_naming_the_file(old, new, message):
    """A 1e300 m link or stroke read as is gave a reach of 300 digits and IK residuals of inf;
    a far anchor, a meaningless mobility."""
    xml = _model(_CHAIN.format(orient="")).replace(old, new, 1)
    with pytest.raises(InputError, match=f"^far: .*{message}|^loop .*{message}") as error:
        parse_mjcf(xml, "far")
    assert "\n" not in str(error.value) and "check" in str(error.value)


def test_an_ee_that_names_no_body_or_site_lists_some():
    with pytest.raises(InputError, match=r"--ee 'hand' is no body or site.*some are: .*tip"):
        parse_mjcf(_model(_CHAIN.format(orient="")), end_effectors=["hand"])


def test_includes_that_leave_the_folder_or_loop_and_huge_files_are_refused(tmp_path):
    inner = tmp_path / "model"
    inner.mkdir()
    (tmp_path / "secret.xml").write_text("<mujoco/>")
    escape = inner / "escape.xml"
    escape.write_text('<mujoco><include file="../secret.xml"/></mujoco>')
    with pytest.raises(InputError, match="leaves the model's folder"):
        read_mjcf(escape)
    loop = inner / "loop.xml"
    loop.write_text('<mujoco><include file="other.xml"/></mujoco>')
    (inner / "other.xml").write_text('<mujoco><include file="loop.xml"/></mujoco>')
    with pytest.raises(InputError, match="includes itself"):
        read_mjcf(loop)
    huge = inner / "huge.xml"
    with huge.open("wb") as handle:
        handle.truncate(100 << 20)  # 100 MB (sparse)
    with pytest.raises(InputError, match=f"larger than {MAX_MJCF_BYTES} bytes"):
        read_mjcf(huge)


# ---------------------------------------------------------------------- export
def _export_cases():
    from robot_embed.robots import read_urdf, sample_family
    from robot_embed.robots.real import real_robot_files

    rng = np.random.default_rng(0)
    trees = [*sample_family("arm", 5, 2, rng), *sample_family("hand", 8, 1, rng), branching_tree()]
    return trees + [read_urdf(p) for p in real_robot_files(("arm", "hand"))]


def test_written_mjcf_compiles_in_mujoco_with_the_same_fk():
    rng = np.random.default_rng(2)
    for tree in _export_cases():
        xml = to_mjcf(tree)
        model = mujoco.MjModel.from_xml_string(xml)
        back = model_tree(model, tree.name)
        assert back.dof_names == tree.dof_names and back.ee_links == tree.ee_links
        q = torch.as_tensor(_random_joint_positions(tree, rng, 16))
        ours = forward_kinematics(tree, q)[tree.end_effectors.tolist()]
        # MuJoCo itself, at the same joint positions as qpos: every EE's site
        data = mujoco.MjData(model)
        for row in range(len(q)):
            data.qpos[:] = qpos_from_joint_positions(back, q[row : row + 1].numpy())[0]
            mujoco.mj_kinematics(model, data)
            sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in tree.ee_links]
            assert np.abs(data.site_xpos[sites] - ours.position[row].numpy()).max() < 1e-9
            rotation = data.site_xmat[sites].reshape(-1, 3, 3)
            assert np.abs(rotation - ours.rotation[row].numpy()).max() < 1e-9


def test_morphology_index_maps_match_mujoco():
    from robot_embed.morphology import hop_distances, morphology

    names = {
        "robosuite/robots/panda/robot",
        "dm_control/suite/humanoid_CMU",
        "dm_control/suite/quadruped",
    }
    from robot_embed.robots.real import mjcf_label

    chosen = [p for p in MODELS if mjcf_label(p) in names]
    if len(chosen) < len(names):
        pytest.skip("the MJCF test data is not installed: `make setup` installs it")
    for path in chosen:
        model = load_mujoco(path)
        tree = model_tree(model, str(path))
        graph = morphology(tree)
        maps = graph["mujoco"]
        assert list(tree.source.qpos_address) == model.jnt_qposadr.tolist()
        assert list(tree.source.dof_address) == model.jnt_dofadr.tolist()
        assert maps["nq"] == model.nq and maps["nv"] == model.nv and maps["nu"] == model.nu
        for j in range(model.njnt):
            nodes = maps["qpos_nodes"][model.jnt_qposadr[j]]
            if model.jnt_type[j] in (2, 3):  # hinge, slide: its one node has its name
                assert [tree.joint_names[n] for n in nodes] == [tree.source.joint_names[j]]
            assert maps["qvel_nodes"][model.jnt_dofadr[j]] == nodes
        for a, actuator in enumerate(maps["actuators"]):
            if model.actuator_trntype[a] == 0:
                joint = int(model.actuator_trnid[a, 0])
                assert actuator["joint"] == tree.source.joint_names[joint]
        hops = np.asarray(graph["shortest_path"])
        assert hops.shape == (tree.n_nodes, tree.n_nodes) and (hops == hops.T).all()
        assert all(hops[p, c] == 1 for p, c in graph["edges"])
        assert (hop_distances(tree)[0] == tree.depth).all()  # from the root: the depth


def test_leaving_the_geometry_out_moves_no_frame():
    """Meshes and textures are not loaded: on robots with many meshes, every body and site
    is where MuJoCo puts it when it loads them all."""
    chosen = [
        p
        for p in MODELS
        if mjcf_label(p) in ("robosuite/robots/sawyer/robot", "robosuite/robots/gr1/robot")
    ]
    if len(chosen) < 2:
        pytest.skip("the MJCF test data is not installed: `make setup` installs it")
    rng = np.random.default_rng(4)
    for path in chosen:
        full, ours = mujoco.MjModel.from_xml_path(str(path)), load_mujoco(path)
        assert full.nmesh > 10 and ours.nmesh == 0
        assert (full.nbody, full.nsite, full.njnt) == (ours.nbody, ours.nsite, ours.njnt)
        a, b = mujoco.MjData(full), mujoco.MjData(ours)
        for _ in range(8):
            a.qpos[:] = b.qpos[:] = full.qpos0 + rng.normal(size=full.nq)
            mujoco.mj_kinematics(full, a)
            mujoco.mj_kinematics(ours, b)
            assert np.abs(a.xpos - b.xpos).max() < 1e-12 and np.abs(a.xmat - b.xmat).max() < 1e-12
            assert np.abs(a.site_xpos - b.site_xpos).max() < 1e-12


def test_a_moving_floating_base_is_six_joints_exact_against_mujoco():
    chosen = [
        p
        for p in MODELS
        if mjcf_label(p) in ("dm_control/suite/humanoid_CMU", "gymnasium/envs/mujoco/ant")
    ]
    if len(chosen) < 2:
        pytest.skip("the MJCF test data is not installed: `make setup` installs it")
    for path in chosen:
        model = load_mujoco(path)
        held, moving = model_tree(model, str(path)), model_tree(model, str(path), move_base=True)
        assert moving.n_joints == held.n_joints + 6 and moving.source.base is None
        assert_matches_mujoco(model, moving)  # the base's pose is six of the joint positions
    with pytest.raises(InputError, match="--move-base moves a floating base"):
        parse_mjcf(_model(_CHAIN.format(orient="")), move_base=True)


def test_an_actuator_on_a_fixed_tendon_drives_its_joints():
    """Menagerie's 2F-85 drives its fingers through a fixed tendon over both drivers: the
    tendon's joints are the actuated ones (by rank, the crank would have been)."""
    xml = linkages.four_bar(0.06, 0.3, 0.25, 0.3).replace(
        '<motor joint="crank"/>',
        '<general tendon="drive"/></actuator>'
        '<tendon><fixed name="drive"><joint joint="rocker" coef="1"/></fixed></tendon><actuator>',
    )
    tree = parse_mjcf(xml, "four_bar", ["coupler_point"])
    assert list(np.asarray(tree.dof_names)[tree.actuated_nodes[tree.joint_nodes]]) == ["rocker"]


TENDON_COUPLINGS = hinge_chain(
    {
        "j1": 'range="-1 1" ref="0.2"',
        "j2": 'ref="-0.1" range="-2 2"',
        "j3": 'range="-2 2"',
        "j4": 'range="-2 2"',
    },
    """<tendon><fixed name="t12"><joint joint="j1" coef="0.7"/>
      <joint joint="j2" coef="-1.3"/></fixed>
    <fixed name="t3"><joint joint="j3" coef="2"/></fixed>
    <fixed name="t1"><joint joint="j1" coef="0.5"/></fixed>
    <fixed name="t4"><joint joint="j4" coef="1.5"/></fixed></tendon>
  <equality><tendon tendon1="t12" polycoef="0.05 0 0 0 0"/>
    <tendon tendon1="t3" tendon2="t1" polycoef="0.1 0.8 0.3 0 0"/>
    <tendon tendon1="t4" polycoef="0.2 0 0 0 0"/></equality>""",
)


def _equality_residuals(xml_or_model: str | mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """(B, rows) MuJoCo's ``efc_pos`` of its equality rows at each qpos."""
    model = (
        xml_or_model
        if isinstance(xml_or_model, mujoco.MjModel)
        else mujoco.MjModel.from_xml_string(xml_or_model)
    )
    data, out = mujoco.MjData(model), []
    for row in qpos:
        data.qpos[:] = row
        mujoco.mj_forward(model, data)
        equality = data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        out.append(data.efc_pos[: data.nefc][equality].copy())
    return np.stack(out)


def test_tendon_equalities_on_fixed_tendons_are_joint_couplings():
    """Fixed tendons tie joints: a two-joint tendon held at its length is a mimic joint, a
    tendon's length a quadratic of another's a polynomial coupling, a one-joint tendon held
    a fixed joint; MuJoCo's equality rows are closed at the assembled poses. They were left
    out (robosuite's Robotiq S fingers: six of them)."""
    from robot_embed.kinematics.loops import random_poses

    tree = parse_mjcf(TENDON_COUPLINGS, "tendons", ())
    assert tree.n_joints == 3 and tree.source.left_out == ()
    assert [lp.kind for lp in tree.loops] == ["joint", "joint"]
    q, _ = random_poses(tree, 16, 0)
    residual = _equality_residuals(TENDON_COUPLINGS, qpos_from_joint_positions(tree, q.numpy()))
    assert residual.shape == (16, 3) and np.abs(residual).max() < 1e-12


def test_a_coupling_by_numbers_that_are_not_finite_is_refused_in_one_line():
    hostile = TENDON_COUPLINGS.replace('polycoef="0.05 0 0 0 0"', 'polycoef="nan 0 0 0 0"')
    with pytest.raises(InputError, match="not finite"):
        parse_mjcf(hostile, "tendons", ())
    huge = TENDON_COUPLINGS.replace('coef="-1.3"', 'coef="-1e-300"').replace(
        'polycoef="0.05 0 0 0 0"', 'polycoef="1e300 0 0 0 0"'
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning on the way to the refusal
        with pytest.raises(InputError, match="not finite"):
            parse_mjcf(huge, "tendons", ())
    # on a driver that follows another joint: the message still names the file
    chained = TENDON_COUPLINGS.replace(
        "</equality>", '<joint joint1="j4" joint2="j2" polycoef="nan 1 0 0 0"/></equality>'
    ).replace('<tendon tendon1="t4" polycoef="0.2 0 0 0 0"/>', "")
    with pytest.raises(InputError, match="^tendons: equality joint"):
        parse_mjcf(chained, "tendons", ())


def test_a_closed_chain_written_as_mjcf_reads_back_the_same():
    """Every closed-chain family and a coupling with linear terms: ``to_mjcf`` writes the
    loops (site ``connect`` and ``weld``, ``equality joint`` and ``tendon``), the inputs
    (motors), the rest pose (a keyframe) and the aimed EEs (a custom text); read back, the
    loops, inputs, rest pose, aimed EEs and FK are the tree's, and MuJoCo's equality rows
    close at its assembled poses."""
    from robot_embed.config.robots import LINKAGES
    from robot_embed.kinematics.loops import random_poses, rest_positions, summary

    rng = np.random.default_rng(0)
    trees = [linkages.sample(f, rng) for f in LINKAGES] + [parse_mjcf(TENDON_TERMS, "t", ())]
    for tree in trees:
        xml = to_mjcf(tree, rest=rest_positions(tree))
        back = parse_mjcf(xml, tree.name, ())
        assert back.n_nodes == tree.n_nodes and back.ee_links == tree.ee_links
        for a, b in zip(tree.loops, back.loops, strict=True):
            assert (a.kind, a.nodes, a.terms) == (b.kind, b.nodes, b.terms)
            for key in ("xyz", "rotation", "polynomial", "weights"):
                assert np.allclose(getattr(a, key), getattr(b, key), atol=1e-12), key
        assert summary(back) == summary(tree)
        assert np.allclose(rest_positions(back), rest_positions(tree), atol=1e-12)
        q, _ = random_poses(tree, 8, 0)
        ours = forward_kinematics(tree, q)[tree.end_effectors.tolist()].position
        read = forward_kinematics(back, q)[back.end_effectors.tolist()].position
        assert float((ours - read).abs().max()) < 1e-12
        residual = _equality_residuals(xml, qpos_from_joint_positions(back, q.numpy()))
        assert np.abs(residual).max() < 1e-10
        # the custom text names the aimed EEs: the loops' anchors are auxiliary leaves
        # again, read without --ee as with it
        aimed = [tree.ee_links[k] for k in tree.aimed]
        assert [back.ee_links[k] for k in back.aimed] == aimed
        assert np.array_equal(back.auxiliary, tree.auxiliary)
        again = parse_mjcf(xml, tree.name, aimed)
        assert again.ee_links == back.ee_links
        assert np.array_equal(again.auxiliary, back.auxiliary)


def test_the_aimed_text_names_bodies_of_the_robot():
    """A file's custom text robot_embed:aimed (to_mjcf's) that names no body or site of the
    robot is refused in one line naming the text; --ee overrides it."""
    xml = hinge_chain(
        {"j": ""},
        '<custom><text name="robot_embed:aimed" data="nope"/></custom>',
        "<site name='tip'/>",
    )
    with pytest.raises(InputError, match="custom text robot_embed:aimed's EE 'nope' is no body"):
        parse_mjcf(xml, "chain", ())
    assert parse_mjcf(xml, "chain", ["tip"]).ee_links == ("tip",)


def test_written_mjcf_takes_unique_names_and_its_rest_keyframe():
    """Names MuJoCo would refuse are numbered (a link literally ``body_1`` beside freed
    nodes, an EE named like a loop site, a node named ``world``, repeated loop names); a
    closed chain read without its rest keyframe and with it are two robots (the rest pose
    is not taken from a cache of the other)."""
    from dataclasses import replace

    from robot_embed.kinematics.loops import rest_positions
    from robot_embed.robots.families import sample_family

    rng = np.random.default_rng(0)
    arm = sample_family("arm", 5, 1, rng)[0]
    bar = linkages.sample("delta", rng)

    def renamed(tree, names):
        return replace(
            tree, link_names=tuple(names.get(i, n) for i, n in enumerate(tree.link_names))
        )

    for tree in (
        renamed(arm, {1: "link_x", 2: "link_x", 3: "body_1"}),
        renamed(bar, {1: "world", int(bar.end_effectors[0]): "loop0_0"}),
        replace(bar, loops=tuple(replace(lp, name="a") for lp in bar.loops)),
    ):
        back = model_tree(mujoco.MjModel.from_xml_string(to_mjcf(tree)), tree.name)
        assert back.n_nodes == tree.n_nodes and len(back.loops) == len(tree.loops)
    tree = parse_mjcf(TENDON_TERMS, "t", ())
    bare = parse_mjcf(to_mjcf(tree), "t", ())
    kept = parse_mjcf(to_mjcf(tree, rest=rest_positions(tree)), "t", ())
    assert bare != kept and not np.allclose(rest_positions(bare), rest_positions(kept))
    assert np.allclose(rest_positions(kept), rest_positions(tree), atol=1e-12)


def test_a_tendon_held_over_several_joints_is_a_coupling_with_linear_terms():
    """A fixed tendon over three joints held at its length (dm_control's quadruped holds
    pitch + knee + ankle so), and one tendon's length a linear function of another's, each
    over two joints, are joint couplings with linear terms (both were left out): MuJoCo's
    equality rows close at the assembled poses; tendon actuators drive the joints that no
    coupling sets, so the mobility is the actuator count; the terms survive the dataset's
    JSON."""
    from robot_embed.kinematics.loops import random_poses, summary
    from robot_embed.robots.tree import loops_from_json, loops_json

    tree = parse_mjcf(TENDON_TERMS, "terms", ())
    assert tree.source.left_out == ()
    assert [len(lp.terms) for lp in tree.loops] == [1, 2]
    info = summary(tree)
    assert (info["mobility"], info["actuated"], info["passive"]) == (
        3,
        ["j1", "j2", "j3"],
        ["j4", "j5"],
    )
    assert info["loops"][1]["between"] == ["j5", "j1", "j2", "j3"]
    back = loops_from_json(loops_json(tree.loops), "terms")
    assert all(a.same(b) for a, b in zip(back, tree.loops, strict=True))
    assert not back[1].same(replace(back[1], weights=back[1].weights * 2))
    for bad in ("2.5", "Infinity", "true", '"3"'):  # a stored term that is no node index
        text = re.sub(r'"terms": \[\d+\]', f'"terms": [{bad}]', loops_json(tree.loops), count=1)
        assert bad in text
        with pytest.raises(InputError, match="malformed loops"):
            loops_from_json(text, "structures.parquet")
    q, _ = random_poses(tree, 16, 0)
    residual = _equality_residuals(TENDON_TERMS, qpos_from_joint_positions(tree, q.numpy()))
    assert residual.shape == (16, 2) and np.abs(residual).max() < 1e-12
    assert float(q[:, 1:3].std(0).min()) > 0.1  # the tendon-driven inputs move
    quadratic = TENDON_TERMS.replace('polycoef="0.1 0.8 0 0 0"', 'polycoef="0.1 0.8 0.3 0 0"')
    (left,) = parse_mjcf(quadratic, "terms", ()).source.left_out  # a polynomial of a sum
    assert left.startswith("equality tendon 'linear'")
    # j4 and j5 lead to no EE, but the couplings read them: kept, behind an aid leaf (the
    # inputs are the whole leg's, and an answer's qpos closes MuJoCo's rows)
    cut = parse_mjcf(TENDON_TERMS, "terms", ["b2"])
    assert cut.source.left_out == () and len(cut.loops) == 2
    assert summary(cut) == summary(parse_mjcf(TENDON_TERMS, "terms", ()))
    assert [cut.ee_links[k] for k in cut.aimed] == ["b2"]


def _fixed(name: str, *joints: tuple[str, float]) -> str:
    wraps = "".join(f'<joint joint="{j}" coef="{k}"/>' for j, k in joints)
    return f'<fixed name="{name}">{wraps}</fixed>'


_SUM = _fixed("s", ("j2", 0.3), ("j3", 0.4), ("j4", 0.3))
_HELD = '<tendon tendon1="s" polycoef="0.05 0 0 0 0"/>'
_MIMIC = '<joint joint1="{}" joint2="{}" polycoef="0.05 0.7 0 0 0"/>'
#: Couplings that meet mimic joints, each other or cancelling coefficients (all were left
#: out, or failed to load, in the first release of linear terms).
_COUPLED = {
    "coefficients that cancel to rounding (0.3 - 3 * 0.1)": (
        [_fixed("a", ("j2", 0.5), ("j4", 0.3)), _fixed("b", ("j4", 0.1), ("j3", 1.0))],
        ['<tendon tendon1="a" tendon2="b" polycoef="0.02 3 0 0 0"/>'],
    ),
    "a term's joint made a mimic later": ([_SUM], [_HELD, _MIMIC.format("j3", "j1")]),
    "the joint it sets a mimic, earlier": ([_SUM], [_MIMIC.format("j4", "j1"), _HELD]),
    "the joint it sets made a mimic later": ([_SUM], [_HELD, _MIMIC.format("j4", "j1")]),
    "its driver a mimic of the joint it sets": ([_SUM], [_MIMIC.format("j2", "j4"), _HELD]),
    "a polynomial driver a mimic of a term": (
        [_fixed("a", ("j3", 0.4), ("j4", 0.3)), _fixed("b", ("j1", 1.0))],
        [
            _MIMIC.format("j1", "j3"),
            '<tendon tendon1="a" tendon2="b" polycoef="0.05 0.5 0.2 0 0"/>',
        ],
    ),
    "a joint set from itself through a mimic (held there)": (
        [],
        [_MIMIC.format("j2", "j1"), '<joint joint1="j1" joint2="j2" polycoef="0.1 0.5 0 0 0"/>'],
    ),
    "a polynomial driver in tendon 1 too": (
        [_fixed("a", ("j3", 0.7), ("j2", 0.4)), _fixed("b", ("j2", -1.5))],
        ['<tendon tendon1="a" tendon2="b" polycoef="0.02 0.5 0.3 0 0"/>'],
    ),
}


@pytest.mark.parametrize("case", sorted(_COUPLED))
def test_couplings_through_mimic_joints_and_each_other_close_in_mujoco(case):
    tendons, equalities = _COUPLED[case]
    joints = {f"j{k}": f'range="-1 1" ref="{0.1 * k - 0.25}"' for k in range(1, 6)}
    rest = f"<tendon>{''.join(tendons)}</tendon><equality>{''.join(equalities)}</equality>"
    xml = hinge_chain(joints, rest, '<body name="toe" pos="0.1 0 0"/>')
    from robot_embed.kinematics.loops import random_poses

    tree = parse_mjcf(xml, "coupled", ())
    assert tree.source.left_out == ()
    rng = np.random.default_rng(0)
    q = (
        random_poses(tree, 16, 0)[0].numpy()
        if tree.loops
        else _random_joint_positions(tree, rng, 16)
    )
    residual = _equality_residuals(xml, qpos_from_joint_positions(tree, q))
    assert residual.shape[1] == len(equalities) and np.abs(residual).max() < 1e-12


def test_dm_controls_quadruped_holds_its_legs_couplings_in_ik():
    """dm_control's quadruped: four tendon couplings over three joints each, twelve
    actuators (eight on tendons) and mobility 12; IK answers for its toes close every
    coupling in MuJoCo's qpos."""
    from robot_embed.kinematics.ik import solve_robots
    from robot_embed.kinematics.loops import mobility, random_poses

    found = [p for p in MODELS if mjcf_label(p) == "dm_control/suite/quadruped"]
    if not found:
        pytest.skip("dm_control's models are not installed (make test installs them)")
    tree, model = read_mjcf(found[0]), load_mujoco(found[0])
    assert len(tree.loops) == 4 and mobility(tree) == model.nu == 12
    q, _ = random_poses(tree, 4, 1)
    ees = forward_kinematics(tree, q)[tree.end_effectors.tolist()].position
    result = solve_robots([tree] * 4, ees, None, IKConfig(restarts=4))
    assert float(result.residual.max()) < 1e-6
    qpos = qpos_from_joint_positions(tree, result.joint_positions.numpy())
    assert np.abs(_equality_residuals(model, qpos)).max() < 1e-9


def test_a_closed_chain_with_every_joint_actuated_is_refused_in_one_line():
    """Its loops have no joint to set (it was a traceback from the Newton)."""
    bar = linkages.four_bar(0.06, 0.3, 0.25, 0.3)
    every = ("crank", "coupler", "rocker")
    with pytest.raises(InputError, match="--actuated names every joint"):
        parse_mjcf(bar, "four_bar", ["coupler_point"], actuated=every)
    motors = "".join(f'<motor joint="{j}"/>' for j in every)
    with pytest.raises(InputError, match="its actuators drive every joint"):
        parse_mjcf(bar.replace('<motor joint="crank"/>', motors), "four_bar", ["coupler_point"])


def test_robosuites_robotiq_s_gripper_reads_its_tendon_couplings():
    """robosuite's three-finger Robotiq S ties each finger's joints with fixed-tendon
    equalities (six were left out): as mimic joints, MuJoCo's equality rows close."""
    found = [p for p in MODELS if p.name == "robotiq_gripper_s.xml"]
    if not found:
        pytest.skip("robosuite's models are not installed (make test installs them)")
    tree = read_mjcf(found[0])
    assert tree.n_joints == 4 and tree.source.left_out == ()
    model = mujoco.MjModel.from_xml_path(str(found[0]))
    lower, upper = tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
    q = lower + (upper - lower) * np.random.default_rng(0).random((16, tree.n_joints))
    residual = _equality_residuals(model, qpos_from_joint_positions(tree, q))
    assert residual.shape == (16, 7)  # six tendon couplings and the palm's joint one
    assert np.abs(residual).max() < 1e-12


def test_a_chain_of_equality_joints_is_mimic_joints_in_either_order():
    """``j0 = j1`` then ``j1 = j2`` (Stretch's telescope, source first) made ``j0`` a mimic
    joint and ``j1 = j2`` a closed chain's loop, since ``j1`` already had a follower; in
    the other order both were mimic joints. Either order is now a chain of two mimic
    joints of ``j2``."""
    joints = {"j2": 'range="-1 1"', "j1": 'range="-1 1"', "j0": 'range="-1 1"', "w": ""}
    first = '<joint joint1="j0" joint2="j1" polycoef="0.1 2 0 0 0"/>'
    second = '<joint joint1="j1" joint2="j2" polycoef="0 0.5 0 0 0"/>'
    trees = [
        parse_mjcf(hinge_chain(joints, f"<equality>{a}{b}</equality>"), "telescope", ())
        for a, b in ((first, second), (second, first))
    ]
    for tree in trees:
        assert not tree.loops and tree.n_joints == 2
        j0, j1, j2 = (tree.joint_names.index(n) for n in ("j0", "j1", "j2"))
        assert tree.mimic_source[j0] == tree.mimic_source[j1] == j2
        assert (tree.mimic_multiplier[j0], tree.mimic_offset[j0]) == (1.0, 0.1)  # 2 (0.5 j2) + 0.1
        assert (tree.mimic_multiplier[j1], tree.mimic_offset[j1]) == (0.5, 0.0)


def test_ee_keeps_the_side_branch_of_a_mimic_joints_driver():
    """A hip turned by a motor on a gear body beside the leg (ToddlerBot's): ``--ee foot``
    kept the driven joint and left out its driver, and the robot was refused ("not a
    movable joint on a path to an end effector"). The driver's branch is kept, ending in a
    leaf of its own, and MuJoCo's equality row closes at its poses."""
    xml = """<mujoco><compiler angle="radian"/><worldbody><body name="hip">
      <body name="gear" pos="-0.02 0 0"><joint name="drive" axis="0 0 1" range="-1.8 1.8"/>
        <geom size="0.01"/></body>
      <body name="leg" pos="0 0 -0.03"><joint name="driven" axis="0 0 -1" range="-1.5 1.5"/>
        <geom size="0.01"/><body name="shin" pos="0 0 -0.1"><joint name="knee" axis="0 1 0"
          range="-2 0"/><geom size="0.01"/><site name="foot" pos="0.03 0 -0.1"/></body></body>
      </body></worldbody>
      <equality><joint joint1="driven" joint2="drive" polycoef="0 -0.8571428571 0 0 0"/></equality>
      <actuator><motor joint="drive"/><motor joint="knee"/></actuator></mujoco>"""
    tree = parse_mjcf(xml, "gear", ["foot"])
    assert tree.ee_links == ("foot", "gear") and tree.dof_names == ("knee", "drive")
    assert tree.aimed.tolist() == [0]  # the gear's leaf is no target of `ik`
    # two drivers on one gear body: one leaf keeps both (it was a leaf each, one name twice)
    twice = xml.replace(
        '<joint name="drive" axis="0 0 1" range="-1.8 1.8"/>',
        '<joint name="drive" axis="0 0 1" range="-1.8 1.8"/><joint name="tilt" axis="1 0 0"/>',
    ).replace(
        "</equality>", '<joint joint1="knee" joint2="tilt" polycoef="0 0.5 0 0 0"/></equality>'
    )
    assert parse_mjcf(twice, "gear", ["foot"]).ee_links == ("foot", "gear")
    q = torch.tensor([[-0.4, 0.7], [-1.0, -1.2]], dtype=torch.float64)
    residual = _equality_residuals(xml, qpos_from_joint_positions(tree, q.numpy()))
    assert np.abs(residual).max() < 1e-12


def test_a_narrow_tendon_range_is_a_coupling_a_wider_one_is_named():
    """ToddlerBot's waist ties its motors to its joints by fixed tendons held within a
    range (±0.03, ±0.001), not by an equality: read as an inequality it was left out, and
    the waist's IK answers broke the ranges by up to 3 rad. A range at most
    TENDON_HOLD_WIDTH wide, and a small share of its joints' span, over joints no actuator
    pulls through it, is the coupling it stands for now, held at its middle (here off the
    rest length: MuJoCo's tendon length lies inside the range at every input); any other
    is still named among what is left out, unless an equality holds the tendon."""
    tendon = (
        '<tendon><fixed name="waist" limited="true" range="0.019 0.021">'
        '<joint joint="motor" coef="-0.2"/><joint joint="driven" coef="1"/></fixed></tendon>'
    )
    joints = {"driven": 'range="-1.5 1.5"', "motor": 'range="-4 4"'}
    xml = hinge_chain(joints, tendon)
    tree = parse_mjcf(xml, "waist", ())
    assert tree.source.left_out == () and tree.dof_names == ("motor",)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    for motor in np.linspace(-4, 4, 9):
        data.qpos[:] = qpos_from_joint_positions(tree, np.array([[motor]]))[0]
        mujoco.mj_forward(model, data)
        assert abs(data.ten_length[0] - 0.02) < 1e-12
    # a narrow range is a limit still where the joints span little more (a gripper's two
    # fingers of 0.04 m each, their opening within 0.08) or an actuator pulls the tendon
    fingers = {"a": 'range="0 0.04"', "b": 'range="0 0.04"'}
    split = '<tendon><fixed name="split" limited="true" range="0 0.08"><joint joint="a" coef="1"/>'
    split += '<joint joint="b" coef="1"/></fixed></tendon>'
    pulled = tendon + '<actuator><position tendon="waist"/></actuator>'
    for chain, rest in ((fingers, split), (joints, pulled)):
        (left,) = parse_mjcf(hinge_chain(chain, rest), "limit", ()).source.left_out
        assert left.endswith("(its range, a limit on its length, is not held)")
    wide = tendon.replace('range="0.019 0.021"', 'range="-0.2 0.2"')
    assert parse_mjcf(hinge_chain(joints, wide), "waist", ()).source.left_out == (
        "tendon 'waist' (its range, a limit on its length, is not held)",
    )
    held = wide.replace("</tendon>", '</tendon><equality><tendon tendon1="waist"/></equality>')
    assert parse_mjcf(hinge_chain(joints, held), "waist", ()).source.left_out == ()
    # one tendon a function of another sets neither length: the range still limits
    joints["third"] = 'range="-1 1"'
    related = wide.replace(
        "</tendon>",
        '<fixed name="other"><joint joint="third" coef="1"/></fixed></tendon>'
        '<equality><tendon tendon1="waist" tendon2="other" polycoef="0 0.5 0 0 0"/></equality>',
    )
    left = parse_mjcf(hinge_chain(joints, related), "waist", ()).source.left_out
    assert left == ("tendon 'waist' (its range, a limit on its length, is not held)",)


def test_a_body_connects_anchor_leaf_is_named_apart_from_the_body():
    """With ``--ee`` elsewhere, a rod's branch that only closes a loop ends in a leaf at the
    connect's anchor, a point of the rod 0.25 m from its frame. It was named as the rod
    body, which without ``--ee`` is the leaf at the rod's frame: one EE name for two
    points. The anchor's leaf is ``rod:pin`` now; a site's keeps the site's name."""
    xml = """<mujoco><compiler angle="radian"/><worldbody>
      <body name="crank"><joint name="crank" axis="0 0 1"/><geom size="0.01"/>
        <body name="coupler" pos="0.06 0 0"><joint name="coupler" axis="0 0 1"/>
          <geom size="0.01"/><site name="point" pos="0.1 0.05 0"/></body></body>
      <body name="rod" pos="0.3 0 0"><joint name="rocker" axis="0 0 1"/><geom size="0.01"/>
      </body></worldbody>
      <equality><connect name="pin" body1="coupler" body2="rod" anchor="0.25 0 0"/></equality>
      <actuator><motor joint="crank"/></actuator></mujoco>"""
    tree = parse_mjcf(xml, "four_bar", ["point"])
    assert tree.ee_links == ("point", "rod:pin")
    assert parse_mjcf(xml, "four_bar").ee_links == ("coupler", "rod")
    sited = (
        xml.replace('anchor="0.25 0 0"', "")
        .replace("body1=", "site1=")
        .replace('body2="rod"', 'site2="end"')
        .replace('site1="coupler"', 'site1="point"')
        .replace(
            '<geom size="0.01"/>\n      </body>', '<geom size="0.01"/><site name="end"/></body>'
        )
    )
    assert parse_mjcf(sited, "four_bar", ["point"]).ee_links[-1] == "end"


#: ToddlerBot's waist (Menagerie's ``toddlerbot_2xc``, its meshes and legs left out): two
#: motors on gear bodies beside the pelvis turn its roll and yaw through fixed tendons
#: held within ±0.03 and ±0.001.
TODDLERBOT_WAIST = """<mujoco><compiler angle="radian" autolimits="true"/><worldbody>
  <body name="torso" pos="0 0 0.3"><geom size="0.04"/>
    <body name="waist_gears" pos="-0.0165 0 -0.0025"><joint name="waist_yaw" range="-1.57 1.57"/>
      <geom size="0.01"/>
      <body name="pelvis" pos="0.023 0 -0.014">
        <joint name="waist_roll" axis="1 0 0" range="-0.5236 0.5236"/><geom size="0.02"/>
        <body name="drive_1" pos="-0.01275 0 -0.0196"><joint name="act_1" range="-4.68 4.68"/>
          <geom size="0.005"/></body>
        <body name="drive_2" pos="-0.03275 0 -0.0196"><joint name="act_2" range="-4.70 4.66"/>
          <geom size="0.005"/></body>
        <body name="hip" pos="-0.02275 0.018 -0.0481"><geom size="0.01"/></body>
  </body></body></body></worldbody>
  <actuator><motor joint="act_1"/><motor joint="act_2"/></actuator>
  <tendon>
    <fixed name="roll" limited="true" range="-0.03 0.03"><joint joint="act_1" coef="0.29166667"/>
      <joint joint="act_2" coef="-0.29166667"/><joint joint="waist_roll" coef="1"/></fixed>
    <fixed name="yaw" limited="true" range="-0.001 0.001"><joint joint="act_1" coef="-0.20833333"/>
      <joint joint="act_2" coef="-0.20833333"/><joint joint="waist_yaw" coef="1"/></fixed>
  </tendon></mujoco>"""


def test_toddlerbots_waist_follows_its_motors_through_its_tendons():
    """The waist's roll and yaw are set by the two motors (mobility 2, the actuator count;
    it was 2 free joints, the motors' gear bodies pruned as branches to no EE), the gear
    bodies kept by aid leaves, whichever joint the file lists first; at every input that
    assembles, MuJoCo's tendon lengths are the ranges' middles."""
    from robot_embed.kinematics.loops import assemble, summary

    tree = parse_mjcf(TODDLERBOT_WAIST, "waist", ["hip"])
    assert tree.source.left_out == ()
    closed = summary(tree)
    assert closed["mobility"] == 2 and closed["actuated"] == ["act_1", "act_2"]
    # each tendon's waist joint listed first: the coupling is solved for a motor, on a
    # gear body's branch, which is kept as the waist's is
    first = TODDLERBOT_WAIST
    for joint, tendon_range in (("waist_roll", "-0.03 0.03"), ("waist_yaw", "-0.001 0.001")):
        wrap, opening = f'<joint joint="{joint}" coef="1"/>', f'range="{tendon_range}">'
        first = first.replace(wrap, "").replace(opening, opening + wrap)
    reordered = parse_mjcf(first, "waist", ["hip"])
    assert reordered.source.left_out == () and summary(reordered)["mobility"] == 2
    # written and read back (no --ee: the custom text), the gears' aid leaves keep their
    # names, the gears' bodies theirs
    back = parse_mjcf(to_mjcf(tree), "waist", ())
    assert back.ee_links == tree.ee_links == ("hip", "drive_1", "drive_2")
    assert np.array_equal(back.auxiliary, tree.auxiliary) and summary(back) == closed
    assert [tree.ee_links[k] for k in tree.aimed] == ["hip"]
    inputs = torch.as_tensor(np.random.default_rng(0).uniform(-2, 2, (32, 2)))
    out = assemble(tree, inputs)
    assert int(out.assembled.sum()) >= 8
    model = mujoco.MjModel.from_xml_string(TODDLERBOT_WAIST)
    data = mujoco.MjData(model)
    for q in out.joint_positions[out.assembled].numpy():
        data.qpos[:] = qpos_from_joint_positions(tree, q[None])[0]
        mujoco.mj_forward(model, data)
        assert np.abs(data.ten_length).max() < 1e-9


def _arm_beside_a_four_bar(more: str) -> str:
    """MJCF of a one-joint arm (``shoulder``, site ``tip``) beside a four-bar (``crank``,
    ``coupler``, ``rocker``; the connect ``pin``), the shoulder driven; ``more``: more
    equalities or actuators."""
    return f"""<mujoco><compiler angle="radian"/><worldbody>
      <body name="arm"><joint name="shoulder" axis="0 0 1" range="-3 3"/><geom size="0.01"/>
        <body name="tip" pos="0.3 0 0"><site name="tip"/></body></body>
      <body name="crank" pos="0 0.5 0"><joint name="crank" axis="0 0 1"/><geom size="0.01"/>
        <body name="coupler" pos="0.06 0 0"><joint name="coupler" axis="0 0 1"/>
          <geom size="0.01"/></body></body>
      <body name="rod" pos="0.3 0.5 0"><joint name="rocker" axis="0 0 1"/><geom size="0.01"/>
      </body></worldbody>
      <equality><connect name="pin" body1="coupler" body2="rod" anchor="0.25 0 0"/></equality>
      <actuator><motor joint="shoulder"/></actuator>{more}</mujoco>"""


def test_a_loop_of_branches_to_no_ee_is_left_out_named():
    """With ``--ee`` on an arm beside a four-bar, the four-bar's loop sets no joint on the
    arm's path: it is left out, named (ToddlerBot's neck with ``--ee`` on its feet kept 3
    passive joints and its loops' 1e-8 floor in every IK solve: 52 s for 6 targets, 3.4 s
    now); without ``--ee`` every leaf is an EE, and the loop is kept."""
    xml = _arm_beside_a_four_bar('<actuator><motor joint="crank"/></actuator>')
    arm = parse_mjcf(xml, "beside", ["tip"])
    assert not arm.loops and arm.dof_names == ("shoulder",)
    assert arm.source.left_out == (
        "equality connect 'pin' (closes a loop that sets no joint on a path to an end effector)",
    )
    whole = parse_mjcf(xml, "beside", ())
    assert len(whole.loops) == 1 and whole.source.left_out == ()


def test_a_loop_that_a_mimic_joint_of_the_ees_path_closes_is_kept():
    """A four-bar beside an arm whose crank follows the arm's shoulder (an equality joint):
    the loop's cycle holds no joint of the tip's path, but a joint that one sets, so it
    limits the tip (it was dropped, the shoulder free); and with --ee on one finger of the
    parallel gripper the other finger's driver keeps no leaf of its own, as before the
    loops were chosen (its anchors keep its branch)."""
    follows = '<equality><joint joint1="crank" joint2="shoulder" polycoef="0 1 0 0 0"/></equality>'
    xml = _arm_beside_a_four_bar(follows)
    from robot_embed.kinematics.loops import summary

    arm = parse_mjcf(xml, "mimic", ["tip"])
    assert len(arm.loops) == 1 and arm.source.left_out == ()
    assert summary(arm)["passive"] == ["coupler", "rocker"]
    gripper = linkages.parallel_gripper(0.04, 0.03, 0.02)
    left = parse_mjcf(gripper, "gripper", ["left_tip"])
    aid = [left.ee_links[k] for k in np.flatnonzero(left.auxiliary[left.end_effectors])]
    assert aid == ["right_pad_low", "right_follower_end", "left_follower_end"]
