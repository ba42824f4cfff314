"""`robot-embed view` in a real browser: headless Chromium (Debian's package, driven by
Playwright with its executable_path) opens the robot view; the robot is drawn (pixels differ
from an empty scene), it moves when a slider moves, and the state the server reports is the
exact kinematics'."""

import socket
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from robot_embed.config.design import DesignConfig
from robot_embed.design.report import design_for
from robot_embed.errors import InputError
from robot_embed.kinematics import forward_kinematics
from robot_embed.kinematics.targets import write_random_targets
from robot_embed.robots import read_robot
from robot_embed.robots.real import mjcf_label, mjcf_model_files
from robot_embed.view import (
    DataViewer,
    DesignViewer,
    Viewer,
    free_port,
    robot_meshes,
    scene_server,
)
from tests.cli.test_commands import assert_one_line_error, run

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
from screenshots import browser, chromium

KUKA = "kuka_iiwa/model.urdf"
needs_browser = pytest.mark.skipif(
    chromium() is None, reason="no chromium on PATH (`make setup` installs Debian's as root)"
)


def _pixels(path: Path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path).convert("L"), dtype=np.int16)


def _changed(a: Path, b: Path) -> int:
    """Pixels of the scene (left of the control panel) that differ by more than a shade."""
    left = slice(0, 700)
    return int((np.abs(_pixels(a)[:, left] - _pixels(b)[:, left]) > 20).sum())


@pytest.fixture(scope="module")
def design_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("view")
    targets = folder / "targets.csv"
    write_random_targets(read_robot(KUKA), targets, 6, 0)
    out = folder / "design"
    design_for(targets, DesignConfig(budget=24, dof=(4,), method="random"), out)
    return out


@pytest.fixture(scope="module")
def viewer():
    from robot_embed.pretrained import load_shipped

    robot = read_robot(KUKA)
    shown = Viewer(
        robot, load_shipped(None), port=8311, samples=4, meshes=robot_meshes(KUKA, robot)
    )
    yield shown
    shown.stop()


@needs_browser
def test_the_robot_is_drawn_and_moves_in_chromium(viewer, tmp_path):
    robot = viewer.robot
    empty = scene_server(8314, "127.0.0.1", viewer.size)[0]  # the same floor and camera
    try:
        with browser() as open_page:
            open_page(f"http://127.0.0.1:{empty.get_port()}").snap(tmp_path / "empty.png")
            page = open_page(f"http://127.0.0.1:{viewer.port}")
            page.snap(tmp_path / "robot.png")
            viewer.set_joint_positions([0.9, 1.0, 0.0, -1.4, 0.0, 1.2, 0.0])  # as the sliders do
            page.snap(tmp_path / "moved.png")  # the same page: the server pushed the pose
        assert _changed(tmp_path / "empty.png", tmp_path / "robot.png") > 500  # it is drawn
        assert _changed(tmp_path / "robot.png", tmp_path / "moved.png") > 500  # and it moved
        state = viewer.state()
        exact = forward_kinematics(robot, torch.tensor([state["joint_positions"]]))
        assert np.allclose(state["ee_positions"], exact.position[0, robot.end_effectors])
        assert state["learned_error_mm"] < 100  # the shipped run beside the exact FK
        assert state["meshes"] == 8  # the KUKA's link meshes drawn on their joints
    finally:
        empty.stop()


def test_a_dragged_target_is_solved_exactly_and_sampled(viewer):
    viewer.set_target(0, [0.4, 0.1, 0.5], [0.0, 1.0, 0.0, 0.0])
    state = viewer.state()
    assert state["ik_residual_m"] <= 1e-6 and state["samples"] == 4
    assert np.allclose(state["ee_positions"][0], [0.4, 0.1, 0.5], atol=1e-6)
    viewer.ghost_menu.value = "sample 2"  # a ghost selected: drawn, the pose unchanged
    assert viewer.state()["joint_positions"] == state["joint_positions"]


def test_data_view_steps_through_a_robots_poses(tiny_dataset):
    shown = DataViewer(tiny_dataset, port=8340)
    try:
        shown.show(1)
        shown.step.value = 2
        state = shown.state()
        assert state["robot"] == 1 and state["poses"] > 2
        robot = shown.robot
        row = int(shown.poses[2])
        q = shown.data.joint_positions[row : row + 1, : robot.n_joints]
        stored = shown.data.ee_position[row, 0]  # the dataset's own EE: the pose drawn is its
        drawn = forward_kinematics(robot, q).position[0, robot.primary_end_effector]
        assert torch.allclose(drawn, stored, atol=1e-6)
    finally:
        shown.stop()


