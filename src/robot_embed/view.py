"""`robot-embed view`: a robot, its learned and exact kinematics, IK solutions, designs
and datasets in the browser.

Served by viser (a core dependency: its client ships built inside the wheel, so nothing is
downloaded), on a local port. Links are drawn as segments between joint frames, joints as
spheres, every EE as a frame, and the file's visual meshes where they are present
(:func:`robot_meshes`: MuJoCo loads an MJCF's, trimesh a URDF's), each on its node.

- a robot file: a slider per joint (inside its limits), the exact FK's EE frames; with a
  run, the learned FK's EEs beside them and their error in mm and degrees as the sliders
  move; a draggable target per EE, solved live by the exact LM from the current pose; the
  run's IK samples (``sample_ik``) drawn as ghosts, one selectable at a time; the run's
  nearest robots by structure embedding;
- ``--design DIR``: a design search's best arm among its targets, stepping through its IK
  solution of each one, reached targets green and missed ones red, and the other designs
  of the Pareto front to switch to;
- ``--data DIR``: a dataset's robots and their stored poses.

:class:`Viewer` is the whole state; its methods (``set_joint_positions``, ``set_target``,
``state``) are what the sliders and handles call, so a test drives the page through them.
"""

from __future__ import annotations

import logging
import math
import socket
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from robot_embed.errors import InputError
from robot_embed.kinematics.fk import matrix_to_quaternion, quaternion_to_matrix
from robot_embed.kinematics.ik import solve_robots
from robot_embed.kinematics.ik_setup import UNBOUNDED_STROKE
from robot_embed.kinematics.loops import assemble, mobility, passive, rest_positions
from robot_embed.kinematics.table import forward_kinematics
from robot_embed.kinematics.targets import every_leaf
from robot_embed.robots.tree import KinematicTree, printable

if TYPE_CHECKING:
    from robot_embed.runs import LoadedRun

_log = logging.getLogger(__name__)
#: The palette: the exact robot, the learned EEs, ghosts (IK samples), reached, missed.
EXACT, LEARNED, GHOST = (40, 90, 200), (230, 120, 20), (150, 150, 160)
REACHED, MISSED = (30, 170, 60), (210, 40, 40)
MAX_PORT_TRIES = 50


def free_port(port: int, host: str = "127.0.0.1") -> int:
    """``port`` if nothing listens there, else the next free one (said in one line)."""
    for candidate in range(port, port + MAX_PORT_TRIES):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server does
            try:
                probe.bind((host, candidate))
            except OSError:
                continue
        if candidate != port:
            _log.warning(f"port {port} is in use; serving on {candidate}")
        return candidate
    raise InputError(f"ports {port}..{port + MAX_PORT_TRIES - 1} are all in use; pass --port")


def scene_server(port: int, host: str, size: float) -> tuple[Any, int]:
    """A viser server on ``port`` (or the next free one) with z up, a floor grid and the
    camera framing a robot of ``size`` metres; the server and its port."""
    import viser

    port = free_port(port, host)
    server = viser.ViserServer(host, port, verbose=False)
    server.scene.set_up_direction("+z")
    size = size if math.isfinite(size) and size > 0 else 1.0
    server.scene.add_grid("/floor", 4 * size, 4 * size, cell_size=size / 4, section_size=size)
    server.initial_camera.position = (0.85 * size, -1.0 * size, 0.8 * size)
    server.initial_camera.look_at = (0.0, 0.0, 0.35 * size)
    return server, port


def joint_bounds(robot: KinematicTree) -> tuple[np.ndarray, np.ndarray]:
    """Slider bounds of each joint position: its limits, ±π for a continuous joint and
    ± ``UNBOUNDED_STROKE`` for a prismatic joint without limits."""
    nodes = robot.joint_nodes
    low = np.where(
        np.isfinite(robot.joint_lower[nodes]), robot.joint_lower[nodes], -UNBOUNDED_STROKE
    )
    high = np.where(
        np.isfinite(robot.joint_upper[nodes]), robot.joint_upper[nodes], UNBOUNDED_STROKE
    )
    locked = high <= low  # a slider needs a range: a locked joint gets a hair of one
    return np.where(locked, low - 1e-3, low), np.where(locked, low + 1e-3, high)


