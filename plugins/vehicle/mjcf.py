"""MJCF of the HMMWV-class vehicle on a terrain.

Per corner: a vertical slide joint (the suspension, linear wheel rate as joint stiffness; the cubic
part is applied by the simulator), a steering hinge on the front corners, and the wheel's spin hinge
(the axle shaft's 0.4 kg*m² as its armature). The tyre cylinder is drawn but never collides: the
TMeasy tyre (rigid ground) or the soil model (deformable ground) applies its forces.

The driveline's shafts after the torque converter are geared rigidly to the wheels
(`plugins.vehicle.driveline`), so their inertia is in the wheels' mass matrix: three hinge joints on
the chassis, the front and rear differential boxes (with their shafts reflected through the conical
gear) and the shafts turning with the mean wheel speed (their armature is set per gear by the
simulator), each held by a fixed-tendon equality to the mean of the speeds it follows.
"""

from __future__ import annotations

import numpy as np

from plugins.vehicle.driveline import Driveline
from plugins.vehicle.hmmwv import HMMWV


def static_deflection(k1: float, k3: float, load: float) -> float:
    """Spring compression x with k1·x + k3·x³ = load (Newton's method)."""
    x = load / k1
    for _ in range(50):
        x -= (k1 * x + k3 * x**3 - load) / (k1 + 3 * k3 * x**2)
    return x


def corner_loads(spec: HMMWV) -> dict[str, float]:
    """Static sprung load per corner (N), from the sprung COM position over the wheelbase."""
    front_x = spec.corners[0].x
    rear_x = spec.corners[2].x
    com_x = spec.chassis_com[0]
    front_share = (com_x - rear_x) / (front_x - rear_x)
    weight = spec.chassis_mass * 9.81
    return {c.name: weight * (front_share if c.steered else 1 - front_share) / 2 for c in spec.corners}


