"""FK and IK throughput: robot-embed against pytorch_kinematics and PyBullet, same inputs.

One process, one torch thread each (the machine's second core stays idle, so no backend
is starved or helped). Every backend gets the same joint positions and the same targets,
and every IK answer is judged by one rule: this library's float64 FK within 1e-6 m (and
1e-6 rad where the orientation is asked) of the target, inside the joint limits.

1. KUKA iiwa (pybullet_data/kuka_iiwa/model.urdf), batch 4096: FK in float32 and float64
   (all link frames); IK of the full pose from random starts.
2. A mixed batch of 1,000 random spatial arms (3-7 joints): ours in one flat batch (FK) or
   one batch per topology (IK); the others loop over the robots.
3. The paper's planar reachers (2-4 joints, 50 robots each): one LM loop with its planar
   kernel (a 2x2 step, :mod:`robot_embed.kinematics.planar_ik`) against the same loop with
   the spatial kernel, on the same targets: why the reachers keep a kernel of their own.
4. MJCF robots, batch 4096: robosuite's Panda and dm_control's CMU humanoid (56 hinges on
   a floating base), the pose of every body and site, ours (float64, one batch) against
   MuJoCo's own ``mj_kinematics`` looped over the batch (MuJoCo has no batched kinematics;
   its ``rollout`` steps the whole dynamics), and the time to read each file.

    python benchmarks/bench_kinematics.py            # about 5 min
    python benchmarks/bench_kinematics.py --quick    # smaller batches, a smoke run
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pybullet
import pybullet_data
import pytorch_kinematics as pk
import torch

from common import best_of
from robot_embed.config.ik import IKConfig
from robot_embed.data.poses import GENERATION_RESTARTS
from robot_embed.kinematics import RobotTable, TreeGroup, flat_forward_kinematics, frame_poses
from robot_embed.kinematics.ik import solve_ik
from robot_embed.kinematics.ik_setup import IKTargets, random_joint_positions, residuals
from robot_embed.kinematics.pybullet_ik import pybullet_client, pybullet_robot, solve_pybullet
from robot_embed.kinematics.table import tree_groups
from robot_embed.robots import (
    KinematicTree,
    qpos_from_joint_positions,
    read_mjcf,
    read_urdf,
    sample_family,
    to_urdf,
)
from robot_embed.robots.mjcf import load_mujoco
from robot_embed.robots.real import mjcf_model_files

#: The exact IK's settings in every row: 6 restarts, as dataset generation uses.
SETTINGS = IKConfig(restarts=GENERATION_RESTARTS)


def judged(
    group: TreeGroup, robot: torch.Tensor, q: torch.Tensor, targets: IKTargets
) -> torch.Tensor:
    """(B,) bool: the answers ``q`` that meet the acceptance rule (our FK, float64)."""
    q = q.double()
    wraps = group.wraps.index_select(0, robot)[:, group.joint_nodes]
    q = torch.where(wraps, torch.remainder(q + torch.pi, 2 * torch.pi) - torch.pi, q)
    position, angle = residuals(group, robot, q, targets)
    inside = group.within_limits(robot, group.node_positions(robot, q))
    return (position <= SETTINGS.tolerance) & (angle <= SETTINGS.angle_tolerance) & inside


def report(name: str, samples: int, seconds: float, solved: float | None = None) -> float:
    rate = samples / seconds
    extra = "" if solved is None else f", solved {solved:6.1%}"
    print(f"  {name:<44} {rate:12,.0f} /s{extra}")
    return rate


def pk_chain(tree: KinematicTree, dtype: torch.dtype) -> pk.SerialChain:
    text = to_urdf(tree).encode()
    ee = f"ee_link_{int(tree.end_effectors[0])}"
    return pk.build_serial_chain_from_urdf(text, ee).to(dtype=dtype)


def pybullet_fk(tree: KinematicTree, q: np.ndarray) -> float:
    """Seconds for PyBullet's FK of every link frame of ``q`` (B, J), one pose at a time."""
    with pybullet_client() as (client, folder), pybullet_robot(tree, client, folder) as body:
        links = list(range(tree.n_nodes))
        start = time.perf_counter()
        for row in q:
            for node, value in zip(tree.joint_nodes, row, strict=True):
                pybullet.resetJointState(body, int(node), float(value), physicsClientId=client)
            pybullet.getLinkStates(
                body, links, computeForwardKinematics=True, physicsClientId=client
            )
        return time.perf_counter() - start


