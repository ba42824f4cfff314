"""Closed-chain robot families, written as MJCF and read by :func:`~.mjcf.parse_mjcf`.

Each family is a function of its dimensions that returns MuJoCo XML: the spanning tree as
bodies and joints, each loop as an ``equality connect`` between two sites, the inputs as
actuators. So one reader gives the tree its :class:`~.tree.Loop` closures and actuated
joints, and MuJoCo itself checks every family (its constraint residual ``efc_pos`` is zero
at the poses :func:`robot_embed.kinematics.loops.assemble` returns). The bodies are drawn
at an assembled rest pose (every joint at 0): the loops close there, so the Newton
assembly starts on the branch a real mechanism is built on.

:data:`RANGES` holds each family's dimension ranges for :func:`sample`, chosen to span real
designs of the kind (named beside each); the families:

- :func:`four_bar`: a crank-rocker (Grashof: shortest + longest ≤ the other two), the
  crank driven, a coupler point as the EE;
- :func:`five_bar`: the planar five-bar of pick-and-place and drawing robots (two cranks
  at two ground pivots, the distal links meeting at the EE);
- :func:`delta`: Clavel's delta robot (three arms; each parallelogram as a rod with a
  universal joint at the elbow and a ball at the platform, the platform's translation as
  three passive slides, as the parallelograms keep it parallel to the base);
- :func:`stewart`: a 6-UPS Gough–Stewart platform (legs with universal joints at the base,
  prismatic actuators, balls at the platform; the platform's pose as six passive joints);
- :func:`biped_leg`: a Cassie-style leg in its sagittal plane (hip and knee motors, a rod
  from the thigh to the heel that sets the ankle, a foot crank and plantar rod that set
  the toe);
- :func:`parallel_gripper`: a two-finger parallel gripper (each finger a parallelogram of
  a driver and a follower link, the left driver coupled to the right, one input).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from robot_embed.errors import InputError
from robot_embed.robots.mjcf import parse_mjcf
from robot_embed.robots.tree import KinematicTree


def _v(*values: float) -> str:
    return " ".join(repr(round(float(v), 12) + 0.0) for v in values)


def _xml(
    name: str, bodies: str, loops: list[tuple[str, str]], actuated: list[str], extra: str = ""
) -> str:
    connects = "\n".join(f'    <connect site1="{a}" site2="{b}"/>' for a, b in loops)
    motors = "\n".join(f'    <motor joint="{j}"/>' for j in actuated)
    return f"""<mujoco model="{name}">
  <compiler angle="radian" autolimits="true"/>
  <default><geom type="capsule" size="0.008"/><site size="0.004"/></default>
  <worldbody>
{bodies}
  </worldbody>
  <equality>
{connects}
{extra}
  </equality>
  <actuator>
{motors}
  </actuator>
