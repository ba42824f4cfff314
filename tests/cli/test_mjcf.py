"""Every command that takes a robot file, on MJCF files: inspect, ik (answers as MuJoCo's
qpos), embed, generate, and their one-line refusals."""

import json
import math
import re

import mujoco
import numpy as np
import pytest
import torch

from robot_embed.data import load_dataset
from robot_embed.errors import InputError
from robot_embed.kinematics import forward_kinematics
from robot_embed.kinematics.targets import write_random_targets
from robot_embed.robots import parse_mjcf, reacher, to_urdf
from tests.cli.test_commands import assert_one_line_error, run

#: A floating torso with a ball shoulder, a hinge elbow, a tool site and a loose box the
#: tree leaves out.
ARM = """<mujoco model="ballarm">
  <compiler angle="degree"/>
  <worldbody>
    <body name="torso" pos="0 0 1" euler="0 0 30">
      <freejoint name="root"/>
      <geom size="0.1"/>
      <body name="upper" pos="0.1 0 0">
        <joint name="shoulder" type="ball" pos="0 0 0.02"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
        <body name="lower" pos="0.3 0 0">
          <joint name="elbow" axis="0 1 0" range="-120 120" ref="10"/>
          <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.03"/>
          <site name="grip_site" pos="0.25 0 0"/>
        </body>
      </body>
    </body>
    <body name="box" pos="1 0 0"><freejoint/><geom size="0.05"/></body>
  </worldbody>
</mujoco>
"""


@pytest.fixture
def arm(tmp_path):
    path = tmp_path / "arm.xml"
    path.write_text(ARM)
    return path


def test_inspect_an_mjcf_robot_says_what_it_left_out(arm):
    result = run("inspect", arm, "--ee", "grip_site")
    assert result.returncode == 0, result.stderr
    assert "shoulder:x" in result.stdout and "elbow" in result.stdout
    assert "floating ('torso'" in result.stdout
    warnings = result.stderr.strip().splitlines()
    assert len(warnings) == 1 and "left out 1: the loose object 'box'" in warnings[0]
    summary = json.loads(run("inspect", arm, "--ee", "grip_site", "--json").stdout)
    assert summary["mujoco"] == {
        "njnt": 4,
        "nq": 7 + 4 + 1 + 7,
        "floating_base": "torso",
        "left_out": ["the loose object 'box' (a free body)"],
    }
    graph = json.loads(run("inspect", arm, "--ee", "grip_site", "--graph").stdout)
    assert graph["mujoco"]["qpos_nodes"][7:12] == [[0, 1, 2]] * 4 + [[3]]


def test_ik_answers_mujocos_qpos_by_joint_name(arm, tmp_path):
    targets = tmp_path / "targets.csv"
    made = run("inspect", arm, "--ee", "grip_site", "--poses", "3", "--out", targets)
    assert made.returncode == 0, made.stderr
    result = run("ik", arm, "--ee", "grip_site", "--targets", targets, "--json")
    assert result.returncode == 0, result.stderr
    records = json.loads(result.stdout)  # one document: a list for --targets
    assert len(records) == 3 and all(r["solved"] for r in records)
    model = mujoco.MjModel.from_xml_path(str(arm))
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "grip_site")
    rows = np.loadtxt(targets, delimiter=",", skiprows=1)
    for record, row in zip(records, rows, strict=True):
        qpos = record["qpos"]
        assert list(qpos) == ["root", "shoulder", "elbow", "joint3"]
        assert len(qpos["shoulder"]) == 4 and len(qpos["root"]) == 7
        data.qpos[:] = np.concatenate([np.atleast_1d(v) for v in qpos.values()])
        mujoco.mj_kinematics(model, data)
        # the targets are in the floating base's frame; the answer holds it at its rest pose
        base, turn = data.xpos[1], data.xmat[1].reshape(3, 3)
        assert np.abs(turn.T @ (data.site_xpos[site] - base) - row[:3]).max() < 1e-6