def kuka(batch: int, pybullet_batch: int) -> None:
    tree = read_urdf(f"{pybullet_data.getDataPath()}/kuka_iiwa/model.urdf")
    print(f"KUKA iiwa, {tree.n_joints} joints, batch {batch}")
    for dtype in (torch.float32, torch.float64):
        group = TreeGroup.from_trees([tree], dtype=dtype)
        robot = torch.zeros(batch, dtype=torch.long)
        q = random_joint_positions(group, robot, torch.Generator().manual_seed(0))
        chain = pk_chain(tree, dtype)
        ours = report(
            f"FK {dtype} ours (all frames)",
            batch,
            best_of(lambda g=group, r=robot, x=q: g.fk(r, x)),
        )
        theirs = report(
            f"FK {dtype} pytorch_kinematics (all frames)",
            batch,
            best_of(lambda c=chain, x=q: c.forward_kinematics(x, end_only=False)),
        )
        report(
            f"FK {dtype} pytorch_kinematics (EE only)",
            batch,
            best_of(lambda c=chain, x=q: c.forward_kinematics(x)),
        )
        print(f"  -> ours / pytorch_kinematics: {ours / theirs:.1f}x")
    report(
        "FK PyBullet (float64 inside, one pose a call)",
        pybullet_batch,
        pybullet_fk(tree, q[:pybullet_batch].numpy()),
    )

    group = TreeGroup.from_trees([tree])
    robot = torch.zeros(batch, dtype=torch.long)
    truth = random_joint_positions(group, robot, torch.Generator().manual_seed(1))
    frames = group.fk(robot, truth)[group.end_effectors]
    targets = IKTargets(frames.position, group.end_effectors, frames.rotation)
    print(f"IK of the full pose (position and orientation) at 1e-6, random starts, batch {batch}")
    start = time.perf_counter()
    result = solve_ik(group, robot, targets, torch.Generator().manual_seed(2), SETTINGS)
    seconds = time.perf_counter() - start
    ours = report(
        "IK ours (native LM, restarts)",
        batch,
        seconds,
        float(judged(group, robot, result.joint_positions, targets).double().mean()),
    )
    print(f"  ours: {result.iterations.double().mean():.1f} LM iterations per target on average")
    chain = pk_chain(tree, torch.float64)
    limits = torch.tensor(chain.get_joint_limits(), dtype=torch.float64)
    goal = pk.Transform3d(
        pos=frames.position[:, 0],
        rot=pk.matrix_to_quaternion(frames.rotation[:, 0]),
        dtype=torch.float64,
    )
    pk_rates: list[tuple[float, float]] = []
    for retries, iterations in ((1, 100), (10, 100), (10, 300)):
        ik = pk.PseudoInverseIK(
            chain,
            max_iterations=iterations,
            num_retries=retries,
            joint_limits=limits.T,
            early_stopping_any_converged=True,
            early_stopping_no_improvement="all",
            pos_tolerance=SETTINGS.tolerance,
            rot_tolerance=SETTINGS.angle_tolerance,
            lr=0.5,
        )
        start = time.perf_counter()
        solution = ik.solve(goal)
        seconds = time.perf_counter() - start
        # Each target's first retry that meets the rule, else its first retry.
        candidates = solution.solutions  # (B, retries, J)
        ok = torch.stack(
            [judged(group, robot, candidates[:, k], targets) for k in range(candidates.shape[1])], 1
        )
        share = float(ok.any(1).double().mean())
        name = f"IK pytorch_kinematics ({retries} retries, {iterations} its)"
        pk_rates.append((report(name, batch, seconds, share), share))
    subset = torch.arange(pybullet_batch)
    start = time.perf_counter()
    answer = solve_pybullet(
        group, robot[subset], targets.rows(subset), torch.Generator().manual_seed(3), SETTINGS
    )
    seconds = time.perf_counter() - start
    theirs = report(
        "IK PyBullet (best settings, restarts)",
        pybullet_batch,
        seconds,
        float(judged(group, robot[subset], answer, targets.rows(subset)).double().mean()),
    )
    equal = [rate for rate, share in pk_rates if share >= 0.99]
    versus = f"{ours / max(equal):.1f}x" if equal else "n/a (no setting reached 99%)"
    print(f"  -> ours / pytorch_kinematics at >= 99% solved: {versus}")
    print(f"  -> ours / PyBullet: {ours / theirs:.1f}x")


