import dataclasses

import numpy as np
import pytest
import torch

from robot_embed import load_run
from robot_embed.kinematics import forward_kinematics, solve_robots
from robot_embed.models import EncoderConfig
from robot_embed.robots import reacher, sample_reachers
from robot_embed.training import RunConfig, train


@pytest.fixture(scope="module")
def runs(tmp_path_factory, tiny_dataset):
    root = tmp_path_factory.mktemp("runs")
    base = RunConfig(
        stage="train",
        data=str(tiny_dataset),
        structure=EncoderConfig(),
        pose=EncoderConfig(target="pose"),
        steps=5,
        batch_size=64,
        eval_samples=64,
    )
    train(base, root / "tree", progress=False)
    mlp = dataclasses.replace(
        base,
        structure=EncoderConfig(kind="mlp", max_nodes=4),
        pose=EncoderConfig(kind="mlp", target="pose", max_nodes=4),
    )
    train(mlp, root / "mlp", progress=False)
    pre = RunConfig(stage="pretrain", data=str(tiny_dataset), structure=EncoderConfig(), steps=3)
    train(pre, root / "pre", progress=False)
    return root


def test_tree_model_takes_unseen_robots_of_any_size(runs, fork):
    run = load_run(runs / "tree")
    robots = [*sample_reachers(5, 2, np.random.default_rng(0)), reacher([0.2]), fork]
    z = run.embed_structure(robots)
    assert z.shape == (4, 8) and torch.isfinite(z).all()
    angles = torch.rand(4, 5)
    assert run.embed_pose(robots, angles).shape == (4, 8)
    frames = run.forward_kinematics(robots, angles)
    assert frames.position.shape == (4, 1, 3) and frames.rotation.shape == (4, 1, 3, 3)
    assert torch.all(frames.position[..., 2] == 0) and frames.rotation.isnan().all()
    targets = torch.cat([torch.rand(4, 1, 2) * 0.3, torch.zeros(4, 1, 1)], -1)
    q = run.inverse_kinematics(robots, targets)
    assert q.shape == (4, 5)
    assert torch.all(q[2, 1:] == 0)  # the 1-joint robot's padding


def test_mlp_refuses_larger_robots(runs):
    run = load_run(runs / "mlp")
    assert run.embed_structure([reacher([0.2, 0.3, 0.1])]).shape == (1, 8)
    with pytest.raises(ValueError, match="use a tree model"):
        run.embed_structure([reacher([0.1] * 5)])


def test_pretraining_run_has_only_its_encoder(runs):
    run = load_run(runs / "pre")
    assert run.embed_structure([reacher([0.2, 0.2])]).shape == (1, 8)
    with pytest.raises(ValueError, match="needs a `robot-embed train` run"):
        run.forward_kinematics([reacher([0.2, 0.2])], torch.zeros(1, 2))
    with pytest.raises(ValueError, match="no pose encoder"):
        run.embed_pose([reacher([0.2, 0.2])], torch.zeros(1, 2))


def test_bad_angle_shape(runs):
    with pytest.raises(ValueError, match="expected angles of shape"):
        load_run(runs / "tree").forward_kinematics([reacher([0.2, 0.2, 0.2])], torch.zeros(1, 2))


def test_ik_error_is_measured_with_exact_fk(runs, tiny_dataset):
    """evaluate's IK error is |FK(predicted q) − target|, recomputed here by hand."""
    from robot_embed.data import load_dataset
    from robot_embed.evaluation.metrics import evaluate_run

    metrics = evaluate_run(runs / "tree", tiny_dataset, out=runs / "m.json")
    data = load_dataset(tiny_dataset)
    run = load_run(runs / "tree")
    index = data.pose_indices("test", "train")
    errors = []
    for i in index.tolist():
        tree = data.trees[int(data.pose_structure[i])]
        target = torch.cat([data.ee[i], data.ee.new_zeros(1)])[None, None]  # (1, 1, 3)
        q = run.inverse_kinematics([tree], target)[:, : tree.n_joints]
        reached = forward_kinematics(tree, q.double()).position[0, tree.primary_end_effector, :2]
        errors.append(torch.linalg.vector_norm(reached - data.ee[i].double()).item() * 1e3)
    assert metrics["ik_decoder_position_mm"]["overall"]["median"] == pytest.approx(
        np.median(errors), rel=1e-4
    )
    assert set(metrics["fk_position_mm"]["by_joints"]) == {"2", "3"}
    # The paper's model predicts no orientation and runs no descent: no values, same keys.
    assert metrics["fk_rotation_deg"]["overall"]["median"] is None
    assert metrics["ik_position_mm"]["overall"] == {"median": None, "p90": None, "mean": None}