def test_generate_embed_and_refusals_take_mjcf_files(arm, tmp_path):
    urdf = tmp_path / "reacher.urdf"
    urdf.write_text(to_urdf(reacher([0.3, 0.2])))
    out = tmp_path / "data"
    result = run(
        "generate", "--out", out, "--robot", arm, "--urdf", urdf, "--poses-per-robot", "30"
    )
    assert result.returncode == 0, result.stderr
    assert [t.n_joints for t in load_dataset(out).trees] == [4, 2]
    embedded = run("embed", arm, urdf)
    assert embedded.returncode == 0, embedded.stderr
    assert "ballarm, 4 DOF" in embedded.stdout
    assert_one_line_error(run("inspect", arm, "--ee", "hand"), "is no body or site")
    broken = tmp_path / "broken.xml"
    broken.write_text(
        "<mujoco><worldbody><body><joint/><geom size='x'/></body></worldbody></mujoco>"
    )
    assert_one_line_error(run("ik", broken, "--target", "0 0 0"), "MuJoCo cannot")
    escape = tmp_path / "inner" / "escape.xml"
    escape.parent.mkdir()
    escape.write_text('<mujoco><include file="../arm.xml"/></mujoco>')
    assert_one_line_error(run("inspect", escape), "leaves the model's folder")


def test_mujocos_warnings_leave_no_log_file_in_the_users_folder(tmp_path):
    path = tmp_path / "old.xml"
    path.write_text(
        ARM.replace('<compiler angle="degree"/>', '<compiler angle="degree" settotalmass="3"/>')
    )
    result = run("inspect", path, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.xml"]  # no MUJOCO_LOG.TXT


def test_ik_can_move_the_floating_base_too(arm, tmp_path):
    """With --move-base the targets are in the world and the answer's free joint moves:
    MuJoCo, given the answer's qpos as it is, puts the tool site on the target."""
    targets = tmp_path / "targets.csv"
    made = run("inspect", arm, "--ee", "grip_site", "--move-base", "--poses", "2", "--out", targets)
    assert made.returncode == 0, made.stderr
    result = run("ik", arm, "--ee", "grip_site", "--move-base", "--targets", targets, "--json")
    assert result.returncode == 0, result.stderr
    model = mujoco.MjModel.from_xml_path(str(arm))
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "grip_site")
    rows = np.loadtxt(targets, delimiter=",", skiprows=1)
    for record, row in zip(json.loads(result.stdout), rows, strict=True):
        data.qpos[:] = np.concatenate([np.atleast_1d(v) for v in record["qpos"].values()])
        mujoco.mj_kinematics(model, data)
        assert np.abs(data.site_xpos[site] - row[:3]).max() < 1e-6
    urdf = tmp_path / "r.urdf"
    urdf.write_text(to_urdf(reacher([0.3, 0.2])))
    assert_one_line_error(run("inspect", urdf, "--move-base"), "a URDF has none")