def mixed(robots: int, per_robot: int) -> None:
    rng = np.random.default_rng(0)
    sizes = rng.integers(3, 8, robots)
    trees = [sample_family("arm", int(n), 1, rng, k)[0] for k, n in enumerate(sizes)]
    table = RobotTable(trees)
    structure = torch.arange(robots).repeat_interleave(per_robot)
    width = table.max_joints
    q = torch.rand(structure.numel(), width, dtype=torch.float64)
    for i, tree in enumerate(trees):  # inside each robot's limits
        rows = structure == i
        lower, upper = tree.joint_lower[tree.joint_nodes], tree.joint_upper[tree.joint_nodes]
        q[rows, : tree.n_joints] = (
            torch.as_tensor(lower) + torch.as_tensor(upper - lower) * q[rows, : tree.n_joints]
        )
    samples = structure.numel()
    print(f"A mixed batch of {robots} random arms (3-7 joints), {per_robot} poses each")

    def ours_fk() -> None:
        flat = table.gather(structure)
        flat_forward_kinematics(flat, flat.node_positions(q))

    ours = report("FK ours (one flat batch)", samples, best_of(ours_fk))
    chains = [pk_chain(t, torch.float64) for t in trees]
    split = [q[structure == i, : t.n_joints] for i, t in enumerate(trees)]
    theirs = report(
        "FK pytorch_kinematics (a loop over robots)",
        samples,
        best_of(
            lambda: [
                c.forward_kinematics(x, end_only=False) for c, x in zip(chains, split, strict=True)
            ],
            1,
        ),
    )
    few = min(robots, 100)
    seconds = sum(pybullet_fk(trees[i], split[i].numpy()) for i in range(few))
    report("FK PyBullet (a loop over robots)", few * per_robot, seconds)
    print(f"  -> ours / pytorch_kinematics: {ours / theirs:.1f}x")

    print("IK of the EE position at 1e-6 on the same mixed robots")
    start = time.perf_counter()
    solved = 0
    for members, group in tree_groups(trees):
        robot = torch.arange(len(members)).repeat_interleave(per_robot)
        truth = random_joint_positions(group, robot, torch.Generator().manual_seed(4))
        targets = IKTargets(
            group.fk(robot, truth)[group.end_effectors].position, group.end_effectors
        )
        result = solve_ik(group, robot, targets, torch.Generator().manual_seed(5), SETTINGS)
        solved += int(judged(group, robot, result.joint_positions, targets).sum())
    seconds = time.perf_counter() - start
    ours = report("IK ours (one batch per topology)", samples, seconds, solved / samples)
    start = time.perf_counter()
    solved = 0
    for i in range(few):
        group = TreeGroup.from_trees([trees[i]])
        robot = torch.zeros(per_robot, dtype=torch.long)
        truth = random_joint_positions(group, robot, torch.Generator().manual_seed(4))
        targets = IKTargets(
            group.fk(robot, truth)[group.end_effectors].position, group.end_effectors
        )
        answer = solve_pybullet(group, robot, targets, torch.Generator().manual_seed(5), SETTINGS)
        solved += int(judged(group, robot, answer, targets).sum())
    seconds = time.perf_counter() - start
    theirs = report(
        "IK PyBullet (a loop over robots)", few * per_robot, seconds, solved / (few * per_robot)
    )
    print(f"  -> ours / PyBullet: {ours / theirs:.1f}x")


