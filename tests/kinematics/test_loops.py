"""Closed chains: exact assembly against closed forms and MuJoCo, IK with the loops
closed, and the refusals."""

import math
import re

import mujoco
import numpy as np
import pytest
import torch

from robot_embed.config.ik import IKConfig
from robot_embed.errors import InputError
from robot_embed.kinematics.ik import solve_robots
from robot_embed.kinematics.loops import (
    PATH_STEPS,
    assemble,
    assemble_rows,
    check_loops,
    loop_residual,
    mobility,
    passive,
    random_poses,
    residual_rows,
    rest_positions,
    summary,
    sweep,
)
from robot_embed.kinematics.table import forward_kinematics, frame_poses
from robot_embed.kinematics.targets import random_targets
from robot_embed.robots import linkages
from robot_embed.robots.mjcf import parse_mjcf, qpos_from_joint_positions, to_mjcf
from tests.conftest import TENDON_TERMS

FOUR_BAR = (0.06, 0.3, 0.25, 0.3)  # crank, coupler, rocker, ground


@pytest.fixture(scope="module")
def families():
    """One robot of each family (its MJCF text and tree)."""
    rng = np.random.default_rng(7)
    out = {}
    for family, (build, ranges) in linkages.RANGES.items():
        values = {k: float(rng.uniform(*r)) for k, r in ranges.items()}
        xml = build(**values)
        out[family] = (xml, parse_mjcf(xml, family, linkages._EES[family]), values)
    return out


def _equality_rows(data):
    """MuJoCo's constraint residual ``efc_pos`` of its equality rows (not contacts or
    limits)."""
    equality = data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert equality.any()
    return data.efc_pos[: data.nefc][equality]


def _closes_in_mujoco(xml, tree, joint_positions):
    """Every equality row of MuJoCo's model of ``xml`` is closed at the joint positions."""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    for row in qpos_from_joint_positions(tree, joint_positions.numpy()):
        data.qpos[:] = row
        mujoco.mj_forward(model, data)
        assert np.abs(_equality_rows(data)).max() < 1e-10


def _inputs(tree, count, spread, seed=0):
    """Actuated inputs near the rest pose."""
    rest = torch.as_tensor(rest_positions(tree))[~torch.as_tensor(passive(tree))]
    generator = torch.Generator().manual_seed(seed)
    noise = torch.randn(count, rest.numel(), generator=generator, dtype=torch.float64)
    return rest + spread * noise


def test_four_bar_follows_freudenstein_over_a_full_crank_turn():
    a, b, c, d = FOUR_BAR
    rest = math.pi / 2
    tree = parse_mjcf(linkages.four_bar(a, b, c, d, rest_angle=rest), "four_bar")
    turn = torch.linspace(0, 2 * math.pi, 721, dtype=torch.float64)[:, None]
    out = sweep(tree, turn)
    assert bool(out.assembled.all()) and float(out.residual.max()) <= 1e-10
    assert int(out.iterations[1:].max()) <= 8  # warm starts from the sample before
    theta2 = rest + turn[:, 0].numpy()
    # the rocker's absolute angle from FK, against Freudenstein's closed form (K1 cos θ4 −
    # K2 cos θ2 + K3 = cos(θ2 − θ4)) on the branch the linkage was built on
    frames = frame_poses(tree, out.joint_positions)
    end = frames.position[:, tree.source.frame_names.index("rocker_end")].numpy()
    theta4 = np.arctan2(end[:, 1], end[:, 0] - d)
    k1, k2, k3 = d / a, d / c, (a * a - b * b + c * c + d * d) / (2 * a * c)
    freudenstein = k1 * np.cos(theta4) - k2 * np.cos(theta2) + k3 - np.cos(theta2 - theta4)
    assert np.abs(freudenstein).max() < 1e-9
    big_a = np.cos(theta2) - k1 - k2 * np.cos(theta2) + k3
    big_b = -2 * np.sin(theta2)
    big_c = k1 - (k2 + 1) * np.cos(theta2) + k3
    branches = [
        2 * np.arctan((-big_b + s * np.sqrt(big_b**2 - 4 * big_a * big_c)) / (2 * big_a))
        for s in (-1, 1)
    ]
    errors = [np.abs(np.angle(np.exp(1j * (theta4 - br)))).max() for br in branches]
    assert min(errors) < 1e-9  # one branch all the way round: no flip


