"""MJCF of the M113-class tracked vehicle with its 4-DOF arm on flat ground.

Track model: each track is represented by its five road wheels. A road wheel is a cylinder of the
road-wheel radius plus the shoe height (0.365 m), as wide as a shoe (0.379 m), so the chassis origin
rides 0.58 m above the ground as in Chrono. Each wheel hangs on a vertical slide joint (the torsion-bar
suspension as a linear wheel rate k/L², damping c/L², per-wheel springref carrying the static load at
the design height) and turns on a spin hinge. The spin hinges of one side are coupled by joint
equality constraints (q_k = q_1), so the side turns as one belt; the wheels carry the shoe mass, and
their spin inertia includes the belt's (a ring of the contact radius). Sprockets, idlers, trailing
arms and the upper track run are welded to the hull (their masses count, their geoms are visual
only): the sprocket speed and torque are the road wheels' scaled by the belt ratio R_contact / r_sprocket.

Ground contact: MuJoCo's soft contact gives the normal force of each tread (condim 1, frictionless);
the simulator applies the tangential track-ground force itself, an isotropic shear law that saturates
at μ 0.8 in every direction (`M113.shear_force`), so skid steering has to overcome lateral friction
as high as the longitudinal one, like a real track. MuJoCo's own Coulomb friction is not used: with
ten sticking point contacts the hull could not yaw at all unless the inner track was nearly stopped
(yaw rate ≈ 0.001 rad/s at steering 0.6 and full throttle), because a sticking point contact resists
sideways motion up to μN whatever its longitudinal slip; a real track slips under every thrust and
its lateral resistance falls with the turn radius.

Contact bits: the ground (contype 1, conaffinity 3) collides with the treads and the hull (contype 1)
and with the arm links (contype 2, conaffinity 1, from `plugins.tracked.arm`); the arm links also
collide with the hull and the treads. Treads never collide with each other (conaffinity 0).

Modes: "drive" puts the chassis on a free joint and mounts the arm fixed at HOME (mass only, no
collision); "reach" fixes the chassis to the world at its design ride height (no track joints) and
gives the arm its joints, PD position actuators and collision boxes. Adjacent arm links and the
shoulder/hull pair are excluded; non-adjacent arm links that move relative to each other get explicit
contact pairs (the arm's contype/conaffinity bits alone never let arm links touch each other).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from plugins.tracked import arm
from plugins.tracked.m113 import HULL_MAX, HULL_MIN, M113, MOUNT

Mode = Literal["drive", "reach"]
SIDES = ("left", "right")
WHEELS_PER_SIDE = 5


def wheel_name(side: str, k: int) -> str:
    """Body name of road wheel `k` (0 = front) of `side`, e.g. "wheel_l1"."""
    return f"wheel_{side[0]}{k + 1}"


def wheel_positions(spec: M113) -> list[tuple[str, str, float, float]]:
    """(side, name, x, y) of the ten road wheels, left side first, front to rear."""
    out = []
    for side, xs, y in (
        ("left", spec.wheel_x_left, spec.track_y),
        ("right", spec.wheel_x_right, -spec.track_y),
    ):
        out += [(side, wheel_name(side, k), x, y) for k, x in enumerate(xs)]
    return out


def level_loads(x: np.ndarray, y: np.ndarray, weight: float, com: tuple[float, float]) -> np.ndarray:
    """Static wheel loads of a rigid, level body on equal springs (N). Shape: like `x`.

    The loads are linear in the wheel position, F_i = a + b·x_i + c·y_i (a rigid plane on equal
    springs), and balance the weight and its moments: Σ F = W, Σ F·x = W·com_x, Σ F·y = W·com_y.
    """
    basis = np.stack([np.ones_like(x), x, y])
    coef = np.linalg.solve(basis @ basis.T, weight * np.array([1.0, com[0], com[1]]))
    return np.asarray(coef @ basis)


def _f(values: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def _wheel(spec: M113, side: str, name: str, x: float, y: float, mode: Mode) -> str:
    r, half_width = spec.contact_radius, spec.shoe_width / 2
    joints = ""
    if mode == "drive":
        lo, hi = spec.travel
        joints = f"""
        <joint name="susp_{name[6:]}" type="slide" axis="0 0 1" stiffness="{spec.wheel_rate:.1f}" springref="0"
               damping="{spec.wheel_damping:.1f}" range="{lo} {hi}" limited="true"/>
        <joint name="spin_{name[6:]}" type="hinge" axis="0 1 0"/>"""
    return f"""
      <body name="{name}" pos="{x} {y} {spec.wheel_z}">{joints}
        <inertial pos="0 0 0" mass="{spec.road_wheel_mass(side):.4f}" diaginertia="{_f(spec.road_wheel_inertia(side))}"/>
        <geom name="tread_{name[6:]}" type="cylinder" size="{r} {half_width}" euler="1.5707963 0 0"
              contype="1" conaffinity="0" condim="1" priority="1" solref="0.02 1"
              solimp="0.9 0.95 0.001" rgba="0.15 0.15 0.14 1"/>
        <geom type="cylinder" size="{spec.wheel_radius - 0.08} {half_width + 0.003}" euler="1.5707963 0 0"
              contype="0" conaffinity="0" mass="0" rgba="0.45 0.47 0.4 1"/>
      </body>"""


def _running_gear(spec: M113) -> str:
    """Sprockets, idlers, trailing arms and the upper track run, welded to the hull."""
    parts = []
    visual = 'contype="0" conaffinity="0" mass="0"'
    for side, sign, idler_x, wheel_xs in (
        ("left", 1.0, spec.idler_x_left, spec.wheel_x_left),
        ("right", -1.0, spec.idler_x_right, spec.wheel_x_right),
    ):
        y = sign * spec.track_y
        s = side[0]
        top = spec.sprocket_radius + spec.shoe_height / 2
        parts.append(f"""
      <body name="sprocket_{s}" pos="0 {y} 0">
        <inertial pos="0 0 0" mass="{spec.sprocket_mass}" diaginertia="{_f(spec.sprocket_inertia)}"/>
        <geom type="cylinder" size="{spec.sprocket_radius + 0.015} 0.1" euler="1.5707963 0 0" {visual} rgba="0.3 0.3 0.28 1"/>
      </body>
      <body name="idler_{s}" pos="{idler_x} {y} {spec.idler_z}">
        <inertial pos="0 0 0" mass="{spec.idler_mass}" diaginertia="0.618 1.12 0.618"/>
        <geom type="cylinder" size="{spec.idler_radius} 0.1" euler="1.5707963 0 0" {visual} rgba="0.3 0.3 0.28 1"/>
      </body>
      <geom name="upper_run_{s}" type="box" pos="{idler_x / 2} {y} {top}" size="{-idler_x / 2} {spec.shoe_width / 2} {spec.shoe_height / 2}"
            {visual} rgba="0.15 0.15 0.14 1"/>""")
        px, py, pz = spec.trailing_arm_pivot
        for k, x in enumerate(wheel_xs):
            mid = (x + px / 2, y + sign * py / 2, spec.wheel_z + pz / 2)
            parts.append(f"""
      <body name="trailing_arm_{s}{k + 1}" pos="{_f(mid)}">
        <inertial pos="0 0 0" mass="{spec.trailing_arm_mass}" diaginertia="0.37 0.77 0.77"/>
      </body>""")
    return "".join(parts)


def _contacts(mode: Mode) -> str:
    if mode != "reach":
        return ""
    lines = [
        f'<exclude body1="{a}" body2="{b}"/>'
        for a, b in sorted(tuple(sorted(p)) for p in arm.adjacent_pairs())
    ]
    lines += ['<exclude body1="arm_base" body2="chassis"/>', '<exclude body1="shoulder" body2="chassis"/>']
    lines += [f'<pair geom1="{a}_box" geom2="{b}_box"/>' for a, b in self_collision_pairs()]
    return "<contact>\n    " + "\n    ".join(lines) + "\n  </contact>"


def self_collision_pairs() -> list[tuple[str, str]]:
    """Arm link pairs that can touch: not adjacent and not on the same rigid (joint-less) chain."""
    parent = {link.name: link.parent for link in arm.LINKS}
    jointed = {link.name for link in arm.LINKS if link.joint is not None}

    def segment(name: str) -> str:
        while name not in jointed:
            name = parent[name]
        return name

    adjacent = arm.adjacent_pairs()
    names = [link.name for link in arm.LINKS]
    return [
        (a, b)
        for i, a in enumerate(names)
        for b in names[i + 1 :]
        if segment(a) != segment(b) and frozenset((a, b)) not in adjacent
    ]


def _actuators(mode: Mode) -> str:
    if mode != "reach":
        return ""
    lines = [
        f'<position name="pd_{joint}" joint="{joint}" kp="{arm.KP[i]}" kv="{arm.KD[i]}" '
        f'forcerange="{-arm.TORQUE_LIMIT[i]} {arm.TORQUE_LIMIT[i]}" ctrlrange="{arm.LOWER[i]} {arm.UPPER[i]}"/>'
        for i, joint in enumerate(arm.JOINTS)
    ]
    return "<actuator>\n    " + "\n    ".join(lines) + "\n  </actuator>"


def _equalities(mode: Mode) -> str:
    """Couple the spin hinges of each side to its front wheel: the side turns as one belt."""
    if mode != "drive":
        return ""
    lines = [
        f'<joint joint1="spin_{s[0]}{k + 1}" joint2="spin_{s[0]}1" polycoef="0 1 0 0 0" solref="0.01 1"/>'
        for s in SIDES
        for k in range(1, WHEELS_PER_SIDE)
    ]
    return "<equality>\n    " + "\n    ".join(lines) + "\n  </equality>"


def tracked_xml(spec: M113, mode: Mode, timestep: float) -> str:
    """The full MJCF model.

    Args:
        spec: Vehicle parameters.
        mode: "drive" (free chassis, arm fixed at HOME) or "reach" (fixed chassis, jointed arm).
        timestep: Physics step in seconds.
    """
    hull_low, hull_high = np.array(HULL_MIN), np.array(HULL_MAX)
    hull_center, hull_half = (hull_low + hull_high) / 2, (hull_high - hull_low) / 2
    wheels = "".join(_wheel(spec, side, name, x, y, mode) for side, name, x, y in wheel_positions(spec))
    root = '<freejoint name="root"/>' if mode == "drive" else ""
    arm_xml = arm.arm_bodies(
        fixed_q=arm.HOME if mode == "drive" else None, collide=mode == "reach", indent="        "
    )
    return f"""