#: The MJCF rows' robots: (label, the file's path inside its wheel).
MJCF_ROBOTS = (
    ("robosuite Panda", "robosuite/models/assets/robots/panda/robot.xml"),
    ("dm_control CMU humanoid", "dm_control/suite/humanoid_CMU.xml"),
)


def mjcf(batch: int) -> None:
    import mujoco

    files = {str(path).split("site-packages/")[-1]: path for path in mjcf_model_files()}
    for label, name in MJCF_ROBOTS:
        if name not in files:
            print(f"{label}: its wheel is not installed (make setup installs it); skipped")
            continue
        path = files[name]
        read = best_of(lambda path=path: read_mjcf(path))
        tree, model = read_mjcf(path), load_mujoco(path)
        rng = np.random.default_rng(0)
        joints = tree.joint_nodes
        low = np.clip(tree.joint_lower[joints], -np.pi, np.pi)
        high = np.clip(tree.joint_upper[joints], -np.pi, np.pi)
        q = low + (high - low) * rng.random((batch, joints.size))
        qpos = qpos_from_joint_positions(tree, q)
        q_torch = torch.as_tensor(q)
        frames = tree.source.frame_names
        print(f"{label} ({tree.n_joints} DOF, {len(frames)} bodies and sites, nq {model.nq}):")
        print(f"  read the file (read_mjcf)                     {read * 1e3:9.1f} ms")
        ours = report(
            "FK ours, every body and site, float64",
            batch,
            best_of(lambda q_torch=q_torch, tree=tree: frame_poses(tree, q_torch)),
        )
        data = mujoco.MjData(model)

        def loop(model: object = model, data: object = data, qpos: np.ndarray = qpos) -> None:
            for row in qpos:
                data.qpos[:] = row
                mujoco.mj_kinematics(model, data)

        theirs = report("FK MuJoCo mj_kinematics (a loop over poses)", batch, best_of(loop))
        print(f"  -> ours / MuJoCo: {ours / theirs:.1f}x")


def reachers(robots: int, per_robot: int) -> None:
    """The paper's reachers' IK: the planar kernel against the spatial one (same loop,
    same targets)."""
    from robot_embed.data.poses import sample_targets
    from robot_embed.kinematics.ik_setup import planar_targets
    from robot_embed.kinematics.planar_ik import PlanarSolver, workspace_radii
    from robot_embed.kinematics.spatial_ik import SpatialSolver, solve_spatial
    from robot_embed.robots.families import sample_reachers

    print(f"Planar reachers, {robots} robots x {per_robot} targets per joint count")
    for joints in (2, 3, 4):
        trees = sample_reachers(joints, robots, np.random.default_rng(joints), (0.1, 0.4), 3.0)
        group = TreeGroup.from_trees(trees)
        generator = torch.Generator().manual_seed(0)
        inner, outer = workspace_radii(group, generator)
        robot = torch.arange(robots).repeat_interleave(per_robot)
        planar = sample_targets(inner[robot], outer[robot], generator).double()
        targets = planar_targets(group, planar)
        rates = []
        for name, kernel in (("planar kernel", PlanarSolver), ("spatial kernel", SpatialSolver)):

            def solve(
                kernel: type[SpatialSolver] = kernel,
                group: TreeGroup = group,
                robot: torch.Tensor = robot,
                targets: IKTargets = targets,
            ) -> torch.Tensor:
                generator = torch.Generator().manual_seed(1)
                return solve_spatial(group, robot, targets, generator, SETTINGS, None, kernel)[0]

            solved = float(judged(group, robot, solve(), targets).double().mean())
            rates.append(report(f"{joints} joints, {name}", robot.numel(), best_of(solve), solved))
        print(f"  -> planar / spatial: {rates[0] / rates[1]:.1f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small batches: a smoke run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    batch = 128 if args.quick else 4096
    kuka(batch, 64 if args.quick else 512)
    mixed(20 if args.quick else 1000, 4)
    reachers(10 if args.quick else 50, 20 if args.quick else 200)
    mjcf(64 if args.quick else batch)


if __name__ == "__main__":
    main()