@pytest.mark.parametrize("family", ["four_bar", "biped_leg"])
def test_poses_without_a_start_stay_on_the_rest_poses_branch(families, family):
    """Each input reached from the rest pose: the pose a fine sweep from the rest pose's
    inputs to it ends at (Newton from the rest pose alone lands on the other branch for a
    sixth to a quarter of such inputs)."""
    _, tree, _ = families[family]
    actuated = ~torch.as_tensor(passive(tree))
    rest = torch.as_tensor(rest_positions(tree))[actuated]
    lower = torch.as_tensor(tree.joint_lower[tree.joint_nodes])[actuated].clamp(min=-math.pi)
    upper = torch.as_tensor(tree.joint_upper[tree.joint_nodes])[actuated].clamp(max=math.pi)
    u = torch.rand(6, rest.numel(), generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    inputs = lower + (upper - lower) * u
    out = assemble(tree, inputs)
    path = torch.linspace(0, 1, 49, dtype=torch.float64)[:, None]
    for row, q in zip(inputs, out.joint_positions, strict=True):
        swept = sweep(tree, rest + (row - rest) * path)
        if bool(swept.assembled.all()):
            assert torch.allclose(q, swept.joint_positions[-1], atol=1e-6)
    turn = torch.linspace(-math.pi, math.pi, 181, dtype=torch.float64)[:, None]
    if family == "four_bar":  # every crank angle of a full turn: the sweep's branch
        swept = sweep(tree, turn).joint_positions
        assert torch.allclose(assemble(tree, turn).joint_positions, swept, atol=1e-6)


def test_five_bar_meets_the_circle_intersection():
    proximal, distal, ground = 0.2, 0.3, 0.15
    tree = parse_mjcf(linkages.five_bar(proximal, distal, ground), "five_bar", ["ee"])
    inputs = _inputs(tree, 64, 0.15)
    out = assemble(tree, inputs)
    assert bool(out.assembled.all()) and float(out.residual.max()) <= 1e-10
    ee = forward_kinematics(tree, out.joint_positions).position[:, tree.end_effectors[0], :2]
    # the cranks are drawn at 2 rad and π - 2 rad: the inputs turn them from there
    turn_left, turn_right = 2.0 + inputs[:, 0].numpy(), math.pi - 2.0 + inputs[:, 1].numpy()
    left = proximal * np.stack([np.cos(turn_left), np.sin(turn_left)], 1)
    right = np.array([ground, 0.0]) + proximal * np.stack(
        [np.cos(turn_right), np.sin(turn_right)], 1
    )
    for e, p, q in zip(ee.numpy(), left, right, strict=True):
        expected = linkages._circle_meet(p, distal, q, distal, 1.0)
        assert np.abs(e - expected).max() < 1e-9


def test_delta_meets_its_closed_form_forward_kinematics():
    rb, rp, upper, lower = 0.2, 0.05, 0.3, 0.8
    tree = parse_mjcf(linkages.delta(rb, rp, upper, lower), "delta", ["ee"])
    inputs = _inputs(tree, 64, 0.3)
    out = assemble(tree, inputs)
    assert bool(out.assembled.all()) and float(out.residual.max()) <= 1e-10
    platform = out.joint_positions[:, :3].numpy()  # the platform's three slides
    height = math.sqrt(lower**2 - (rb + upper - rp) ** 2)
    for k in range(8):  # trilateration of the three spheres, the lower intersection
        centres = []
        for i in range(3):
            phi = 2 * math.pi * i / 3
            u = np.array([math.cos(phi), math.sin(phi), 0.0])
            t = float(inputs[k, i])
            elbow = (rb + upper * math.cos(t)) * u + np.array([0, 0, -upper * math.sin(t)])
            centres.append(elbow - rp * u)
        p1, p2, p3 = centres
        ex = (p2 - p1) / np.linalg.norm(p2 - p1)
        i_ = ex @ (p3 - p1)
        ey = (p3 - p1 - i_ * ex) / np.linalg.norm(p3 - p1 - i_ * ex)
        ez = np.cross(ex, ey)
        d, j = np.linalg.norm(p2 - p1), ey @ (p3 - p1)
        x = d / 2
        y = (i_**2 + j**2) / (2 * j) - i_ * x / j
        z = math.sqrt(lower**2 - x * x - y * y)
        solutions = [p1 + x * ex + y * ey + s * z * ez for s in (1, -1)]
        expected = min(solutions, key=lambda s: s[2])
        assert np.abs(platform[k] + [0, 0, -height] - expected).max() < 1e-9


def test_stewart_platform_meets_its_closed_form_inverse_kinematics(families):
    xml, tree, _ = families["stewart"]
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    dof = list(tree.dof_names)
    platform = [dof.index(f"platform_{n}") for n in ("x", "y", "z", "roll", "pitch", "yaw")]
    for _ in range(4):  # a platform pose, its legs' lengths by the closed form, back again
        pose = np.concatenate([rng.uniform(-0.03, 0.03, 3), rng.uniform(-0.08, 0.08, 3)])
        data.qpos[:] = 0
        data.qpos[[model.joint(f"platform_{n}").qposadr[0] for n in ("x", "y", "z")]] = pose[:3]
        for n, angle in zip(("roll", "pitch", "yaw"), pose[3:], strict=True):
            data.qpos[model.joint(f"platform_{n}").qposadr[0]] = angle
        mujoco.mj_kinematics(model, data)
        strokes = []
        for k in range(6):
            top = data.site(f"platform_{k}").xpos
            base = model.body(f"leg_{k}").pos
            rest_length = model.site(f"leg_end_{k}").pos[2]
            strokes.append(np.linalg.norm(top - base) - rest_length)
        out = assemble(tree, torch.as_tensor([strokes]))
        assert bool(out.assembled.all()) and float(out.residual.max()) <= 1e-10
        assert np.abs(out.joint_positions[0, platform].numpy() - pose).max() < 1e-8


@pytest.mark.parametrize("family", sorted(linkages.RANGES))
def test_every_family_closes_in_mujoco_and_its_mobility_is_its_actuators(families, family):
    xml, tree, _ = families[family]
    assert mobility(tree) == len(tree.source.actuator_names)
    assert passive(tree).sum() == tree.n_joints - mobility(tree)
    out = assemble(tree, _inputs(tree, 16, 0.02))
    assert bool(out.assembled.all()) and float(out.residual.max()) <= 1e-10
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    qpos = qpos_from_joint_positions(tree, out.joint_positions.numpy())
    ours = frame_poses(tree, out.joint_positions)
    names = tree.source.frame_names
    for k, row in enumerate(qpos):
        data.qpos[:] = row
        mujoco.mj_forward(model, data)
        assert np.abs(_equality_rows(data)).max() < 1e-10
        for f, (name, kind) in enumerate(zip(names, tree.source.frame_kinds, strict=True)):
            pos = data.site(name).xpos if kind == "site" else data.body(name).xpos
            assert np.abs(ours.position[k, f].numpy() - pos).max() < 1e-10


def _chain7(extra: str) -> str:
    bodies, close = "", ""
    axes = ["0 0 1", "0 1 0", "1 0 0", "0 1 0", "0 0 1", "0 1 0", "1 0 0"]
    for k, axis in enumerate(axes):
        pos = f"{0.1 if k else 0} {0.02 * k} 0.05"
        bodies += f'<body name="l{k}" pos="{pos}" euler="0.3 0.2 {0.1 * k}">'
        bodies += f'<joint name="j{k}" axis="{axis}"/>'
        bodies += '<geom type="sphere" size="0.01"/>'
        close += "</body>"
    return (
        f"<mujoco><worldbody>{bodies}<site name='tip' pos='0.05 0 0'/>{close}</worldbody>"
        f"<equality>{extra}</equality><actuator><motor joint='j0'/></actuator></mujoco>"
    )


def test_weld_and_polynomial_coupling_close_in_mujoco():
    # a 7-joint arm welded to the world at its rest pose: one input left; and a joint
    # of a five-bar coupled to a crank by a quadratic
    xml = _chain7('<weld body1="l6" relpose="0 0 0 0 0 0 0"/>')
    tree = parse_mjcf(xml, "welded")
    assert [lp.kind for lp in tree.loops] == ["weld"] and mobility(tree) == 1
    out = assemble(tree, torch.tensor([[0.01], [0.02], [0.04]], dtype=torch.float64))
    assert bool(out.assembled.all())
    _closes_in_mujoco(xml, tree, out.joint_positions)
    _closes_written_back(tree, out.joint_positions)
    coupled = linkages.five_bar(0.2, 0.3, 0.15).replace(
        "</equality>",
        '<joint joint1="right_crank" joint2="left_crank" polycoef="0.1 0.5 0.3 0 0"/></equality>',
    )
    tree = parse_mjcf(coupled, "coupled", ["ee"])
    assert sorted(lp.kind for lp in tree.loops) == ["connect", "joint"]
    tree = parse_mjcf(coupled, "coupled", ["ee"], actuated=["left_crank"])
    assert mobility(tree) == 1
    out = assemble(tree, torch.tensor([[2.0], [2.1], [1.9]], dtype=torch.float64))
    assert bool(out.assembled.all())
    _closes_in_mujoco(coupled, tree, out.joint_positions)
    _closes_written_back(tree, out.joint_positions)


def _closes_written_back(tree, joint_positions):
    """``to_mjcf`` writes ``tree``'s loops (a weld to the world, a quadratic coupling):
    read back, the same chain, closed in MuJoCo at the same joint positions."""
    xml = to_mjcf(tree, rest=rest_positions(tree))
    back = parse_mjcf(xml, tree.name, tree.ee_links)
    assert [lp.kind for lp in back.loops] == [lp.kind for lp in tree.loops]
    assert mobility(back) == mobility(tree) and torch.equal(
        torch.as_tensor(passive(back)), torch.as_tensor(passive(tree))
    )
    _closes_in_mujoco(xml, back, joint_positions)


def test_ik_keeps_the_loops_closed_and_its_qpos_closes_them_in_mujoco(families):
    xml, tree, _ = families["biped_leg"]
    position, _ = random_targets(tree, 6, seed=0)
    result = solve_robots([tree] * 6, position[:, :1], None, IKConfig(restarts=8))
    assert bool((result.residual <= 1e-6).all())
    assert float(loop_residual(tree, result.joint_positions).max()) <= 1e-10
    ee = forward_kinematics(tree, result.joint_positions).position[:, tree.end_effectors[0]]
    assert float((ee - position[:, 0]).norm(dim=-1).max()) <= 1e-6
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    for record in result.qpos([tree] * 6):
        assert set(record) == set(tree.source.joint_names)  # actuated and passive alike
        for name, value in record.items():
            data.joint(name).qpos[:] = value
        mujoco.mj_forward(model, data)
        assert np.abs(_equality_rows(data)).max() < 1e-9


def test_an_input_that_cannot_assemble_is_reported_not_nan():
    tree = parse_mjcf(linkages.five_bar(0.2, 0.21, 0.15), "five_bar", ["ee"])
    # the cranks turned to point apart (drawn at 2 rad and π - 2 rad): elbows 0.55 m
    # apart, distal links of 0.21 m
    far = torch.tensor([[math.pi - 2.0, -(math.pi - 2.0)]], dtype=torch.float64)
    out = assemble(tree, far)
    assert not bool(out.assembled[0]) and float(out.residual[0]) > 1e-3
    assert bool(torch.isfinite(out.joint_positions).all())


def test_summary_names_loops_and_joints(families):
    _, tree, _ = families["delta"]
    info = summary(tree)
    assert info["mobility"] == 3 and info["rank"] == 9 and info["equations"] == 9
    assert info["actuated"] == ["motor_0", "motor_1", "motor_2"]
    assert info["loops"][0]["between"] == ["rod_0", "platform"]


def _four_bar_with(extra: str, rocker: float = 0.25) -> str:
    a, b, _, d = FOUR_BAR
    return linkages.four_bar(a, b, rocker, d).replace("</equality>", extra + "</equality>")


def test_bad_closed_chains_are_refused_in_one_line():
    with pytest.raises(InputError, match="over-constrained"):
        check_loops(parse_mjcf(_four_bar_with('<weld body1="coupler" body2="rocker"/>'), "x"))
    with pytest.raises(InputError, match="repeated .*; fix that element"):  # MuJoCo's own
        parse_mjcf(_four_bar_with('<connect body1="coupler" body2="coupler" anchor="0 0 0"/>'), "x")
    rigid = _four_bar_with('<connect body1="coupler" body2="cap" anchor="0 0 0"/>').replace(
        '<site name="coupler_end"',
        '<body name="cap"><geom type="sphere" size="0.01"/></body><site name="coupler_end"',
    )
    with pytest.raises(InputError, match="one rigid body"):
        parse_mjcf(rigid, "x")
    with pytest.raises(InputError, match="coupler_end|unknown|body"):
        parse_mjcf(_four_bar_with('<connect body1="nothing" body2="rocker" anchor="0 0 0"/>'), "x")
    # a rocker far too long to meet the coupler anywhere: the loop closes at no input
    xml = re.sub(
        r'name="rocker_end" pos="[^"]*"',
        'name="rocker_end" pos="5 0 0"',
        linkages.four_bar(*FOUR_BAR),
    )
    with pytest.raises(InputError, match="close at no input"):
        check_loops(parse_mjcf(xml, "x"))


def _assert_jacobian_is_derivative(tree) -> None:
    """The loop Jacobian of ``tree`` equals central differences of its residual rows."""
    from robot_embed.kinematics.loops import _setup, _solver, loop_jacobian

    q = torch.as_tensor(rest_positions(tree))[None] + 0.1 * torch.randn(
        2, tree.n_joints, generator=torch.Generator().manual_seed(3), dtype=torch.float64
    )
    solver = _solver(tree)
    constants, loops, multiplier, offset = _setup(solver, torch.zeros(2, dtype=torch.long))

    def rows(x: torch.Tensor) -> torch.Tensor:  # (B, J) → (B, C)
        return solver.residual(constants, loops, x.T.contiguous(), multiplier, offset)[0].T

    step = 1e-6
    eye = torch.eye(tree.n_joints, dtype=torch.float64) * step
    numeric = torch.stack([(rows(q + e) - rows(q - e)) / (2 * step) for e in eye], -1)
    assert np.allclose(loop_jacobian(tree, q.numpy()), numeric.numpy(), atol=1e-7)


@pytest.mark.parametrize("family", sorted(linkages.RANGES))
def test_the_loop_jacobian_is_the_residuals_derivative(families, family):
    """Every family's loop Jacobian (connect, weld and coupling rows, mimic joints folded
    into their sources) equals central differences of its residual rows."""
    _assert_jacobian_is_derivative(families[family][1])


@pytest.mark.parametrize(
    ("axis", "coordinate"), [("0 0 -1", True), ("0 0.6 0.8", False)], ids=["flipped", "tilted"]
)
def test_the_jacobian_reads_any_joint_axis(families, axis, coordinate):
    """A joint axis -e_k (the world axis read as a frame's column, its sign on the pair) and
    one that is no coordinate axis (the general product) give the residual's derivative;
    the frames of nodes that no loop reads (the EE and rod-end sites) are not composed."""
    from robot_embed.kinematics.loops import _solver

    xml = families["delta"][0].replace('name="elbow_1_b" type="hinge" axis="0 0 1"',
                                       f'name="elbow_1_b" type="hinge" axis="{axis}"')  # fmt: skip
    assert axis in xml
    tree = parse_mjcf(xml, "delta", linkages._EES["delta"])
    solver = _solver(tree)
    assert (solver.plan(solver.passive).column is not None) == coordinate
    assert solver._order.numel() == tree.n_nodes - 4  # ee and three rod ends left out
    _assert_jacobian_is_derivative(tree)


def test_the_jacobian_of_a_couplings_linear_terms_is_the_residuals_derivative():
    """Couplings over several joints (fixed tendons held: dm_control's quadruped)."""
    tree = parse_mjcf(TENDON_TERMS, "terms", ())
    assert sum(len(lp.terms) for lp in tree.loops) == 3
    _assert_jacobian_is_derivative(tree)


def test_rows_of_an_answer_are_assembled_from_their_own_inputs():
    """The passive joints of a closed chain's (learned) answer are assembled exactly from
    the given ones (the actuated held), two four-bars of one group in one solve; a tree's
    answer is left as it is."""
    from robot_embed.robots import reacher

    bars = [
        parse_mjcf(linkages.four_bar(*lengths), f"four_bar_{k}", ["coupler_point"])
        for k, lengths in enumerate([(0.06, 0.3, 0.25, 0.3), (0.08, 0.35, 0.3, 0.32)])
    ]
    trees = [bars[0], reacher([0.3, 0.2]), bars[1]]
    structure = torch.tensor([0, 1, 2, 1, 0, 2])  # the robots interleaved
    q = torch.zeros(6, bars[0].n_joints)  # float32, as a model answers
    split = torch.as_tensor(passive(bars[0]))
    true = {}
    for robot in (0, 2):
        rows = torch.nonzero(structure == robot)[:, 0]
        true[robot] = random_poses(trees[robot], rows.numel(), seed=robot)[0]
        q[rows] = true[robot].float()
        q[rows[:, None], torch.nonzero(split)[:, 0]] += 0.05  # loops that do not close
        assert float(loop_residual(trees[robot], q[rows].double()).max()) > 1e-3
    q[structure == 1, :2] = torch.tensor([[0.3, -0.2], [1.0, 0.5]])
    residual = residual_rows(trees, structure, q)  # each row's own, a tree's 0
    for robot in (0, 1, 2):
        rows = torch.nonzero(structure == robot)[:, 0]
        expected = loop_residual(trees[robot], q[rows, : trees[robot].n_joints].double())
        assert torch.allclose(residual[rows], expected, rtol=1e-12, atol=0)
    out = assemble_rows(trees, structure, q)
    closed = out.joint_positions
    assert out.assembled.all() and float(out.residual[structure == 1].abs().max()) == 0
    assert closed.dtype == q.dtype
    for robot in (0, 2):
        rows = torch.nonzero(structure == robot)[:, 0]
        assert float(loop_residual(trees[robot], closed[rows].double()).max()) < 1e-6
        assert torch.equal(closed[rows][:, ~split], q[rows][:, ~split])  # the answer's inputs
        assert torch.allclose(closed[rows].double(), true[robot], atol=1e-6)  # nearest branch
    assert torch.equal(closed[structure == 1], q[structure == 1])


def test_a_batch_going_on_with_its_unfinished_samples_gives_the_same_bits(families, monkeypatch):
    """Once most samples have closed, the Newton goes on with the rest alone: every pose,
    residual and iteration count as the whole batch gives them."""
    from robot_embed.kinematics import loops

    _, tree, _ = families["five_bar"]
    inputs = _inputs(tree, 600, 2.5)  # far from the rest pose: some take many iterations
    calls = []
    written = loops._written
    monkeypatch.setattr(loops, "_written", lambda *a: calls.append(1) or written(*a))
    whole_start = torch.as_tensor(rest_positions(tree))
    compacted = assemble(tree, inputs, whole_start)
    assert calls  # it went on with a part of the batch
    monkeypatch.setattr(loops, "_COMPACT", 10**9)
    whole = assemble(tree, inputs, whole_start)
    for field in ("joint_positions", "residual", "assembled", "iterations"):
        assert torch.equal(getattr(compacted, field), getattr(whole, field))


def _four_bar_out_of_limits(keyframe: str = "") -> str:
    """The test four-bar with its crank's range 0.6..1.2 rad: ``qpos0`` (crank 0, where
    MuJoCo closes the loop) lies outside it, as Menagerie's Cassie's feet do."""
    crank = '<joint name="crank" type="hinge" axis="0 0 1"'
    xml = linkages.four_bar(*FOUR_BAR).replace(f"{crank}/>", f'{crank} range="0.6 1.2"/>')
    return xml.replace("</mujoco>", f"{keyframe}</mujoco>")


@pytest.mark.parametrize("with_key", [False, True])
def test_a_rest_pose_outside_the_limits_is_assembled_inside_them(with_key):
    free = parse_mjcf(_four_bar_out_of_limits(), "four_bar", ("coupler_point",))
    key = ""
    if with_key:  # a keyframe a little off the loop: the rest pose is its assembled pose
        q = rest_positions(free).copy()
        q[1:] += 0.01
        key = f'<keyframe><key name="home" qpos="{q[0]} {q[1]} {q[2]}"/></keyframe>'
    tree = parse_mjcf(_four_bar_out_of_limits(key), "four_bar", ("coupler_point",))
    rest = rest_positions(tree)
    lower, upper = tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
    assert float(loop_residual(tree, torch.as_tensor(rest)[None])[0]) <= 1e-9
    assert np.all(rest >= lower) and np.all(rest <= upper)
    # on the branch that the crank's turn from qpos0 (crank 0) follows
    turn = torch.linspace(0.0, float(rest[0]), 64, dtype=torch.float64)[:, None]
    start = torch.zeros(3, dtype=torch.float64)
    along = sweep(parse_mjcf(linkages.four_bar(*FOUR_BAR), "f", ("coupler_point",)), turn, start)
    assert torch.allclose(along.joint_positions[-1], torch.as_tensor(rest), atol=1e-6)
    check_loops(tree)  # refused before: its loops closed at no input tried


def test_an_underactuated_chain_moves_its_free_joints_too():
    """A five-bar with one motor (Cassie's class: more joints no actuator drives than loop
    equations): the loops set two of the three, the third is a free input that IK moves
    too, so it reaches assembled targets."""
    xml = linkages.five_bar(0.2, 0.25, 0.15).replace('    <motor joint="right_crank"/>\n', "")
    tree = parse_mjcf(xml, "five_bar", ["ee"])
    split = passive(tree)
    assert int(split.sum()) == 2 and not split[0]  # the left crank stays an input
    cc = summary(tree)
    assert cc["actuated"] == ["left_crank"] and len(cc["free"]) == 1 and cc["mobility"] == 2
    position, _ = random_targets(tree, 6, seed=0)
    result = solve_robots([tree] * 6, position[:, :1], None, IKConfig(restarts=8))
    assert bool((result.residual <= 1e-6).all())
    assert float(loop_residual(tree, result.joint_positions).max()) <= 1e-10
    _closes_in_mujoco(xml, tree, result.joint_positions)


#: A parallelogram closed twice (ToddlerBot's neck class: three parallel cranks), its third
#: crank's site 1e-8 m long, as a file's numbers rounded to eight digits leave one.
_TWICE_CLOSED = """<mujoco><compiler angle="radian"/><default><geom type="capsule" size="0.004"/>
  </default><worldbody>
  <body name="a"><joint name="a" axis="0 1 0" range="-1 1"/><geom fromto="0 0 0 0 0 0.05"/>
    <body name="coupler" pos="0 0 0.05"><joint name="c" axis="0 1 0"/>
      <geom fromto="0 0 0 0.1 0 0"/><site name="cb" pos="0.1 0 0"/><site name="cm" pos="0.05 0 0"/>
      <site name="tool" pos="0.05 0 0.02"/></body></body>
  <body name="b" pos="0.1 0 0"><joint name="b" axis="0 1 0"/><geom fromto="0 0 0 0 0 0.05"/>
    <site name="bt" pos="0 0 0.05"/></body>
  <body name="m" pos="0.05 0 0"><joint name="m" axis="0 1 0"/><geom fromto="0 0 0 0 0 0.05"/>
    <site name="mt" pos="0 0 0.05000001"/></body>
  </worldbody><equality><connect site1="bt" site2="cb"/><connect site1="mt" site2="cm"/>
  </equality><actuator><motor joint="a"/></actuator></mujoco>"""


def test_a_loop_closed_twice_by_rounded_numbers_assembles_to_its_floor():
    """No pose closes both connects better than 8e-9 m, and the loop Jacobian there has a
    singular value of that order where exact numbers give 0: the chain was refused ("its
    loops close at no input tried"), and its rank said it could not move. Loops close
    within a micron now, the rank ignores such a singular value, and the Newton stops at
    the floor instead of creeping to its last iteration."""
    tree = parse_mjcf(_TWICE_CLOSED, "twice", ["tool"])
    cc = summary(tree)
    assert (cc["rank"], cc["mobility"], cc["actuated"], cc["free"]) == (3, 1, ["a"], [])
    turn = torch.linspace(-0.8, 0.8, 33, dtype=torch.float64)[:, None]
    out = assemble(tree, turn)
    assert bool(out.assembled.all()) and 1e-9 < float(out.residual.max()) < 1e-7
    assert int(out.iterations.max()) <= 4 * PATH_STEPS  # a few a step (it took every one)
    coupler = forward_kinematics(tree, out.joint_positions).position[:, tree.end_effectors[0]]
    expected = torch.cat([0.05 * turn.sin() + 0.05, 0 * turn, 0.05 * turn.cos() + 0.02], 1)
    torch.testing.assert_close(coupler, expected, atol=1e-7, rtol=0)  # the tool translates
    position, _ = random_targets(tree, 4, seed=0)
    result = solve_robots([tree] * 4, position[:, :1], None, IKConfig(restarts=8))
    assert bool((result.residual <= 1e-6).all())
    assert float(loop_residual(tree, result.joint_positions).max()) < 1e-7


def test_a_step_that_overshoots_near_a_toggle_is_damped_not_the_end():
    """A four-bar 1e-6 rad short of its toggle, warm-started: its first undamped step from
    within the tolerance overshoots. The stop at a loop's floor ended the sample there, at
    2e-7 m; a step whose linear model foresees a gain is damped and tried again."""
    a, b, c, d = 0.3, 0.15, 0.2, 0.3
    tree = parse_mjcf(linkages.four_bar(a, b, c, d, rest_angle=0.8), "fb", ("coupler_point",))
    crank = math.acos((a * a + d * d - (b + c) ** 2) / (2 * a * d)) - 0.8 - 1e-6
    start = torch.tensor([[0.0, -1.235646758875029, 0.9129961351247309]], dtype=torch.float64)
    out = assemble(tree, torch.tensor([[crank]], dtype=torch.float64), start=start)
    assert bool(out.assembled[0]) and float(out.residual[0]) < 1e-12


#: A leg whose heel a ball-jointed rod holds (Cassie's class): one motor, and more joints
#: that no actuator drives than the loop sets, so the knee and the rod's spin are free.
_ROD_LEG = """<mujoco><compiler angle="radian" autolimits="true"/>
  <default><geom type="capsule" size="0.005"/></default><worldbody>
  <body name="rod" pos="0 0.05 0"><joint name="rod" type="ball"/>
    <geom fromto="0 0 0 0.35 0 0"/><site name="rod_end" pos="0.35 0 0"/></body>
  <body name="thigh"><joint name="hip" axis="0 1 0" range="-0.5 0.5"/><geom fromto="0 0 0 0.2 0 0"/>
    <body name="shin" pos="0.2 0 0"><joint name="knee" axis="0 1 0" range="-1 1"/>
      <geom fromto="0 0 0 0.1 0 0"/>
      <body name="heel" pos="0.1 0 0"><joint name="heel" axis="0 1 0" range="-1 1"/>
        <geom fromto="0 0 0 0.05 0.05 0"/><site name="heel_end" pos="0.05 0.05 0"/>
        <site name="toe" pos="0.1 0 0"/></body></body></body>
  </worldbody><equality><connect site1="rod_end" site2="heel_end"/></equality>
  <actuator><motor joint="hip"/></actuator></mujoco>"""


def test_free_inputs_rest_in_random_poses_and_ik_starts():
    """Free inputs drawn at random (the knee anywhere, the rod spun) almost never let the
    loop close: random poses were refused ("fewer than 1 in 100 random inputs assemble"),
    as Menagerie's Cassie's were, and IK's random starts, each assembled from itself,
    rarely closed (Cassie's IK solved none of its own targets). Random poses hold the free
    inputs at rest now, and half of IK's candidate starts are such poses."""
    from robot_embed.kinematics.ik_setup import IKTargets
    from robot_embed.kinematics.loops import ClosedChainSolver, free_joints
    from robot_embed.kinematics.table import TreeGroup

    tree = parse_mjcf(_ROD_LEG, "rod_leg", ["toe"])
    free = free_joints(tree)
    assert summary(tree)["free"] == list(np.asarray(tree.dof_names)[free]) == ["knee", "rod:x"]
    rest = torch.as_tensor(rest_positions(tree))
    q, _ = random_poses(tree, 3, seed=1)
    assert torch.equal(q[:, free], rest[free].expand(3, -1))
    ee = torch.as_tensor(tree.end_effectors)
    targets = IKTargets(forward_kinematics(tree, q).position[:, ee], ee)
    solver = ClosedChainSolver(TreeGroup.from_trees([tree]), targets, IKConfig())
    robot = torch.zeros(3, dtype=torch.long)
    starts = solver.random_start(solver.samples(robot, targets), robot, torch.Generator())
    assert float(loop_residual(tree, starts.T).max()) <= 1e-9


#: A crank, coupler and rocker in one line at qpos0, the rocker's end pinned: to the world
#: where it is (a body connect: closed at qpos0, and singular there, the links in line), or
#: to a site of the world it reaches only in another pose (a site connect).
_PINNED = """<mujoco><compiler angle="radian"/><default><geom type="capsule" size="0.005"/>
  </default><worldbody><site name="pin" pos="0.3 0 0"/>
  <body name="crank"><joint name="crank" axis="0 0 1"/><geom fromto="0 0 0 0.06 0 0"/>
    <body name="coupler" pos="0.06 0 0" euler="0 0 1.3"><joint name="coupler" axis="0 0 1"/>
      <geom fromto="0 0 0 0.3 0 0"/>
      <body name="rocker" pos="0.3 0 0"><joint name="rocker" axis="0 0 1"/>
        <geom fromto="0 0 0 0.25 0 0"/><site name="end" pos="0.25 0 0"/></body></body></body>
  </worldbody><equality>PIN</equality><actuator><motor joint="crank"/></actuator></mujoco>"""


@pytest.mark.parametrize(
    "pin", ['<connect body1="rocker" anchor="0.25 0 0"/>', '<connect site1="end" site2="pin"/>']
)
def test_a_rest_pose_that_is_singular_or_open_at_qpos0(pin):
    """At a singular rest pose (links in line) the rank undercounts the loop's equations:
    the coupler was taken for a free input, mobility 2. Sites that meet away from qpos0
    leave qpos0 open: the chain was refused (its loops closed at no input tried)."""
    tree = parse_mjcf(_PINNED.replace("PIN", pin), "pinned", ["end"])
    check_loops(tree)
    assert mobility(tree) == 1 and summary(tree)["free"] == []
    assert list(np.asarray(tree.dof_names)[passive(tree)]) == ["coupler", "rocker"]
    rest = rest_positions(tree)
    assert float(loop_residual(tree, torch.as_tensor(rest)[None])[0]) <= 1e-9
