"""The real robots that ship with PyBullet (``pybullet_data``): the test set of the library.

Every file here loads with :func:`~robot_embed.robots.urdf.read_urdf`; the arms, hands and
legged robots among them are held out of every training run and judged zero-shot
(``robot-embed reproduce --preset spatial``); the tests compare FK on all of them with
Pinocchio and PyBullet.
"""

from __future__ import annotations

from pathlib import Path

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
#: The kinds judged as real robots (vehicles and toys are loaded and tested, not judged).
JUDGED = ("arm", "hand", "legged")


def pybullet_data_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


def real_robot_files(kinds: tuple[str, ...] = JUDGED) -> list[Path]:
    """The files of the real robots of ``kinds``, in a fixed order."""
    root = pybullet_data_path()
    return [root / name for kind in kinds for name in REAL_ROBOTS[kind]]


def robot_label(path: str | Path) -> str:
    """A short unique label of a robot file: its folder and stem (``kuka_iiwa/model``)."""
    path = Path(path)
    return f"{path.parent.name}/{path.stem}" if path.parent.name else path.stem