def test_design_view_steps_through_the_targets(design_folder):
    shown = DesignViewer(design_folder, port=8330)
    try:
        first = shown.state()
        # The design shown first reaches the most targets, as many as the search scored.
        scored = pq.read_table(design_folder / "designs.parquet").column("reached_fraction")
        assert first["targets"] == 6 and first["designs"] >= 1
        assert first["reached"] == round(6 * max(scored.to_pylist()))
        shown.step.value = 5
        assert shown.state()["target"] == 5
    finally:
        shown.stop()


def test_a_taken_port_moves_to_the_next_free_one(caplog):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert free_port(port) != port
    assert any("is in use; serving on" in r.getMessage() for r in caplog.records)


def test_view_refuses_bad_input_in_one_line(tmp_path):
    assert_one_line_error(run("view"), "pass one of")
    assert_one_line_error(run("view", "--design", tmp_path), "is not a design folder")
    with pytest.raises(InputError, match="targets.csv, design.json missing|missing"):
        DesignViewer(tmp_path)


def test_meshes_ride_the_nodes_that_move_them():
    """The KUKA's eight link meshes: its base's on the base, one on each joint; an MJCF
    arm's mesh geoms likewise, through MuJoCo's own loading."""
    robot = read_robot(KUKA)
    meshes = robot_meshes(KUKA, robot)
    assert sorted(m.node for m in meshes) == [-1, *robot.joint_nodes.tolist()]
    base = next(m for m in meshes if m.node == -1)
    assert base.vertices[:, 2].min() > -0.05  # the base link stands on the floor
    panda = next(
        (p for p in mjcf_model_files() if mjcf_label(p) == "robosuite/robots/panda/robot"), None
    )
    if panda is not None:
        arm = read_robot(panda)
        nodes = {m.node for m in robot_meshes(panda, arm)}
        assert nodes <= {-1, *arm.joint_nodes.tolist()} and len(nodes) >= 7


def test_a_run_that_does_not_fit_leaves_the_exact_kinematics(spatial_runs, caplog):
    """The MLP baseline refuses robots larger than it was built for: the viewer says so in
    one line and shows the exact kinematics alone."""
    from robot_embed.robots import reacher
    from robot_embed.runs import load_run

    big = reacher([0.05] * 80)  # 81 nodes: larger than any robot the MLP was built for
    shown = Viewer(big, load_run(spatial_runs / "mlp"), port=8350)
    try:
        assert shown.run is None and np.isnan(shown.state()["learned_error_mm"])
        assert any("--run does not fit" in r.getMessage() for r in caplog.records)
    finally:
        shown.stop()


def test_a_closed_chains_passive_joints_follow_its_sliders():
    from robot_embed.kinematics.fk import matrix_to_quaternion
    from robot_embed.kinematics.loops import loop_residual
    from robot_embed.kinematics.table import forward_kinematics
    from robot_embed.pretrained import load_shipped
    from robot_embed.robots import linkages
    from robot_embed.robots.mjcf import parse_mjcf

    leg = parse_mjcf(linkages.biped_leg(0.5, 0.5, 0.1, 0.15), "leg", ["ee"])
    shown = Viewer(leg, load_shipped(None), port=8360, samples=2)
    try:
        passive = [j for j, s in enumerate(shown.sliders) if s.disabled]
        assert len(passive) == 4  # the loops set them
        # one aimed EE, the foot: its loops' two anchor leaves get no target
        assert shown._title() == "**biped_leg**: 7 joints, mobility 3, 1 end effector(s)"
        assert len(shown.targets) == 1
        knee = leg.dof_names.index("knee")
        q = shown.state()["joint_positions"]
        q[knee] = -0.6
        shown.set_joint_positions(q)  # as the sliders move it
        state = shown.state()
        assert state["loops_closed"] and state["joint_positions"][knee] == -0.6
        q = torch.tensor([state["joint_positions"]], dtype=torch.float64)
        assert float(loop_residual(leg, q)[0]) < 1e-9
        # the EE's own pose a little lower: solved, the loops kept closed
        ee = leg.end_effectors[0]
        wxyz = matrix_to_quaternion(forward_kinematics(leg, q).rotation[0, ee]).tolist()
        shown.set_target(0, np.asarray(state["ee_positions"][0]) - [0, 0, 0.01], wxyz)
        # the model's samples take every leaf's target: the anchors' where the IK put them
        assert shown.state()["ik_residual_m"] <= 1e-6 and shown.state()["samples"] == 2
        q = torch.tensor([shown.state()["joint_positions"]], dtype=torch.float64)
        assert float(loop_residual(leg, q)[0]) < 1e-9
    finally:
        shown.stop()