@dataclass
class Mesh:
    """A visual mesh fixed to a node: vertices (V, 3) in the node's frame (-1: the base),
    faces (F, 3)."""

    node: int
    vertices: np.ndarray
    faces: np.ndarray


#: Visual meshes larger than this many vertices in all are not drawn (links only).
MAX_MESH_VERTICES = 400_000


def robot_meshes(path: str | Path, robot: KinematicTree) -> list[Mesh]:
    """The visual meshes of ``robot``'s file that are present, each in the frame of the
    node that moves it: an MJCF model's mesh geoms (MuJoCo loads them), a URDF's
    ``<visual>`` meshes and boxes, cylinders and spheres (trimesh loads them; a
    ``package://`` path is looked up beside the file). None when the files are absent."""
    from robot_embed.robots.files import robot_format
    from robot_embed.robots.urdf import shipped_path

    path = shipped_path(path)
    meshes = (
        _mjcf_meshes(path, robot) if robot_format(path) == "mjcf" else _urdf_meshes(path, robot)
    )
    if sum(m.vertices.shape[0] for m in meshes) > MAX_MESH_VERTICES:
        _log.warning(f"{printable(str(path))}: meshes too large to draw; links only")
        return []
    return meshes


def _mjcf_meshes(path: Path, robot: KinematicTree) -> list[Mesh]:
    import mujoco

    from robot_embed.robots.mjcf import quaternion_matrix

    source = robot.source
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError:
        return []  # its assets are absent: links only
    if source is None:
        return []
    frames = {
        n: (int(node), r, t)
        for n, k, node, r, t in zip(
            source.frame_names, source.frame_kinds, source.frame_node,
            source.frame_rotation, source.frame_xyz, strict=True,
        )
        if k == "body"
    }  # fmt: skip
    out = []
    for g in np.flatnonzero(model.geom_type == int(mujoco.mjtGeom.mjGEOM_MESH)):
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g]))
        if body not in frames or model.geom_group[g] > 2:  # collision-only groups: not drawn
            continue
        node, r, t = frames[body]
        m = int(model.geom_dataid[g])
        start, count = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        first, faces = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        local = model.mesh_vert[start : start + count] @ quaternion_matrix(model.geom_quat[g]).T
        vertices = (local + model.geom_pos[g]) @ r.T + t
        out.append(Mesh(node, vertices, model.mesh_face[first : first + faces].copy()))
    return out


def _urdf_meshes(path: Path, robot: KinematicTree) -> list[Mesh]:
    import trimesh

    from robot_embed.robots.urdf import link_frames, rpy_to_matrix

    root, frames = link_frames(path)
    nodes = {name: i for i, name in enumerate(robot.joint_names) if robot.movable[i]}
    out = []
    for link in root.findall("link"):
        where = frames.get(str(link.get("name")))
        if where is None or (where[0] is not None and where[0] not in nodes):
            continue  # a branch the robot does not hold
        node = -1 if where[0] is None else nodes[where[0]]
        for visual in link.findall("visual"):
            shape = _visual_shape(visual, path.parent, trimesh)
            if shape is None:
                continue
            origin = visual.find("origin")
            xyz = [
                float(v)
                for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()
            ]
            rpy = [
                float(v)
                for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()
            ]
            r_v = rpy_to_matrix(*rpy)
            vertices = (np.asarray(shape.vertices) @ r_v.T + xyz) @ where[1].T + where[2]
            out.append(Mesh(node, vertices, np.asarray(shape.faces)))
    return out