def vehicle_xml(spec: HMMWV, ground: str, timestep: float, hfield: str, driveline: Driveline) -> str:
    """The full MJCF model.

    Args:
        spec: Vehicle parameters.
        ground: The ground geom element.
        timestep: Physics step in seconds.
        hfield: Asset element of a height field, if the ground uses one (else "").
        driveline: Its shaft inertias (the mean shaft's in first gear).
    """
    loads = corner_loads(spec)
    ride = -spec.wheel_z + spec.tire_radius - 0.01  # chassis origin height over the ground at rest
    box_front, box_rear, mean = driveline.lumped_inertias(0)
    axle = driveline.data.wheel_axle_inertia
    corners = []
    for c in spec.corners:
        springref = -static_deflection(c.k1, c.k3, loads[c.name])
        hub_mass = spec.unsprung_mass - spec.wheel_mass
        wheel = f"""
          <body name="wheel_{c.name}">
            <joint name="spin_{c.name}" type="hinge" axis="0 1 0" damping="0.5" armature="{axle}"/>
            <inertial pos="0 0 0" mass="{spec.wheel_mass}" diaginertia="{" ".join(map(str, spec.wheel_inertia))}"/>
            <geom name="tire_{c.name}" type="cylinder" size="{spec.tire_radius} {spec.tire_width / 2}"
                  euler="1.5707963 0 0" contype="0" conaffinity="0" rgba="0.12 0.12 0.12 1"/>
            <geom type="cylinder" size="0.27 {spec.tire_width / 2 + 0.002}" euler="1.5707963 0 0"
                  contype="0" conaffinity="0" rgba="0.55 0.55 0.5 1" mass="0"/>
          </body>"""
        if c.steered:
            wheel = f"""
        <body name="knuckle_{c.name}">
          <joint name="steer_{c.name}" type="hinge" axis="0 0 1" range="-0.65 0.65" damping="2000" armature="5"/>
          <inertial pos="0 0 0" mass="1" diaginertia="0.1 0.1 0.1"/>{wheel}
        </body>"""
        corners.append(f"""
      <body name="corner_{c.name}" pos="{c.x} {c.y} {spec.wheel_z}">
        <joint name="susp_{c.name}" type="slide" axis="0 0 1" stiffness="{c.k1:.1f}" springref="{springref:.5f}"
               damping="{c.damping:.1f}" range="{c.travel[0]} {c.travel[1]}" limited="true"/>
        <inertial pos="0 0 0" mass="{hub_mass}" diaginertia="1 1 1"/>{wheel}
      </body>""")
    actuators = [
        f'<motor name="drive_{c.name}" joint="spin_{c.name}" ctrlrange="-20000 20000"/>' for c in spec.corners
    ]
    actuators += [
        f'<position name="steer_{c.name}" joint="steer_{c.name}" kp="60000" ctrlrange="-0.6 0.6"/>'
        for c in spec.corners
        if c.steered
    ]
    com = " ".join(map(str, spec.chassis_com))
    inertia = " ".join(map(str, spec.chassis_inertia))
    return f"""
<mujoco model="hmmwv">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast" cone="elliptic"/>
  <visual><global offwidth="1280" offheight="960"/><quality shadowsize="4096"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.42 0.45 0.40" rgb2="0.36 0.39 0.34"
             width="512" height="512"/>
    <material name="ground" texture="grid" texrepeat="40 40" texuniform="true"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.6 0.75 0.9" rgb2="0.2 0.3 0.45"
             width="256" height="256"/>
    {hfield}
  </asset>
  <worldbody>
    <light directional="true" pos="0 0 50" dir="-0.3 -0.2 -1" castshadow="true"/>
    {ground}
    <body name="chassis" pos="0 0 {ride:.4f}">
      <freejoint name="root"/>
      <inertial pos="{com}" mass="{spec.chassis_mass}" diaginertia="{inertia}"/>
      <geom name="hull" type="box" pos="0.05 0 0.45" size="2.35 1.05 0.38" rgba="0.45 0.5 0.32 1" mass="0"
            contype="2" conaffinity="0"/>
      <geom name="cab" type="box" pos="-0.5 0 1.05" size="1.1 0.95 0.25" rgba="0.4 0.45 0.3 1" mass="0"
            contype="2" conaffinity="0"/>
      <site name="imu" pos="{com}"/>
      <camera name="chase" mode="trackcom" pos="-9 -5 4" xyaxes="0.5 -0.866 0 0.25 0.144 0.957"/>
      {"".join(corners)}
      <body name="driveline" pos="0 0 0.1">
        <inertial pos="0 0 0" mass="0.01" diaginertia="1e-4 1e-4 1e-4"/>
        <body name="shaft_front"><joint name="shaft_front" type="hinge" axis="0 1 0" armature="{box_front:.6g}"/>
          <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/></body>
        <body name="shaft_rear"><joint name="shaft_rear" type="hinge" axis="0 1 0" armature="{box_rear:.6g}"/>
          <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/></body>
        <body name="shaft_mean"><joint name="shaft_mean" type="hinge" axis="0 1 0" armature="{mean:.6g}"/>
          <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/></body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="gear_front"><joint joint="shaft_front" coef="1"/><joint joint="spin_fl" coef="-0.5"/>
      <joint joint="spin_fr" coef="-0.5"/></fixed>
    <fixed name="gear_rear"><joint joint="shaft_rear" coef="1"/><joint joint="spin_rl" coef="-0.5"/>
      <joint joint="spin_rr" coef="-0.5"/></fixed>
    <fixed name="gear_mean"><joint joint="shaft_mean" coef="1"/><joint joint="shaft_front" coef="-0.5"/>
      <joint joint="shaft_rear" coef="-0.5"/></fixed>
  </tendon>
  <equality>
    <tendon tendon1="gear_front" solref="0.004 1" solimp="0.9999 0.9999 0.001"/>
    <tendon tendon1="gear_rear" solref="0.004 1" solimp="0.9999 0.9999 0.001"/>
    <tendon tendon1="gear_mean" solref="0.004 1" solimp="0.9999 0.9999 0.001"/>
  </equality>
  <actuator>
    {" ".join(actuators)}
  </actuator>
</mujoco>
"""


GROUND_CONTACT = 'contype="1" conaffinity="2"'
"""The ground collides with the hull (bit 2); the tyres collide with nothing."""


def flat_ground(spec: HMMWV) -> str:
    """An infinite rigid plane (the hull's contact; the tyres' is `plugins.vehicle.tyres`)."""
    return f'<geom name="ground" type="plane" size="0 0 1" material="ground" {GROUND_CONTACT}/>'


def hfield_ground(name: str, size_xy: float, z_range: float, base: float, nrow: int) -> tuple[str, str]:
    """A height-field ground centred at the origin: (geom element, asset element)."""
    asset = f'<hfield name="{name}" nrow="{nrow}" ncol="{nrow}" size="{size_xy / 2} {size_xy / 2} {z_range} {base}"/>'
    geom = (
        f'<geom name="ground" type="hfield" hfield="{name}" pos="0 0 0" material="ground" {GROUND_CONTACT}/>'
    )
    return geom, asset


def ackermann(center: float, spec: HMMWV) -> tuple[float, float]:
    """Left and right road-wheel angles for a bicycle-model angle `center` (rad)."""
    if abs(center) < 1e-6:
        return center, center
    radius = spec.wheelbase / np.tan(abs(center))
    inner = np.arctan(spec.wheelbase / (radius - spec.track / 2))
    outer = np.arctan(spec.wheelbase / (radius + spec.track / 2))
    sign = np.sign(center)
    # Turning left (center > 0), the left wheel is the inner one.
    return (sign * inner, sign * outer) if center > 0 else (sign * outer, sign * inner)
