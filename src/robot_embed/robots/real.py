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


#: The Python packages whose wheels carry real MJCF models (the tests' and benchmarks'
#: MuJoCo robots; installed ``--no-deps`` as data, their code never imported).
MJCF_PACKAGES = ("gymnasium", "dm_control", "robosuite")


def mjcf_model_files(packages: tuple[str, ...] = MJCF_PACKAGES) -> list[Path]:
    """Every ``.xml`` file of the installed ``packages``' wheels (located through
    ``importlib.metadata``, nothing imported), in a fixed order; none if not installed."""
    from importlib import metadata

    files: list[Path] = []
    for package in packages:
        try:
            distribution = metadata.distribution(package)
        except metadata.PackageNotFoundError:
            continue
        names = sorted(str(f) for f in distribution.files or () if str(f).endswith(".xml"))
        files += [Path(str(distribution.locate_file(name))) for name in names]
    return files


def mjcf_label(path: str | Path) -> str:
    """A short label of a wheel's model file: its package and the path below it
    (``robosuite/robots/panda/robot``)."""
    parts = Path(path).with_suffix("").parts
    for package in MJCF_PACKAGES:
        if package in parts:
            rest = [p for p in parts[parts.index(package) + 1 :] if p not in ("models", "assets")]
            return "/".join([package, *rest])
    return robot_label(path)