def _visual_shape(visual: Any, folder: Path, trimesh: Any) -> Any:
    """A ``<visual>``'s geometry as a trimesh mesh, or ``None`` (absent file, unknown)."""
    geometry = visual.find("geometry")
    if geometry is None:
        return None
    try:
        if (mesh := geometry.find("mesh")) is not None:
            name = str(mesh.get("filename", ""))
            relative = name.split("://", 1)[-1]
            candidates = [
                folder / relative,
                *(p / relative.split("/", 1)[-1] for p in (folder, folder.parent)),
            ]
            found = next((c for c in candidates if c.is_file()), None)
            if found is None:
                return None
            loaded = trimesh.load(found, force="mesh")
            scale = [float(v) for v in mesh.get("scale", "1 1 1").split()]
            loaded.apply_scale(scale if len(scale) == 3 else scale[0])
            return loaded
        if (box := geometry.find("box")) is not None:
            return trimesh.creation.box([float(v) for v in box.get("size", "0 0 0").split()])
        if (cylinder := geometry.find("cylinder")) is not None:
            return trimesh.creation.cylinder(
                float(cylinder.get("radius", 0)), float(cylinder.get("length", 0))
            )
        if (sphere := geometry.find("sphere")) is not None:
            return trimesh.creation.icosphere(2, float(sphere.get("radius", 0)))
    except (ValueError, OSError, IndexError):
        return None  # a file trimesh cannot read: that link is drawn as a link alone
    return None


def _wxyz(rotation: torch.Tensor) -> np.ndarray:
    return matrix_to_quaternion(rotation.double()).numpy()


class RobotDrawing:
    """One robot in the scene under ``name``: links as segments, joints as spheres, EEs
    as frames; :meth:`pose` redraws it at joint positions (J,)."""

    def __init__(
        self,
        server: Any,
        robot: KinematicTree,
        name: str,
        color: tuple[int, int, int] = EXACT,
        frames: bool = True,
        meshes: Sequence[Mesh] = (),
    ) -> None:
        self.server, self.robot, self.name, self.color = server, robot, name, color
        self.frames = frames
        self.meshes = [
            (m.node, server.scene.add_mesh_simple(
                f"{name}/mesh{k}", m.vertices.astype(np.float32), m.faces.astype(np.uint32),
                color=(190, 190, 200), opacity=0.55,
            ))
            for k, m in enumerate(meshes)
        ]  # fmt: skip
        reach = robot.reach if math.isfinite(robot.reach) else 1.0
        self.radius = min(max(0.012 * reach, 0.006), 0.025)

    def pose(self, joint_positions: np.ndarray, visible: bool = True) -> Any:
        """Draw the robot at ``joint_positions``; its FK frames (batch of one)."""
        robot = self.robot
        frames = forward_kinematics(
            robot, torch.as_tensor(joint_positions[None], dtype=torch.float64)
        )
        points = frames.position[0].numpy()
        parents = robot.parents
        starts = np.where(parents[:, None] >= 0, points[np.maximum(parents, 0)], 0.0)
        segments = np.stack([starts, points], 1)  # (N, 2, 3): each node's incoming link
        keep = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=-1) > 1e-9
        scene = self.server.scene
        if keep.any():
            scene.add_line_segments(
                f"{self.name}/links",
                segments[keep],
                self.color,
                thickness=self.radius,
                visible=visible,
            )
        for node, handle in self.meshes:  # each mesh rides its node's frame
            if node >= 0:
                handle.position = points[node]
                handle.wxyz = _wxyz(frames.rotation[0, node])
        movable = np.flatnonzero(robot.movable)
        scene.add_point_cloud(
            f"{self.name}/joints",
            points[movable] if movable.size else points[:1],
            self.color,
            point_size=2.2 * self.radius,
            point_shape="circle",
            visible=visible,
        )
        if self.frames:
            for k, ee in enumerate(robot.end_effectors):
                scene.add_frame(
                    f"{self.name}/ee{k}",
                    axes_length=4 * self.radius,
                    axes_radius=0.4 * self.radius,
                    wxyz=_wxyz(frames.rotation[0, ee]),
                    position=points[ee],
                    visible=visible,
                )
        return frames


