import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from robot_embed.config.design import DESIGN_METHODS, DesignConfig
from robot_embed.config.ik import IKConfig
from robot_embed.design import METHODS, Task, search
from robot_embed.design.gradient import PATIENCE, SHRINK_PENALTY, arm_poses, descend
from robot_embed.design.report import pareto_front, write_outputs
from robot_embed.design.scoring import Evaluated, solve_designs
from robot_embed.design.space import Design, decode, prismatic, sample, size
from robot_embed.kinematics import forward_kinematics

CONFIG = DesignConfig(dof=(3,), budget=32, population=8, ik_restarts=1)


def _reachable(config: DesignConfig, design: Design, count: int, rotation: bool = False) -> Task:
    """Targets on ``design``'s own workspace (its FK at random joint positions)."""
    tree = decode(config, design)
    low, high = tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
    q = torch.as_tensor(low + (high - low) * np.random.default_rng(1).random((count, low.size)))
    frames = forward_kinematics(tree, q)
    return Task(frames.position[:, -1], frames.rotation[:, -1] if rotation else None)


@pytest.fixture(scope="module")
def known():
    return sample(CONFIG, np.random.default_rng(0), 1)[0]


def test_every_method_of_the_config_has_an_implementation():
    assert set(METHODS) == set(DESIGN_METHODS)


def test_a_design_reaches_its_own_workspace_and_a_tiny_one_does_not(known):
    settings = IKConfig(tolerance=1e-3, angle_tolerance=np.radians(1), restarts=2)
    task = _reachable(CONFIG, known, 12, rotation=True)
    tiny = Design(3, known.parameters * 0.01)
    generator = torch.Generator().manual_seed(0)
    reached = solve_designs(task, CONFIG, [known, tiny], settings, generator)[2].double().mean(-1)
    assert reached[0] >= 11 / 12 and reached[1] == 0.0
    trees, q, solved = solve_designs(task, CONFIG, [known], settings, generator)
    hit = forward_kinematics(trees[0], q[0, solved[0]]).position[:, -1]
    assert torch.linalg.vector_norm(hit - task.position[solved[0]], dim=-1).max() <= 1e-3


@pytest.mark.parametrize("method", DESIGN_METHODS)
def test_search_spends_exactly_its_budget_and_keeps_the_best(known, method):
    config = DesignConfig(dof=(3, 4), budget=37, population=8, ik_restarts=1, method=method)
    task = _reachable(config, known, 8)
    done = []
    result = search(task, config, progress=done.append)
    assert len(result.history) == 37 and done[-1] == 37
    assert [r.evaluation for r in result.history] == list(range(37))
    assert {r.design.dof for r in result.history} == {3, 4}
    best = result.best_record
    assert best.score == max(r.score for r in result.history)
    assert best.score == pytest.approx(best.reached - config.size_weight * best.size)
    assert result.best.n_joints == best.design.dof
    again = search(task, config)  # the same seed, the same search
    assert [r.score for r in again.history] == [r.score for r in result.history]


