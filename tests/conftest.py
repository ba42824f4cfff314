from pathlib import Path

import numpy as np
import pytest

from robot_embed.data import GenerateConfig, generate_dataset
from robot_embed.robots import KinematicTree, planar_tree

TINY = GenerateConfig(joints=(2, 3), robots_per_joint=6, poses_per_robot=40, seed=3)


def branching_tree() -> KinematicTree:
    """A joint with two branches: 0 -> 1 -> {2 -> EE 3, EE 4}."""
    return planar_tree(
        parents=np.array([-1, 0, 1, 2, 1]),
        link_lengths=np.array([0.0, 0.3, 0.2, 0.15, 0.25]),
        joint_lower=np.array([-np.pi, -2.0, -2.5, 0.0, 0.0]),
        joint_upper=np.array([np.pi, 2.0, 2.5, 0.0, 0.0]),
        link_angles=np.array([0.0, 0.0, 0.4, 0.0, -0.6]),
        name="fork",
    )


@pytest.fixture
def fork() -> KinematicTree:
    return branching_tree()


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("data") / "tiny"
    generate_dataset(out, TINY, workers=1)
    return out


@pytest.fixture(scope="session")
def toy_reproduce(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The whole pipeline at its smallest preset, run once for the session."""
    from robot_embed.reproduce import reproduce

    out = tmp_path_factory.mktemp("reproduce") / "toy"
    reproduce("toy", out, seed=0, workers=1)
    return out


def pybullet_data_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


#: Every robot file of pybullet_data with a movable joint: arms, hands (grippers), legged
#: robots, vehicles. The importer loads each; FK is checked against Pinocchio and PyBullet.
REAL_ROBOTS = {
    "arm": [
        "kuka_iiwa/model.urdf",
        "kuka_iiwa/model_for_sdf.urdf",
        "kuka_iiwa/model_free_base.urdf",
        "kuka_iiwa/model_vr_limits.urdf",
        "franka_panda/panda.urdf",
        "xarm/xarm6_robot.urdf",
        "xarm/xarm6_robot_white.urdf",
        "xarm/xarm6_with_gripper.urdf",
        "TwoJointRobot_w_fixedJoints.urdf",
        "TwoJointRobot_wo_fixedJoints.urdf",
        "pendulum5.urdf",
        "cartpole.urdf",
    ],
    "hand": ["pr2_gripper.urdf"],
    "legged": [
        "a1/a1.urdf",
        "aliengo/aliengo.urdf",
        "laikago/laikago.urdf",
        "laikago/laikago_toes.urdf",
        "laikago/laikago_toes_limits.urdf",
        "laikago/laikago_toes_zup.urdf",
        "laikago/laikago_toes_zup_lores.urdf",
        "mini_cheetah/mini_cheetah.urdf",
        "quadruped/microtaur/microtaur.urdf",
        "quadruped/minitaur.urdf",
        "quadruped/minitaur_derpy.urdf",
        "quadruped/minitaur_fixed_knees.urdf",
        "quadruped/minitaur_rainbow_dash.urdf",
        "quadruped/minitaur_rainbow_dash_v1.urdf",
        "quadruped/minitaur_single_motor.urdf",
        "quadruped/minitaur_v1.urdf",
        "quadruped/quadruped.urdf",
        "quadruped/spirit40.urdf",
        "quadruped/spirit40newer.urdf",
        "quadruped/vision60.urdf",
        "biped/biped2d_pybullet.urdf",
    ],
    "other": [
        "r2d2.urdf",
        "racecar/racecar.urdf",
        "racecar/racecar_differential.urdf",
        "bicycle/bike.urdf",
        "differential/diff_ring.urdf",
        "cube_no_rotation.urdf",
        "cube_rotate.urdf",
    ],
}
ALL_REAL_ROBOTS = [path for paths in REAL_ROBOTS.values() for path in paths]
#: Files the importer cannot represent, and the word its one-line refusal must hold.
REFUSED_ROBOTS = {
    "humanoid/humanoid.urdf": "NUL byte",
    "spherical_joint_limit.urdf": "spherical",
    "husky/husky.urdf": "xacro",
    "quadruped/minitaur_fixed_all.urdf": "no movable joint",
    "cube.urdf": "no movable joint",
}