<mujoco model="m113_{mode}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast" cone="elliptic"/>
  <visual><global offwidth="1280" offheight="960"/><quality shadowsize="4096"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.42 0.45 0.40" rgb2="0.36 0.39 0.34"
             width="512" height="512"/>
    <material name="ground" texture="grid" texrepeat="40 40" texuniform="true"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.6 0.75 0.9" rgb2="0.2 0.3 0.45"
             width="256" height="256"/>
  </asset>
  <worldbody>
    <light directional="true" pos="0 0 50" dir="-0.3 -0.2 -1" castshadow="true"/>
    <geom name="ground" type="plane" size="0 0 1" material="ground" contype="1" conaffinity="3"
          friction="{spec.track_mu} 0.01 0.001"/>
    <body name="chassis" pos="0 0 {spec.ride_height:.4f}">
      {root}
      <inertial pos="{_f(spec.chassis_com)}" mass="{spec.chassis_mass}" diaginertia="{_f(spec.chassis_inertia)}"/>
      <geom name="hull" type="box" pos="{_f(hull_center)}" size="{_f(hull_half)}" contype="1" conaffinity="0"
            mass="0" rgba="0.42 0.47 0.33 1"/>
      <camera name="chase" mode="trackcom" pos="-13 -7 5" xyaxes="0.5 -0.866 0 0.22 0.127 0.967"/>
      <camera name="arm" pos="3.5 -4.0 2.6" xyaxes="0.75 0.66 0 -0.25 0.28 0.93"/>
      {_running_gear(spec)}
      {wheels}
      <body name="arm_base" pos="{_f(MOUNT)}">
        <geom type="cylinder" size="0.14 0.01" pos="0 0 0.005" contype="0" conaffinity="0" mass="0"
              rgba="0.3 0.3 0.3 1"/>
{arm_xml}
      </body>
    </body>
  </worldbody>
  {_contacts(mode)}
  {_equalities(mode)}
  {_actuators(mode)}
</mujoco>
"""