@pytest.mark.parametrize(
    "targets",
    [
        torch.zeros(2, 1, 3),
        torch.zeros(1, 2),
        torch.zeros(1, 2, 3),
        torch.zeros(3),
        torch.full((1, 1, 3), float("nan")),
        "x",
    ],
)
def test_bad_ik_targets_are_one_clear_error(runs, targets):
    with pytest.raises(ValueError, match="EE targets"):
        load_run(runs / "tree").inverse_kinematics([reacher([0.2, 0.2])], targets)


@pytest.mark.parametrize("init", ["model", "random"])
def test_planar_run_solves_every_ee_and_orientation_exactly(runs, fork, init):
    run = load_run(runs / "tree")
    q = torch.tensor([[0.3, -0.4, 0.5, 0.2]])[:, : fork.n_joints].double()
    frames = forward_kinematics(fork, q)
    ees = list(fork.end_effectors)
    assert len(ees) == 2
    position, rotation = frames.position[:, ees], frames.rotation[:, ees]
    # the paper's model seeds the primary EE's position; the exact LM solves the rest
    seed = run.ik_seeds([fork], position, rotation) if init == "model" else None
    result = solve_robots([fork], position, rotation, seed=seed)
    assert result.joint_positions.shape == (1, fork.n_joints)
    assert float(result.residual[0]) <= 1e-6 and float(result.angle_residual[0]) <= 1e-6
    with pytest.raises(ValueError, match="primary EE's position"):  # its own answer cannot
        run.inverse_kinematics([fork], position[:, :1], rotation[:, :1])


def test_a_planar_run_answers_planar_robots_alone_inside_their_limits(runs):
    from robot_embed.robots import read_urdf
    from tests.conftest import pybullet_data_path

    run = load_run(runs / "tree")
    kuka = read_urdf(pybullet_data_path() / "kuka_iiwa/model.urdf")
    with pytest.raises(ValueError, match="cannot answer IK for"):
        run.inverse_kinematics([kuka], torch.zeros(1, 1, 3))
    with pytest.raises(ValueError, match="cannot answer IK for"):
        run.ik_seeds([kuka], torch.zeros(1, 1, 3))
    arm = reacher([0.3, 0.2, 0.1], joint_limit=0.2)  # tight limits: answers are clamped
    targets = torch.tensor([[[-0.3, 0.1, 0.0]], [[0.1, -0.4, 0.0]]])
    q = run.inverse_kinematics([arm, arm], targets)
    lower = torch.as_tensor(arm.joint_lower[arm.joint_nodes])
    upper = torch.as_tensor(arm.joint_upper[arm.joint_nodes])
    assert q.dtype == torch.float64 and bool(((q >= lower) & (q <= upper)).all())