def test_targets_are_checked(known):
    with pytest.raises(ValueError, match="finite"):
        Task(torch.tensor([[0.1, float("nan"), 0.2]]))
    with pytest.raises(ValueError, match=r"targets \(T, 3\)"):
        Task(torch.zeros(0, 3))
    far = Task(torch.tensor([[10.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="beyond the 2.000 m"):
        search(far, CONFIG)


def test_pareto_front_keeps_designs_nothing_beats():
    def record(reached, size):
        return Evaluated("random", 0, Design(1, np.zeros(8)), reached, size, 0.0, 0.0)

    history = [record(0.5, 1.0), record(0.4, 2.0), record(0.9, 3.0), record(0.9, 4.0)]
    assert [(r.reached, r.size) for r in pareto_front(history)] == [(0.5, 1.0), (0.9, 3.0)]


def test_outputs_are_written_whole_or_not_at_all(known, tmp_path, monkeypatch):
    import robot_embed.design.report as report

    task = _reachable(CONFIG, known, 4)
    result = search(task, CONFIG)

    def broken(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "_figures", broken)
    with pytest.raises(KeyboardInterrupt):
        write_outputs(result, task, CONFIG, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []  # no folder, no hidden staging left


def test_the_python_api_takes_plain_targets_and_overrides(known):
    position = _reachable(CONFIG, known, 4).position
    result = search(position, CONFIG, method="random", budget=9, seed=3)
    assert len(result.history) == 9 and {r.method for r in result.history} == {"random"}
    assert result.best.n_joints == 3


def test_the_gradients_fk_is_the_exact_fk_of_the_decoded_arm():
    config = DesignConfig(dof=(4,), prismatic=True)
    designs = sample(config, np.random.default_rng(3), 5)
    parameters = torch.as_tensor(np.stack([d.parameters for d in designs]))
    slides = torch.as_tensor(prismatic(config, 4, parameters.numpy()))
    assert slides.any() and not slides.all()
    q = torch.rand(5, 7, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    position, rotation = arm_poses(config, 4, parameters, slides, q)
    for i, design in enumerate(designs):
        frames = forward_kinematics(decode(config, design), q[i])
        torch.testing.assert_close(position[i], frames.position[:, -1], rtol=0, atol=1e-12)
        torch.testing.assert_close(rotation[i], frames.rotation[:, -1], rtol=0, atol=1e-12)


def test_descent_with_the_ik_solutions_held_moves_an_arm_onto_its_targets(known):
    """An arm a few cm off the one whose workspace the targets are on: with the targets'
    joint positions held, the descent brings its EE closer to every target's."""
    task = _reachable(CONFIG, known, 16, rotation=True)
    tree = decode(CONFIG, known)
    low, high = tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
    q = torch.as_tensor(low + (high - low) * np.random.default_rng(1).random((16, 3)))[None]
    off = known.parameters.copy()
    off[[0, 1, 5, 7]] += 0.03
    moved = descend(CONFIG, task, [Design(3, off)], q, steps=30)[0][0]
    slides = torch.zeros(1, 3, dtype=torch.bool)

    def miss(design: Design) -> float:
        parameters = torch.as_tensor(design.parameters)[None]
        position = arm_poses(CONFIG, 3, parameters, slides, q)[0][0]
        return float(torch.linalg.vector_norm(position - task.position, dim=-1).mean())

    assert miss(Design(3, known.parameters)) < 1e-9
    assert miss(moved) < 0.5 * miss(Design(3, off))
    assert moved.parameters[4] == off[4]  # the type gene has no gradient


def test_a_design_that_reaches_every_target_shrinks_and_still_reaches_them(known):
    """The shrink phase moves links and joint positions together: the arm gets smaller
    and stays on every target; the reach phase holds its joint positions."""
    task = _reachable(CONFIG, known, 4)
    tree = decode(CONFIG, known)
    low, high = tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
    q = torch.as_tensor(low + (high - low) * np.random.default_rng(1).random((4, 3)))
    q = q.expand(2, -1, -1)
    penalty = torch.tensor([math.nan, SHRINK_PENALTY])
    moved, moved_q = descend(CONFIG, task, [known, known], q, steps=5, penalty=penalty)
    assert torch.equal(moved_q[0], q[0])
    assert size(CONFIG, moved[1]) < size(CONFIG, known) - 0.01
    parameters = torch.as_tensor(moved[1].parameters)[None]
    position = arm_poses(CONFIG, 3, parameters, torch.zeros(1, 3, dtype=torch.bool), moved_q[1:])
    assert torch.linalg.vector_norm(position[0][0] - task.position, dim=-1).max() < 1e-3


def test_the_gradient_method_redraws_designs_that_stall(known):
    config = DesignConfig(dof=(3,), budget=8 * (PATIENCE + 3), population=8, ik_restarts=0)
    config = replace(config, method="gradient", gradient_steps=1)
    result = search(_reachable(config, known, 4), config)
    first = {r.design.parameters[4] for r in result.history[:8]}
    later = {r.design.parameters[4] for r in result.history[8 * (PATIENCE + 1) :]}
    assert later - first  # new type genes: only a redraw makes them
