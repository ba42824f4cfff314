import numpy as np
import pytest
import torch

from robot_embed.configs import DESIGN_METHODS, DesignConfig
from robot_embed.design import METHODS, Task, search
from robot_embed.design.report import pareto_front, write_outputs
from robot_embed.design.search import Evaluated, reached_fraction, solve_designs
from robot_embed.design.space import Design, decode, sample
from robot_embed.kinematics import forward_kinematics
from robot_embed.kinematics.ik_setup import IKSettings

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
    settings = IKSettings(tolerance=1e-3, angle_tolerance=np.radians(1), restarts=2)
    task = _reachable(CONFIG, known, 12, rotation=True)
    tiny = Design(3, known.parameters * 0.01)
    generator = torch.Generator().manual_seed(0)
    reached = reached_fraction(task, CONFIG, [known, tiny], settings, generator)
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