def test_a_descent_off_the_assembly_falls_back_to_the_decoders_answer():
    """A closed chain's answer is assembled; where the descent left inputs that cannot
    close and the decoder's answer closes, that answer is kept; where neither closes, the
    first point between them that closes, nearest the decoder's first."""
    from robot_embed.kinematics.loops import loop_residual, passive
    from robot_embed.robots import linkages
    from robot_embed.robots.mjcf import parse_mjcf
    from robot_embed.runs import _assembled

    five_bar = parse_mjcf(linkages.five_bar(0.2, 0.21, 0.15), "five_bar", ["ee"])
    arm = reacher([0.3, 0.2])
    near, far = [0.1, -0.1], [np.pi - 2.0, -(np.pi - 2.0)]  # far: the elbows too far apart
    q = torch.zeros(3, 1, five_bar.n_joints, dtype=torch.float64)
    q[0, 0, :2], q[1, 0, :2], q[2, 0, :2] = torch.tensor(far), torch.tensor(near), 0.5
    decoded = q[:, 0].clone()
    decoded[0, :2] = torch.tensor(near)
    structure = torch.tensor([0, 0, 1])
    pose, moved = _assembled([five_bar, arm], structure, q, decoded)
    pose = pose[:, 0]
    assert moved[:, 0].tolist() == [True, False, False]  # the descent's inputs, left
    assert float(loop_residual(five_bar, pose[:2]).max()) < 1e-9
    assert torch.allclose(pose[0], pose[1])  # the decoder's answer, assembled
    assert torch.equal(pose[2], q[2, 0])  # a tree's answer as given
    # a Stewart platform tilted one way by the descent and the other by the decoder: the
    # legs halfway between close (a quarter of the way from either does not)
    platform = parse_mjcf(linkages.stewart(0.2, 0.1, 0.25, 0.3), "stewart", ["ee"])
    legs = torch.as_tensor(np.flatnonzero(~passive(platform)))
    tilted = torch.zeros(1, 1, platform.n_joints, dtype=torch.float64)
    tilted[0, 0, legs] = torch.tensor([0.3, 0.3, 0.3, -0.3, -0.3, -0.3], dtype=torch.float64)
    other = -tilted[:, 0]
    pose = _assembled([platform], torch.tensor([0]), tilted, other)[0][0, 0]
    assert float(loop_residual(platform, pose[None]).max()) < 1e-9
    assert torch.allclose(pose[legs], torch.zeros(6, dtype=torch.float64), atol=1e-12)
    # the decoder's answer alone, no descent: its inputs cannot close, so it is driven
    # from the rest pose towards them as far as the loop closes
    alone, moved = _assembled([five_bar, arm], structure, q, None)
    alone = alone[:, 0]
    assert moved[:, 0].tolist() == [True, False, False]
    assert float(loop_residual(five_bar, alone[:1]).max()) < 1e-9
    assert not torch.allclose(alone[0, :2], q[0, 0, :2])


def test_an_answer_that_closes_from_no_start_of_its_own_closes_from_the_rest_pose():
    """Where no point between the descent's answer and the decoder's closes from its own
    passive joints (here they are NaN), the answer is the descent's inputs reached from
    the rest pose, on its branch (the pose :func:`assemble` gives those inputs), or as far
    towards them as the loops stay closed."""
    from robot_embed.kinematics.loops import assemble, loop_residual, passive, rest_positions
    from robot_embed.robots import linkages
    from robot_embed.robots.mjcf import parse_mjcf
    from robot_embed.runs import _assembled

    five_bar = parse_mjcf(linkages.five_bar(0.2, 0.21, 0.15), "five_bar", ["ee"])
    split = torch.as_tensor(passive(five_bar))
    q = torch.full((3, 1, five_bar.n_joints), float("nan"), dtype=torch.float64)
    inputs = [[0.1, -0.1], [0.2, 0.05], [np.pi - 2.0, -(np.pi - 2.0)]]  # the last: too far
    q[:, 0, ~split] = torch.tensor(inputs, dtype=torch.float64)
    decoded = q[:, 0].clone()
    pose, moved = _assembled([five_bar], torch.tensor([0, 0, 0]), q, decoded)
    pose = pose[:, 0]
    assert float(loop_residual(five_bar, pose).max()) < 1e-9  # every answer closes
    assert moved[:, 0].tolist() == [False, False, True]  # reached all the way: its own
    expected = assemble(five_bar, q[:2, 0, ~split]).joint_positions
    assert torch.allclose(pose[:2], expected, atol=1e-12)
    # the unreachable one stops where its path from the rest pose would open the loop
    rest = torch.as_tensor(rest_positions(five_bar))[~split]
    moved = (pose[2, ~split] - rest) / (q[2, 0, ~split] - rest)
    assert 0 < float(moved[0]) < 1 and torch.allclose(moved[0], moved[1], atol=1e-12)
    assert not bool(assemble(five_bar, q[2:, 0, ~split]).assembled[0])
    # a crank turned a whole turn further, or past its limit, is the same input as held:
    # reached the short way from the rest pose, and not counted as moved
    turned = q[:2].clone()
    turned[0, 0, torch.nonzero(~split)[0, 0]] += 2 * np.pi
    past = torch.as_tensor(five_bar.joint_upper[five_bar.joint_nodes])[~split] + 0.01
    turned[1, 0, ~split] = torch.where(torch.isfinite(past), past, turned[1, 0, ~split])
    again, moved = _assembled([five_bar], torch.tensor([0, 0]), turned, None)
    assert float(loop_residual(five_bar, again[:, 0]).max()) < 1e-9
    assert moved[:, 0].tolist() == [False, False]
