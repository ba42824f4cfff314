import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from robot_embed.config.models import EncoderConfig
from robot_embed.config.training import RunConfig
from robot_embed.data import GenerateConfig, generate_dataset
from robot_embed.data.schema import read_manifest
from robot_embed.design import embedding
from robot_embed.robots import KinematicTree, planar_tree
from robot_embed.robots.real import REAL_ROBOTS, pybullet_data_path
from robot_embed.training import train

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


def random_positions(robot: KinematicTree, count: int, rng: np.random.Generator) -> torch.Tensor:
    """(count, J) joint positions drawn inside the limits (unlimited ones within ±2.5)."""
    joints = robot.joint_nodes
    lower = np.clip(robot.joint_lower[joints], -2.5, 2.5)
    upper = np.clip(robot.joint_upper[joints], -2.5, 2.5)
    return torch.as_tensor(lower + (upper - lower) * rng.random((count, joints.size)))


@pytest.fixture(autouse=True)
def small_design_space_training(monkeypatch):
    """The design search's embedding method trains its encoder-decoder on a few designs for
    a few steps: what the search and CLI tests check does not depend on how well it
    reconstructs (tests/design/test_embedding.py trains it for real)."""
    monkeypatch.setattr(embedding, "TRAIN_DESIGNS", 64)
    monkeypatch.setattr(embedding, "TRAIN_STEPS", 10)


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


#: Random spatial robots of every family (arms, hands, legged), a few of each size.
SPATIAL_TINY = GenerateConfig(family="spatial", robots_per_joint=2, poses_per_robot=40, seed=5)


@pytest.fixture(scope="session")
def spatial_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("data") / "spatial"
    generate_dataset(out, SPATIAL_TINY, workers=1)
    return out


def spatial_config(data: Path, kind: str = "tree", **changes: object) -> RunConfig:
    """A multi-task run of spatial features on ``data``, a few steps long."""
    nodes = int(read_manifest(data)["max_nodes"])
    encoder = EncoderConfig(kind=kind, features="spatial", hidden_dim=16, max_nodes=nodes)
    config = RunConfig(
        stage="train",
        data=str(data),
        structure=encoder,
        pose=dataclasses.replace(encoder, target="pose"),
        steps=6,
        batch_size=32,
        eval_samples=32,
        ik_loss="both",
        max_end_effectors=4,
    )
    return dataclasses.replace(config, **changes)


@pytest.fixture(scope="session")
def spatial_runs(tmp_path_factory: pytest.TempPathFactory, spatial_dataset: Path) -> Path:
    """A tree and an MLP multi-task run on the spatial dataset (trained a few steps), and
    a tree run answering 4 IK hypotheses per target (``mixture``)."""
    root = tmp_path_factory.mktemp("spatial_runs")
    for kind in ("tree", "mlp"):
        train(spatial_config(spatial_dataset, kind), root / kind, progress=False)
    mixture = spatial_config(spatial_dataset, "tree", ik_hypotheses=4)
    train(mixture, root / "mixture", progress=False)
    return root


__all__ = ["REAL_ROBOTS", "pybullet_data_path"]
ALL_REAL_ROBOTS = [path for paths in REAL_ROBOTS.values() for path in paths]
#: Files the importer cannot represent, and the word its one-line refusal must hold.
REFUSED_ROBOTS = {
    "humanoid/humanoid.urdf": "NUL byte",
    "spherical_joint_limit.urdf": "spherical",
    "husky/husky.urdf": "xacro",
    "quadruped/minitaur_fixed_all.urdf": "no movable joint",
    "cube.urdf": "no movable joint",
}


def hinge_chain(joints: dict[str, str], rest: str, tip: str = "") -> str:
    """MJCF of a planar chain of hinges about z, each body 0.1 m along x from its parent's:
    ``joints`` each hinge's name and further attributes, ``tip`` what the last body holds,
    ``rest`` what follows the world body (tendons, equalities, actuators)."""
    bodies = "".join(
        f'<body name="b{k}" pos="{0.1 if k else 0} 0 0"><joint name="{name}" axis="0 0 1" '
        f"{attributes}/><geom/>"
        for k, (name, attributes) in enumerate(joints.items())
    )
    return (
        '<mujoco><compiler angle="radian"/><default><geom type="capsule" size="0.01" '
        'fromto="0 0 0 0.1 0 0"/></default><worldbody>'
        f"{bodies}{tip}{'</body>' * len(joints)}</worldbody>{rest}</mujoco>"
    )


#: A planar leg of five hinges whose couplings hold fixed tendons over several joints, as
#: dm_control's quadruped does (``pitch + knee + ankle`` held): ``s`` over j2, j3, j4 held,
#: ``p`` (j1, j5) a linear function of ``q`` (j2, j3); a motor on j1 and two tendon
#: actuators as the quadruped's ``lift`` and ``extend``: mobility 3, three actuators.
TENDON_TERMS = hinge_chain(
    {
        "j1": 'range="-1 1" ref="0.2"',
        "j2": 'range="-1 1" ref="-0.1"',
        "j3": 'range="-1 1"',
        "j4": 'range="-2 2"',
        "j5": 'range="-2 2"',
    },
    """<tendon><fixed name="s"><joint joint="j2" coef=".3"/><joint joint="j3" coef=".4"/>
      <joint joint="j4" coef=".3"/></fixed>
    <fixed name="p"><joint joint="j1" coef="0.5"/><joint joint="j5" coef="1"/></fixed>
    <fixed name="q"><joint joint="j2" coef="0.7"/><joint joint="j3" coef="-0.4"/></fixed>
    <fixed name="lift"><joint joint="j2" coef=".5"/><joint joint="j4" coef="-.5"/></fixed>
    <fixed name="extend"><joint joint="j2" coef=".25"/><joint joint="j3" coef="-.5"/>
      <joint joint="j4" coef=".25"/></fixed></tendon>
  <equality><tendon name="sum" tendon1="s"/>
    <tendon name="linear" tendon1="p" tendon2="q" polycoef="0.1 0.8 0 0 0"/></equality>
  <actuator><motor joint="j1"/><motor tendon="lift"/><motor tendon="extend"/></actuator>""",
    '<body name="toe" pos="0.1 0 0"/>',
)