@dataclass
class _Target:
    """A draggable EE target and its handle."""

    handle: Any
    position: np.ndarray
    wxyz: np.ndarray


class Viewer:
    """The state of ``robot-embed view ROBOT``; see the module docstring."""

    def __init__(
        self,
        robot: KinematicTree,
        run: LoadedRun | None = None,
        port: int = 8080,
        host: str = "127.0.0.1",
        samples: int = 8,
        meshes: Sequence[Mesh] = (),
    ) -> None:
        self.robot, self.run, self.samples = robot, run, samples
        if run is not None:
            try:  # a run that does not fit the robot: the exact kinematics alone
                run.forward_kinematics([robot], torch.zeros(1, robot.n_joints))
            except InputError as error:
                _log.warning(f"--run does not fit {printable(robot.name)} ({error}); exact only")
                self.run = None
        self.size = robot.reach  # the scene's framing (the camera, the floor)
        self.server, self.port = scene_server(port, host, self.size)
        self.drawing = RobotDrawing(self.server, robot, "/robot", meshes=meshes)
        self.low, self.high = joint_bounds(robot)
        self.q = np.clip(np.zeros(robot.n_joints), self.low, self.high)
        # A closed chain's passive joints follow its actuated ones: their sliders only show.
        self.passive = passive(robot)
        self.closed = True
        if robot.loops:
            self.q = rest_positions(robot)
        gui = self.server.gui
        self.status = gui.add_markdown(self._title())
        self.sliders = []
        with gui.add_folder("Joints"):
            for j, name in enumerate(robot.dof_names):
                slider = gui.add_slider(
                    printable(name)[:40],
                    float(self.low[j]),
                    float(self.high[j]),
                    float((self.high[j] - self.low[j]) / 1000),
                    float(self.q[j]),
                )
                slider.on_update(lambda _, j=j: self._slid(j))
                slider.disabled = bool(self.passive[j])
                self.sliders.append(slider)
        self.error = gui.add_markdown("")
        self.ik_line = gui.add_markdown("Drag an EE's target: the exact LM solves it.")
        self.ghost_menu = None
        self.ghosts: np.ndarray = np.zeros((0, robot.n_joints))
        if self.run is not None:
            self.ghost_menu = gui.add_dropdown("IK sample", ["none"], initial_value="none")
            self.ghost_menu.on_update(lambda _: self._show_ghost())
            gui.add_markdown(self._neighbours())
        self.residual = math.nan
        self._close()
        frames = self._draw()
        self.targets: list[_Target] = []
        # the aimed EEs get targets; the leaves of loop anchors and mimic drivers none (the
        # loops and couplings place them)
        self.aimed = robot.aimed.tolist()
        for k, ee in enumerate(robot.end_effectors[self.aimed].tolist()):
            position, wxyz = frames.position[0, ee].numpy(), _wxyz(frames.rotation[0, ee])
            handle = self.server.scene.add_transform_controls(
                f"/targets/ee{k}", scale=6 * self.drawing.radius, position=position, wxyz=wxyz
            )
            handle.on_update(lambda _, k=k: self._dragged(k))
            self.targets.append(_Target(handle, position, wxyz))

    # ------------------------------------------------------------------ drawing
    def _title(self) -> str:
        robot = self.robot
        size = f"{robot.n_joints} DOF"
        if robot.loops:
            size = f"{robot.n_joints} joints, mobility {mobility(robot)}"
        return f"**{printable(robot.name)}**: {size}, {len(robot.aimed)} end effector(s)"

    def _neighbours(self) -> str:
        from robot_embed.pretrained import REFERENCES, References

        assert self.run is not None
        path = self.run.path / REFERENCES
        if not path.is_file():
            return "Nearest robots: the run ships no references."
        z = self.run.embed_structure([self.robot]).numpy()[0]
        near = References.read(path).describe(z).removeprefix("; ")
        return f"By structure embedding: {near}"

    def _draw(self) -> Any:
        frames = self.drawing.pose(self.q)
        self.learned_error = (math.nan, math.nan)
        if self.run is not None:
            learned = self.run.forward_kinematics(
                [self.robot], torch.as_tensor(self.q[None]).float()
            )
            ees = self.robot.end_effectors
            k = min(len(ees), learned.position.shape[1])
            exact_p, exact_r = (
                frames.position[0, ees[:k].tolist()],
                frames.rotation[0, ees[:k].tolist()],
            )
            position = learned.position[0, :k].double()
            self.server.scene.add_point_cloud(
                "/learned/ees",
                position.numpy(),
                LEARNED,
                point_size=3 * self.drawing.radius,
                point_shape="diamond",
            )
            mm = float((position - exact_p).norm(dim=-1).max()) * 1e3
            rotation = learned.rotation[0, :k].double()
            deg = math.nan
            if not bool(rotation.isnan().any()):
                relative = rotation.transpose(-1, -2) @ exact_r
                cos = ((relative.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
                deg = math.degrees(float(cos.acos().max()))
            self.learned_error = (mm, deg)
            self.error.content = f"Learned FK (orange) against exact: {mm:.1f} mm, {deg:.1f}°"
        return frames

    def _slid(self, j: int) -> None:
        value = float(self.sliders[j].value)
        # A passive joint is set by the loops; a value this page just set comes back as the
        # slider's echo (rounded to float32): neither moves the pose.
        if self.passive[j] or math.isclose(value, self.q[j], rel_tol=1e-6, abs_tol=1e-7):
            return
        self.q[j] = value
        self._close()
        self._draw()

    def _close(self) -> None:
        """A closed chain's passive joints solved for its actuated ones, warm-started from
        the pose before (the Newton assembly), and their sliders moved to them; a pose that
        cannot close keeps the last one that did, and the page says so."""
        if not self.robot.loops:
            return
        actuated = torch.as_tensor(self.q[None, ~self.passive])
        out = assemble(self.robot, actuated, torch.as_tensor(self.q))
        self.closed = bool(out.assembled[0])
        if self.closed:
            self.q = out.joint_positions[0].numpy().copy()
        self._show_sliders(np.flatnonzero(self.passive))
        self.ik_line.content = (
            "Drag an EE's target: the exact LM solves it."
            if self.closed
            else f"These inputs do not close the loops (residual {float(out.residual[0]):.2g})."
        )

    # ------------------------------------------------------------------ the API
    def set_joint_positions(self, q: Sequence[float]) -> None:
        """Move every joint (clipped to its slider's bounds) and redraw, as the sliders do
        (a closed chain's passive joints then follow its actuated ones)."""
        self.q = np.clip(np.asarray(q, dtype=np.float64), self.low, self.high)
        self._close()
        self._show_sliders(range(len(self.sliders)))
        self._draw()

    def _show_sliders(self, joints: Iterable[int]) -> None:
        """Move the sliders of ``joints`` to the pose."""
        for j in joints:
            self.sliders[j].value = float(self.q[j])

    def set_target(self, k: int, position: Sequence[float], wxyz: Sequence[float]) -> None:
        """Put EE ``k``'s target at a pose and solve it, as dragging its handle does."""
        target = self.targets[k]
        target.handle.position, target.handle.wxyz = tuple(position), tuple(wxyz)
        self._dragged(k)

    def _dragged(self, k: int) -> None:
        target = self.targets[k]
        target.position = np.asarray(target.handle.position, dtype=np.float64)
        target.wxyz = np.asarray(target.handle.wxyz, dtype=np.float64)
        position = torch.as_tensor(np.stack([t.position for t in self.targets]))[None]
        rotation = quaternion_to_matrix(torch.as_tensor(np.stack([t.wxyz for t in self.targets])))
        seed = torch.as_tensor(self.q[None, None])
        result = solve_robots(
            [self.robot], position, rotation[None], seed=seed, end_effectors=self.aimed
        )
        self.residual = float(result.residual[0])
        self.set_joint_positions(result.joint_positions[0, : self.robot.n_joints].numpy())
        solved = "solved" if self.residual <= 1e-6 else "not reached"
        self.ik_line.content = f"Exact IK: {solved} (residual {self.residual:.1e} m)"
        if self.run is not None:
            self._sample(position, rotation[None])

    def _sample(self, position: torch.Tensor, rotation: torch.Tensor) -> None:
        """The model's IK samples for the aimed EEs' targets (``position`` (1, A, 3),
        ``rotation`` (1, A, 3, 3)); it takes every leaf's, so the leaves of loop anchors
        and mimic drivers are aimed where the exact IK put them."""
        assert self.run is not None and self.ghost_menu is not None
        q = torch.as_tensor(self.q[None])
        targets = every_leaf(self.robot, position, rotation, self.aimed, q)
        k = min(self.samples, self.run.hypotheses)
        samples = self.run.sample_ik([self.robot], *targets, k)
        self.ghosts = samples[0, :, : self.robot.n_joints].double().numpy()
        self.ghost_menu.options = ["none", *(f"sample {i + 1}" for i in range(len(self.ghosts)))]
        self._show_ghost()

    def _show_ghost(self) -> None:
        assert self.ghost_menu is not None
        choice = self.ghost_menu.value
        ghost = RobotDrawing(self.server, self.robot, "/ghost", GHOST, frames=False)
        if choice == "none" or not len(self.ghosts):
            ghost.pose(self.q, visible=False)
            return
        ghost.pose(self.ghosts[int(choice.split()[1]) - 1])

    def state(self) -> dict[str, Any]:
        """What the page shows: joint positions, every EE's exact position, the learned
        FK's error (mm, degrees; NaN without a run), the last exact IK residual and the
        number of IK samples."""
        frames = forward_kinematics(self.robot, torch.as_tensor(self.q[None]))
        return {
            "port": self.port,
            "joint_positions": self.q.tolist(),
            "ee_positions": frames.position[0, self.robot.end_effectors.tolist()].tolist(),
            "learned_error_mm": self.learned_error[0],
            "learned_error_deg": self.learned_error[1],
            "ik_residual_m": self.residual,
            "samples": len(self.ghosts),
            "meshes": len(self.drawing.meshes),
            "loops_closed": self.closed,
        }

    def stop(self) -> None:
        self.server.stop()


# ---------------------------------------------------------------------- designs, datasets
DESIGN_FILES = ("best.urdf", "designs.parquet", "targets.csv", "design.json")


class DesignViewer:
    """``robot-embed view --design DIR``: the Pareto front's designs among the task's
    targets, each target's exact IK solution one step of a slider."""

    def __init__(self, folder: Path, port: int = 8080, host: str = "127.0.0.1") -> None:
        import json

        import pyarrow.parquet as pq

        from robot_embed.config.design import DesignConfig
        from robot_embed.design.space import Design, decode
        from robot_embed.kinematics.targets import read_targets, target_tensors

        missing = [name for name in DESIGN_FILES if not (folder / name).is_file()]
        if missing:
            raise InputError(
                f"{folder} is not a design folder: {', '.join(missing)} missing (run "
                "`robot-embed design --out DIR` to make one)"
            )
        values = json.loads((folder / "design.json").read_text())
        config = DesignConfig(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        )
        table = pq.read_table(folder / "designs.parquet").to_pylist()
        front, best = [], -1.0
        for row in sorted(table, key=lambda r: (r["size_m"], -r["reached_fraction"])):
            if row["reached_fraction"] > best:
                front.append(row)
                best = row["reached_fraction"]
        self.designs = [
            decode(config, Design(row["dof"], np.asarray(row["parameters"])), f"design {i}")
            for i, row in enumerate(front)
        ]
        self.rows = front
        self.tolerance = config.tolerance_mm / 1e3
        position, rotation = target_tensors(read_targets(folder / "targets.csv", 1))
        self.position, self.rotation = position, rotation
        self.size = float(position.norm(dim=-1).max())
        self.server, self.port = scene_server(port, host, self.size)
        gui = self.server.gui
        labels = [
            f"{r['dof']} joints, {r['size_m']:.2f} m, {100 * r['reached_fraction']:.0f}% reached"
            for r in front
        ]
        self.menu = gui.add_dropdown("Pareto design", labels, initial_value=labels[-1])
        self.menu.on_update(lambda _: self.show(labels.index(self.menu.value)))
        self.step = gui.add_slider("Target", 0, len(position) - 1, 1, 0)
        self.step.on_update(lambda _: self._pose())
        self.line = gui.add_markdown("")
        self.show(len(front) - 1)

    def show(self, index: int) -> None:
        """Switch to Pareto design ``index`` (the last: the most targets reached)."""
        robot = self.designs[index]
        count = len(self.position)
        result = solve_robots([robot] * count, self.position, self.rotation)  # (T, 1, ...)
        self.index, self.robot = index, robot
        self.solutions = result.joint_positions[:, : robot.n_joints].numpy()
        self.reached = (result.residual <= self.tolerance).numpy()
        points = self.position[:, 0].numpy()
        colors = np.where(self.reached[:, None], REACHED, MISSED).astype(np.uint8)
        self.server.scene.add_point_cloud(
            "/targets", points, colors, point_size=0.03, point_shape="circle"
        )
        self.drawing = RobotDrawing(self.server, robot, "/design")
        self._pose()

    def _pose(self) -> None:
        t = int(self.step.value)
        self.drawing.pose(self.solutions[t])
        state = "reached" if self.reached[t] else "missed"
        self.line.content = (
            f"Target {t + 1} of {len(self.solutions)}: {state}; "
            f"{int(self.reached.sum())} of {len(self.reached)} reached by this design"
        )

    def state(self) -> dict[str, Any]:
        return {
            "port": self.port,
            "design": self.index,
            "designs": len(self.designs),
            "target": int(self.step.value),
            "reached": int(self.reached.sum()),
            "targets": len(self.reached),
        }

    def stop(self) -> None:
        self.server.stop()


class DataViewer:
    """``robot-embed view --data DIR``: pick a robot of the dataset, step through its
    stored poses."""

    def __init__(self, folder: Path, port: int = 8080, host: str = "127.0.0.1") -> None:
        from robot_embed.data import load_dataset

        self.data = load_dataset(folder, dtype=torch.float64)
        reaches = [t.reach for t in self.data.trees if math.isfinite(t.reach)]
        self.size = float(np.median(reaches)) if reaches else 1.0  # a typical robot framed
        self.server, self.port = scene_server(port, host, self.size)
        gui = self.server.gui
        names = [f"{i}: {printable(t.name)}" for i, t in enumerate(self.data.trees)]
        self.menu = gui.add_dropdown("Robot", names, initial_value=names[0])
        self.menu.on_update(lambda _: self.show(names.index(self.menu.value)))
        self.step = gui.add_slider("Pose", 0, 1, 1, 0)
        self.step.on_update(lambda _: self._pose())
        self.line = gui.add_markdown("")
        self.show(0)

    def show(self, structure: int) -> None:
        """Switch to robot ``structure`` of the dataset."""
        self.structure = structure
        self.poses = torch.nonzero(self.data.pose_structure == structure).flatten()
        self.robot = self.data.trees[structure]
        self.drawing = RobotDrawing(self.server, self.robot, "/robot")
        self.step.max = max(1, len(self.poses) - 1)
        self.step.value = 0
        self._pose()

    def _pose(self) -> None:
        t = min(int(self.step.value), len(self.poses) - 1)
        row = int(self.poses[t])
        q = self.data.joint_positions[row, : self.robot.n_joints].numpy()
        self.drawing.pose(q)
        split = "test" if bool(self.data.pose_test[row]) else "train"
        self.line.content = f"Pose {t + 1} of {len(self.poses)} ({split})"

    def state(self) -> dict[str, Any]:
        return {"port": self.port, "robot": self.structure, "poses": len(self.poses)}

    def stop(self) -> None:
        self.server.stop()