def test_a_closed_chain_in_inspect_and_ik(tmp_path):
    from robot_embed.robots import linkages

    leg = tmp_path / "leg.xml"
    leg.write_text(linkages.biped_leg(0.5, 0.5, 0.1, 0.15))
    shown = run("inspect", leg, "--ee", "ee")
    assert shown.returncode == 0, shown.stderr
    assert shown.stdout.startswith("biped_leg: 7 joints, 1 end effector(s), closed chain\n")
    assert "not targets): plantar_end, rod_end\n" in shown.stdout  # the loops' anchor leaves
    assert "closed chain: 2 loop(s), 6 equations of rank 4; mobility 3" in shown.stdout
    assert "actuated: hip, knee, toe_motor" in shown.stdout
    info = json.loads(run("inspect", leg, "--ee", "ee", "--json").stdout)["closed_chain"]
    assert info["passive"] == ["ankle", "toe", "plantar_top", "achilles_top"]
    targets = tmp_path / "targets.csv"
    # 8 restarts solve 98 % of such targets (one of seed 0's three needs 24): seed 1
    made = run("inspect", leg, "--ee", "ee", "--poses", "3", "--seed", "1", "--out", targets)
    assert made.returncode == 0 and "assembled poses" in made.stderr, made.stderr
    solved = run("ik", leg, "--ee", "ee", "--targets", targets, "--json", "--restarts", "8")
    assert solved.returncode == 0, solved.stderr
    records = json.loads(solved.stdout)
    assert all(r["solved"] for r in records) and len(records[0]["qpos"]) == 7
    model = mujoco.MjModel.from_xml_path(str(leg))
    data = mujoco.MjData(model)
    for record in records:  # MuJoCo's whole qpos, in its order: the loops closed there
        data.qpos[:] = record["qpos_array"]
        mujoco.mj_forward(model, data)
        equality = data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        assert equality.any() and np.abs(data.efc_pos[: data.nefc][equality]).max() < 1e-9
    chosen = run("inspect", leg, "--ee", "ee", "--actuated", "hip", "--actuated", "knee",
                 "--actuated", "toe")  # fmt: skip
    assert "passive: ankle, toe_motor, plantar_top, achilles_top" in chosen.stdout
    assert_one_line_error(run("inspect", leg, "--actuated", "shin"), "is no joint of the robot")
    locked = tmp_path / "locked.xml"
    locked.write_text(
        linkages.four_bar(0.06, 0.3, 0.25, 0.3).replace(
            "</equality>", '<weld body1="coupler" body2="rocker"/></equality>'
        )
    )
    assert_one_line_error(run("inspect", locked), "over-constrained")
    assert_one_line_error(run("ik", locked, "--target", "0 0 0"), "over-constrained")
    nan = tmp_path / "nan.xml"
    nan.write_text(
        linkages.four_bar(0.1, 0.3, 0.25, 0.3).replace(
            '<connect site1="coupler_end" site2="rocker_end"/>',
            '<connect body1="coupler" body2="rocker" anchor="nan 0 0"/>',
        )
    )
    assert_one_line_error(run("inspect", nan), "check the equality's anchor")
    # an infinite anchor: refused without numpy's warning lines; a polycoef that overflows
    # at the rest pose: one line, not a traceback from the rank's SVD
    for bad, needle in (
        ('<connect body1="left_distal" body2="right_distal" anchor="inf 0 0"/>', "anchor"),
        ('<joint joint1="left_elbow" joint2="right_crank" polycoef="0 1e308 1e308 0 0"/>',
         "not finite at the rest pose"),
    ):  # fmt: skip
        five_bar = linkages.five_bar(0.2, 0.3, 0.15)
        nan.write_text(five_bar.replace('<connect site1="right_end" site2="ee"/>', bad))
        assert_one_line_error(run("inspect", nan), needle)
    # No actuator names the inputs: the loop Jacobian's rank picks the passive joints.
    free = tmp_path / "free.xml"
    free.write_text(
        re.sub(r"<actuator>.*?</actuator>", "", linkages.four_bar(0.1, 0.3, 0.25, 0.3), flags=re.S)
    )
    shown = run("inspect", free)
    assert shown.returncode == 0, shown.stderr
    assert "actuated: crank" in shown.stdout and "passive: coupler, rocker" in shown.stdout