</mujoco>
"""


def _circle_meet(p: np.ndarray, r1: float, q: np.ndarray, r2: float, sign: float) -> np.ndarray:
    """The point at distance r1 from p and r2 from q (2-D), on the side ``sign`` of p→q."""
    d = float(np.linalg.norm(q - p))
    if d > r1 + r2 or d < abs(r1 - r2) or d == 0:
        raise InputError(f"links of {r1:.3g} m and {r2:.3g} m cannot meet across {d:.3g} m")
    along = (r1 * r1 - r2 * r2 + d * d) / (2 * d)
    h = math.sqrt(max(r1 * r1 - along * along, 0.0))
    u = (q - p) / d
    return p + along * u + sign * h * np.array([-u[1], u[0]])


def _angle(v: np.ndarray) -> float:
    return math.atan2(float(v[1]), float(v[0]))


def four_bar(
    crank: float,
    coupler: float,
    rocker: float,
    ground: float,
    rest_angle: float = math.pi / 2,
    point: tuple[float, float] = (0.5, 0.2),
) -> str:
    """A planar four-bar in the xy-plane: ground pivots at (0, 0) (the driven crank) and
    (``ground``, 0) (the rocker); lengths in metres; drawn with the crank at
    ``rest_angle``, the coupler above the ground line. The EE is a coupler point at
    ``point`` (along the coupler, and across it, as fractions of its length)."""
    a, b, c, d = crank, coupler, rocker, ground
    elbow = np.array([a * math.cos(rest_angle), a * math.sin(rest_angle)])
    tip = _circle_meet(elbow, b, np.array([d, 0.0]), c, 1.0)
    t2, t3, t4 = rest_angle, _angle(tip - elbow), _angle(tip - np.array([d, 0.0]))
    ux, uy = point[0] * b, point[1] * b
    bodies = f"""    <body name="crank" euler="0 0 {_v(t2)}">
      <joint name="crank" type="hinge" axis="0 0 1"/>
      <geom fromto="0 0 0 {_v(a)} 0 0"/>
      <body name="coupler" pos="{_v(a)} 0 0" euler="0 0 {_v(t3 - t2)}">
        <joint name="coupler" type="hinge" axis="0 0 1"/>
        <geom fromto="0 0 0 {_v(b)} 0 0"/>
        <site name="coupler_end" pos="{_v(b)} 0 0"/>
        <site name="coupler_point" pos="{_v(ux, uy)} 0"/>
      </body>
    </body>
    <body name="rocker" pos="{_v(d)} 0 0" euler="0 0 {_v(t4)}">
      <joint name="rocker" type="hinge" axis="0 0 1"/>
      <geom fromto="0 0 0 {_v(c)} 0 0"/>
      <site name="rocker_end" pos="{_v(c)} 0 0"/>
    </body>"""
    return _xml("four_bar", bodies, [("coupler_end", "rocker_end")], ["crank"])


def five_bar(proximal: float, distal: float, ground: float) -> str:
    """A symmetric planar five-bar: cranks of length ``proximal`` at (0, 0) and
    (``ground``, 0), distal links of length ``distal`` meeting at the EE above the base."""
    a, b, d = proximal, distal, ground
    left, right = np.array([0.0, 0.0]), np.array([d, 0.0])
    e1 = left + a * np.array([math.cos(2.0), math.sin(2.0)])
    e2 = right + a * np.array([math.cos(math.pi - 2.0), math.sin(math.pi - 2.0)])
    tip = _circle_meet(e1, b, e2, b, 1.0)

    def arm(side: str, base: np.ndarray, elbow: np.ndarray) -> str:
        t1, t2 = _angle(elbow - base), _angle(tip - elbow)
        site = "ee" if side == "left" else "right_end"
        return f"""    <body name="{side}_crank" pos="{_v(*base)} 0" euler="0 0 {_v(t1)}">
      <joint name="{side}_crank" type="hinge" axis="0 0 1"/>
      <geom fromto="0 0 0 {_v(a)} 0 0"/>
      <body name="{side}_distal" pos="{_v(a)} 0 0" euler="0 0 {_v(t2 - t1)}">
        <joint name="{side}_elbow" type="hinge" axis="0 0 1"/>
        <geom fromto="0 0 0 {_v(b)} 0 0"/>
        <site name="{site}" pos="{_v(b)} 0 0"/>
      </body>
    </body>"""

    bodies = arm("left", left, e1) + "\n" + arm("right", right, e2)
    return _xml("five_bar", bodies, [("right_end", "ee")], ["left_crank", "right_crank"])


def delta(base_radius: float, platform_radius: float, upper: float, lower: float) -> str:
    """Clavel's delta: three arms at 120°, each an upper arm of length ``upper`` turning
    about the tangent at ``base_radius`` (0 = horizontal, positive down), a rod of length
    ``lower`` to the platform point at ``platform_radius``; the platform hangs below."""
    reach = base_radius + upper - platform_radius
    if lower <= abs(reach):
        raise InputError(f"a delta's rods ({lower} m) must be longer than {abs(reach):.3g} m")
    height = math.sqrt(lower * lower - reach * reach)
    parts = [
        f"""    <body name="platform" pos="0 0 {_v(-height)}">
      <joint name="platform_x" type="slide" axis="1 0 0"/>
      <joint name="platform_y" type="slide" axis="0 1 0"/>
      <joint name="platform_z" type="slide" axis="0 0 1"/>
      <geom type="cylinder" size="{_v(platform_radius)} 0.005"/>
      <site name="ee" pos="0 0 -0.02"/>"""
    ]
    for k in range(3):
        phi = 2 * math.pi * k / 3
        u = np.array([math.cos(phi), math.sin(phi), 0.0])
        parts.append(f'      <site name="platform_{k}" pos="{_v(*(platform_radius * u))}"/>')
    parts.append("    </body>")
    tilt = math.atan2(height, reach)  # the rod's angle below the horizontal
    for k in range(3):
        phi = 2 * math.pi * k / 3
        pos = base_radius * np.array([math.cos(phi), math.sin(phi), 0.0])
        parts.append(f"""    <body name="upper_{k}" pos="{_v(*pos)}" euler="0 0 {_v(phi)}">
      <joint name="motor_{k}" type="hinge" axis="0 1 0" range="-1.2 1.5"/>
      <geom fromto="0 0 0 {_v(upper)} 0 0"/>
      <body name="rod_{k}" pos="{_v(upper)} 0 0" euler="0 {_v(-tilt)} 0">
        <joint name="elbow_{k}_a" type="hinge" axis="0 1 0"/>
        <joint name="elbow_{k}_b" type="hinge" axis="0 0 1"/>
        <geom fromto="0 0 0 {_v(-lower)} 0 0"/>
        <site name="rod_end_{k}" pos="{_v(-lower)} 0 0"/>
      </body>
    </body>""")
    loops = [(f"rod_end_{k}", f"platform_{k}") for k in range(3)]
    return _xml("delta", "\n".join(parts), loops, [f"motor_{k}" for k in range(3)])


def stewart(base_radius: float, platform_radius: float, height: float, stroke: float = 0.15) -> str:
    """A 6-UPS Gough–Stewart platform: base joints in pairs at ``base_radius`` (pairs at
    0°, 120°, 240° ± 15°), platform joints at ``platform_radius`` (pairs at 60°, 180°,
    300° ± 15°), the platform ``height`` above the base at rest; prismatic legs of
    ``stroke`` metres either way."""

    def points(radius: float, centre: float) -> list[np.ndarray]:
        out = []
        for k in range(3):
            for s in (-1, 1):
                a = math.radians(centre + 120 * k + 15 * s)
                out.append(radius * np.array([math.cos(a), math.sin(a), 0.0]))
        return out

    base = points(base_radius, 0.0)
    top = [p + np.array([0.0, 0.0, height]) for p in points(platform_radius, 60.0)]
    top = top[-1:] + top[:-1]  # each base joint's leg goes to the nearer platform joint
    parts = [
        f"""    <body name="platform" pos="0 0 {_v(height)}">
      <joint name="platform_x" type="slide" axis="1 0 0"/>
      <joint name="platform_y" type="slide" axis="0 1 0"/>
      <joint name="platform_z" type="slide" axis="0 0 1"/>
      <joint name="platform_roll" type="hinge" axis="1 0 0"/>
      <joint name="platform_pitch" type="hinge" axis="0 1 0"/>
      <joint name="platform_yaw" type="hinge" axis="0 0 1"/>
      <geom type="cylinder" size="{_v(platform_radius)} 0.005"/>
      <site name="ee" pos="0 0 0.02"/>"""
    ]
    for k, p in enumerate(top):
        parts.append(f'      <site name="platform_{k}" pos="{_v(p[0], p[1], 0.0)}"/>')
    parts.append("    </body>")
    for k, (b, t) in enumerate(zip(base, top, strict=True)):
        axis = (t - b) / np.linalg.norm(t - b)
        length = float(np.linalg.norm(t - b))
        parts.append(f"""    <body name="leg_{k}" pos="{_v(*b)}" zaxis="{_v(*axis)}">
      <joint name="leg_{k}_a" type="hinge" axis="1 0 0"/>
      <joint name="leg_{k}_b" type="hinge" axis="0 1 0"/>
      <geom fromto="0 0 0 0 0 {_v(length * 0.5)}"/>
      <body name="piston_{k}">
        <joint name="leg_{k}" type="slide" axis="0 0 1" range="{_v(-stroke, stroke)}"/>
        <geom fromto="0 0 {_v(length * 0.5)} 0 0 {_v(length)}"/>
        <site name="leg_end_{k}" pos="0 0 {_v(length)}"/>
      </body>
    </body>""")
    loops = [(f"leg_end_{k}", f"platform_{k}") for k in range(6)]
    return _xml("stewart", "\n".join(parts), loops, [f"leg_{k}" for k in range(6)])


def biped_leg(thigh: float, shin: float, tarsus: float, foot: float) -> str:
    """A Cassie-style leg in the xz-plane, hanging straight down at rest (hinges about y):
    hip and knee motors; a rod from the thigh to the heel behind the ankle closes the knee–
    ankle loop (the ankle follows the knee); a crank on the tarsus with a plantar rod to
    the foot closes the toe loop (the toe motor drives the crank)."""
    # The rods run in planes beside the leg's (4 cm to either side), as Cassie's do: they
    # pass the thigh, shin and tarsus without touching them.
    heel = np.array([-0.06, 0.04, -(thigh + shin) + 0.04])  # on the tarsus, behind the ankle
    rod_top = np.array([-0.05, 0.04, -0.12])  # on the thigh
    crank_pivot = np.array([0.03, -0.04, -(thigh + shin) - 0.05])
    crank_end = crank_pivot + np.array([0.05, 0.0, 0.0])
    toe = np.array([0.0, 0.0, -(thigh + shin + tarsus)])
    foot_point = toe + np.array([0.05, -0.04, 0.0])
    ankle_z = -(thigh + shin)

    def rel(p: np.ndarray, origin: np.ndarray) -> str:
        return _v(*(p - origin))

    bodies = f"""    <body name="thigh">
      <joint name="hip" type="hinge" axis="0 1 0" range="-1 1"/>
      <geom fromto="0 0 0 0 0 {_v(-thigh)}"/>
      <body name="achilles_rod" pos="{_v(*rod_top)}">
        <joint name="achilles_top" type="hinge" axis="0 1 0"/>
        <geom fromto="0 0 0 {rel(heel, rod_top)}"/>
        <site name="rod_end" pos="{rel(heel, rod_top)}"/>
      </body>
      <body name="shin" pos="0 0 {_v(-thigh)}">
        <joint name="knee" type="hinge" axis="0 1 0" range="-1.6 0"/>
        <geom fromto="0 0 0 0 0 {_v(-shin)}"/>
        <body name="tarsus" pos="0 0 {_v(-shin)}">
          <joint name="ankle" type="hinge" axis="0 1 0"/>
          <geom fromto="0 0 0 0 0 {_v(-tarsus)}"/>
          <site name="heel" pos="{rel(heel, np.array([0, 0, ankle_z]))}"/>
          <body name="foot_crank" pos="{rel(crank_pivot, np.array([0, 0, ankle_z]))}">
            <joint name="toe_motor" type="hinge" axis="0 1 0" range="-0.8 0.8"/>
            <geom fromto="0 0 0 {rel(crank_end, crank_pivot)}"/>
            <body name="plantar_rod" pos="{rel(crank_end, crank_pivot)}">
              <joint name="plantar_top" type="hinge" axis="0 1 0"/>
              <geom fromto="0 0 0 {rel(foot_point, crank_end)}"/>
              <site name="plantar_end" pos="{rel(foot_point, crank_end)}"/>
            </body>
          </body>
          <body name="foot" pos="0 0 {_v(-tarsus)}">
            <joint name="toe" type="hinge" axis="0 1 0"/>
            <geom fromto="{_v(-foot / 2)} 0 0 {_v(foot / 2)} 0 0"/>
            <site name="foot_point" pos="{rel(foot_point, toe)}"/>
            <site name="ee" pos="{_v(foot / 2)} 0 0"/>
          </body>
        </body>
      </body>
    </body>"""
    loops = [("rod_end", "heel"), ("plantar_end", "foot_point")]
    return _xml("biped_leg", bodies, loops, ["hip", "knee", "toe_motor"])


def parallel_gripper(driver: float, spacing: float, palm: float) -> str:
    """A two-finger parallel gripper in the xz-plane: each finger a parallelogram (a
    driver and a follower link of length ``driver``, pivots ``spacing`` apart, ``palm``
    from the centre), so the finger pads stay upright; the left driver follows the right
    (an ``equality joint``), one input."""
    parts = []
    for side, s in (("right", 1.0), ("left", -1.0)):
        x = s * palm
        for link, dz in (("driver", 0.0), ("follower", -spacing)):
            pad = ""
            if link == "driver":
                pad = f"""
        <body name="{side}_pad" pos="0 0 {_v(driver)}">
          <joint name="{side}_pad" type="hinge" axis="0 1 0"/>
          <geom fromto="0 0 0 0 0 0.04"/>
          <site name="{side}_pad_low" pos="{_v(s * spacing)} 0 0"/>
          <site name="{side}_tip" pos="0 0 0.04"/>
        </body>"""
            end = f'\n        <site name="{side}_follower_end" pos="0 0 {_v(driver)}"/>'
            pivot = x + (s * spacing if dz else 0.0)
            parts.append(f"""    <body name="{side}_{link}" pos="{_v(pivot)} 0 0">
      <joint name="{side}_{link}" type="hinge" axis="0 1 0" range="-0.8 0.8"/>
      <geom fromto="0 0 0 0 0 {_v(driver)}"/>{pad if link == "driver" else end}
    </body>""")
    loops = [(f"{side}_pad_low", f"{side}_follower_end") for side in ("right", "left")]
    extra = '    <joint joint1="left_driver" joint2="right_driver" polycoef="0 -1 0 0 0"/>'
    return _xml("parallel_gripper", "\n".join(parts), loops, ["right_driver"], extra)


#: Each family's builder and the ranges of its dimensions (metres), for :func:`sample`.
RANGES: dict[str, tuple[Callable[..., str], dict[str, tuple[float, float]]]] = {
    # crank-rockers of walking and wiper linkages: a short crank, the rest 2-4x it
    "four_bar": (
        four_bar,
        {
            "crank": (0.04, 0.08),
            "coupler": (0.25, 0.35),
            "rocker": (0.2, 0.3),
            "ground": (0.25, 0.35),
        },
    ),
    # desktop five-bars (e.g. the DexTAR, 0.2-0.3 m links)
    "five_bar": (five_bar, {"proximal": (0.15, 0.3), "distal": (0.25, 0.4), "ground": (0.1, 0.25)}),
    # pick-and-place deltas (ABB IRB 360 and Omron Quattro: 0.2-0.4 m upper arms, 0.6-1 m rods)
    "delta": (
        delta,
        {
            "base_radius": (0.1, 0.25),
            "platform_radius": (0.03, 0.07),
            "upper": (0.2, 0.4),
            "lower": (0.6, 1.0),
        },
    ),
    # hexapods of motion simulators and positioners (PI H-series, 0.1-0.5 m radii)
    "stewart": (
        stewart,
        {"base_radius": (0.2, 0.5), "platform_radius": (0.1, 0.3), "height": (0.3, 0.6)},
    ),
    # Cassie: 0.5 m thigh and shin, a 0.1 m tarsus and foot
    "biped_leg": (
        biped_leg,
        {"thigh": (0.4, 0.55), "shin": (0.4, 0.55), "tarsus": (0.08, 0.15), "foot": (0.12, 0.2)},
    ),
    # 2F-85-like grippers: 0.05-0.06 m drivers, 0.04 m palms
    "parallel_gripper": (
        parallel_gripper,
        {"driver": (0.04, 0.07), "spacing": (0.01, 0.02), "palm": (0.02, 0.05)},
    ),
}


def sample(family: str, rng: np.random.Generator) -> KinematicTree:
    """A robot of ``family`` with its dimensions uniform in :data:`RANGES`."""
    if family not in RANGES:
        raise InputError(f"unknown closed-chain family {family!r}; choose from {sorted(RANGES)}")
    build, ranges = RANGES[family]
    values = {k: float(rng.uniform(*r)) for k, r in ranges.items()}
    return parse_mjcf(build(**values), source=family, end_effectors=_EES[family])


_EES = {
    "four_bar": ("coupler_point",),
    "five_bar": ("ee",),
    "delta": ("ee",),
    "stewart": ("ee",),
    "biped_leg": ("ee",),
    "parallel_gripper": ("right_tip", "left_tip"),
}