def test_targets_follow_the_order_of_ee(tmp_path):
    """``--ee right --ee left`` with targets in that order: they were read in the tree's
    pre-order (left first), so each arm was aimed at the other's target and `ik` failed
    (residual 0.5 m). Targets, and `inspect --poses`' columns, follow ``--ee``'s order."""
    arm = '<body name="{0}" pos="0 {1} 0"><joint name="j{0}" axis="0 0 1"/><geom size="0.02"/>'
    xml = tmp_path / "two.xml"
    xml.write_text(
        "<mujoco><worldbody>"
        + arm.format("l", 0) + '<site name="lt" pos="0.3 0 0"/></body>'
        + arm.format("r", 0.5) + '<site name="rt" pos="0.3 0 0"/></body>'
        + "</worldbody></mujoco>"
    )  # fmt: skip
    ee = ("--ee", "rt", "--ee", "lt")
    solved = run("ik", xml, *ee, "--target", "0 0.8 0", "--target", "0.3 0 0", "--json")
    assert solved.returncode == 0, solved.stderr
    assert json.loads(solved.stdout)["joint_positions"]["jr"] == pytest.approx(math.pi / 2)
    # the targets file of `inspect --poses` (tests/kinematics/test_targets.py) in --ee's order
    path = tmp_path / "poses.csv"
    robot = parse_mjcf(xml.read_text(), "two", ee[1::2])
    with pytest.raises(InputError, match="--ee tool is no end effector of .* \\(lt, rt\\)"):
        write_random_targets(robot, path, 2, 0, ("tool",))
    assert "(of rt, lt)" in write_random_targets(robot, path, 2, 0, ee[1::2])
    assert run("ik", xml, *ee, "--targets", path).returncode == 0
    assert run("ik", xml, "--ee", "lt", "--ee", "rt", "--targets", path).returncode == 1


def test_ik_solves_for_the_named_end_effectors_of_a_closed_chain(tmp_path):
    """A branch that only closes a loop ends in a leaf at its anchor: `--ee coupler_point`
    gives a four-bar two EEs, one of them aimed. `inspect --poses` writes targets for the
    aimed one; `ik` takes targets for it alone, or for both."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    from robot_embed.robots import linkages

    xml = tmp_path / "four_bar.xml"
    xml.write_text(linkages.four_bar(0.06, 0.3, 0.25, 0.3))
    named = tmp_path / "named.csv"
    made = run("inspect", xml, "--ee", "coupler_point", "--poses", "3", "--out", named)
    assert made.returncode == 0 and "mimic drivers need none" in made.stderr, made.stderr
    table = pacsv.read_csv(named)
    assert "ee0_x" in table.column_names and "ee1_x" not in table.column_names
    solved = run("ik", xml, "--ee", "coupler_point", "--targets", named, "--json")
    assert solved.returncode == 0, solved.stderr
    records = json.loads(solved.stdout)
    assert all(r["solved"] for r in records)
    # both EEs: the rocker's anchor where the answers put it (the tree's pre-order)
    tree = parse_mjcf(xml.read_text(), end_effectors=["coupler_point"])
    q = torch.tensor([list(r["joint_positions"].values()) for r in records], dtype=torch.float64)
    frames = forward_kinematics(tree, q)
    anchor = frames.position[:, tree.end_effectors[1]].numpy()
    both = tmp_path / "both.csv"
    columns = {f"ee0_{a}": table[f"ee0_{a}"] for a in "xyz"}  # positions alone
    columns.update({f"ee1_{a}": pa.array(anchor[:, i]) for i, a in enumerate("xyz")})
    pacsv.write_csv(pa.table(columns), both)
    assert run("ik", xml, "--ee", "coupler_point", "--targets", both).returncode == 0
    point = [
        str(v)
        for v in table.slice(0, 1).select(["ee0_x", "ee0_y", "ee0_z"]).to_pylist()[0].values()
    ]
    assert run("ik", xml, "--ee", "coupler_point", "--target", " ".join(point)).returncode == 0
    assert_one_line_error(
        run("ik", xml, "--ee", "coupler_point", "--target", " ".join(point), "--target", "0 0 0",
            "--target", "0 0 0"),
        "need 1 target(s), got 3 (or 2, one per leaf in the tree's order: the leaves of",
    )  # fmt: skip
    assert_one_line_error(run("ik", xml, "--targets", named), "pick the end effectors")
    # the learned IK reads every leaf's target: the anchor's is where its own answer puts it
    seeded = run("ik", xml, "--ee", "coupler_point", "--targets", named, "--init", "model")
    assert seeded.returncode == 0 and seeded.stdout.endswith("3/3 solved\n"), seeded.stderr
