"""M113-class tracked-vehicle parameters, from the public Chrono M113 data (digest in
`shared/reference/vehicle-and-soil-parameters.md`, section 2). SI units, ISO chassis frame: origin at
the sprocket-axis height, centred between the sprockets, x forward, y left, z up.

The MuJoCo model replaces the track chain by its road wheels (see `plugins.tracked.mjcf`); where that
needs a conversion (wheel rate from the torsion bar, track mass on the road wheels, sprocket torque to
road-wheel torque) it is computed here and the conversion is stated next to the number. Numbers
marked "assumed" are not in the data.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

G = 9.81
RPM = 2.0 * np.pi / 60.0  # rad/s per rpm

# Hull collision box in the chassis frame (M113_Chassis.cpp): x -4.17..0.214, width 1.70. Its height is
# not in the data: z -0.13..1.25 is our choice (belly above the road-wheel hubs, roof 1.83 m above the
# ground at the design ride height).
HULL_MIN = (-4.17, -0.85, -0.13)
HULL_MAX = (0.214, 0.85, 1.25)
# The arm base in the chassis frame (our design; the arm is not part of the Chrono M113): on the roof,
# 0.164 m behind its front edge, so that the shoulder's 0.24 m footprint stays on the roof (see
# `plugins.tracked.arm`). The arm-base frame has the chassis frame's axes.
MOUNT = (0.05, 0.0, 1.25)


@dataclass(frozen=True)
class M113:
    """The numbers the MuJoCo M113 is built from."""

    # Chassis (M113_Chassis.json): sprung hull mass, COM in the chassis frame, centroidal inertia.
    chassis_mass: float = 7819.24
    chassis_com: tuple[float, float, float] = (-2.006, 0.0, 0.406)
    chassis_inertia: tuple[float, float, float] = (13983.08, 27287.61, 28805.57)
    # The hull box and the arm mount: HULL_MIN, HULL_MAX and MOUNT above.
    # Track assemblies at y = ±1.0795; road wheels, 5 per side, centres at z = -0.215.
    track_y: float = 1.0795
    wheel_z: float = -0.215
    wheel_x_left: tuple[float, ...] = (-0.655, -1.322, -1.989, -2.656, -3.322)
    wheel_x_right: tuple[float, ...] = (-0.740, -1.407, -2.074, -2.740, -3.407)
    # Road wheel (M113_DoubleRoadWheel): r 0.305, width 0.181, 35.56 kg, I (1.14, 2.16, 1.14).
    wheel_radius: float = 0.305
    wheel_width: float = 0.181
    wheel_mass: float = 35.56
    wheel_inertia: tuple[float, float, float] = (1.14, 2.16, 1.14)
    # Track shoe (M113_TrackShoeSinglePin): height 0.06, 18.02 kg; 63 shoes left, 64 right; pad width
    # with the side pads ≈ 0.379 m (derived).
    shoe_height: float = 0.06
    shoe_mass: float = 18.02
    shoes_left: int = 63
    shoes_right: int = 64
    shoe_width: float = 0.379
    track_mu: float = 0.8  # shoe pads, μ 0.8; used for both the longitudinal and the lateral direction
    # Track-ground shear (not in the data): the slip scale of the shear law is fitted to Hock's
    # empirical lateral-resistance coefficient of tracked vehicles (see `slip_scale`), over the contact
    # length from the first to the last road wheel (2.667 m, derived); the creep speed (assumed) sets
    # the slip scale at standstill.
    contact_length: float = 2.667
    creep_speed: float = 0.1
    # Sprocket (M113_SprocketSinglePin): at (0, ±1.0795, 0), pitch radius 0.245, 27.68 kg.
    sprocket_radius: float = 0.245
    sprocket_mass: float = 27.68
    sprocket_inertia: tuple[float, float, float] = (0.646, 0.883, 0.646)
    # Idler (M113_DoubleIdler): wheel r 0.255 at x -3.95 left / -4.00 right, z -0.12; 25.76 kg wheel
    # plus the 10 kg carrier (both carried by the hull here: the tensioner is not modelled).
    idler_x_left: float = -3.95
    idler_x_right: float = -4.00
    idler_z: float = -0.12
    idler_radius: float = 0.255
    idler_mass: float = 25.76 + 10.0
    # Trailing arm (M113_Suspension): 75.26 kg, length 0.318 m, pivot (0.288, ∓0.12, 0.134) from the
    # wheel centre; its mass is put on the hull at the arm's mid-point.
    trailing_arm_mass: float = 75.26
    trailing_arm_length: float = 0.318
    trailing_arm_pivot: tuple[float, float, float] = (0.288, -0.12, 0.134)
    # Torsion bar: k 2.5e4 N·m/rad, c 500 N·m·s/rad on the 0.318 m arm. The slide joint of the model
    # gets the wheel rate k/L² and damping c/L² (small-angle linearisation). The preload t₀ is
    # replaced by a springref that carries the static load at the design ride height; the 100 N·s/m
    # shocks on wheels 1, 2 and 5 are left out (2 % of the torsion-bar damping).
    torsion_k: float = 2.5e4
    torsion_c: float = 500.0
    travel: tuple[float, float] = (-0.15, 0.20)  # rebound / bump from design height (m), assumed
    # Brakes: 10 000 N·m per sprocket.
    max_brake_torque: float = 10000.0
    # Engine (M113_EngineShafts): 610 N·m peak torque, ≈ 162 kW peak power at 3000 rpm (derived),
    # maximum speed 3000 rpm (C++ simple map), used as the governor speed.
    engine_max_torque: float = 610.0
    engine_peak_power: float = 162e3
    engine_max_rpm: float = 3000.0
    # Transmission: forward ratios 0.240, 0.427, 0.685, 0.962 (output / input speed); torque converter
    # torque ratio 2.0 at stall.
    gear_ratios: tuple[float, ...] = (0.240, 0.427, 0.685, 0.962)
    converter_stall_ratio: float = 2.0
    # Final drive, not in the data: chosen so that the governor speed in top gear is 18.0 m/s of track
    # speed (M113 road speed ≈ 64 km/h ≈ 17.8 m/s).
    top_speed: float = 18.0
    driveline_efficiency: float = 0.85  # assumed
    # Resistances, not in the data: rolling resistance of a steel track on hard ground (assumed 0.04),
    # aerodynamic drag Cd 0.9 on the 2.54 m x 1.83 m frontal area.
    rolling_resistance: float = 0.04
    drag_area: float = 0.9 * 2.54 * 1.83
    air_density: float = 1.2

    @cached_property
    def contact_radius(self) -> float:
        """Road-wheel radius plus the shoe height: the model's contact cylinder (m)."""
        return self.wheel_radius + self.shoe_height

    @cached_property
    def ride_height(self) -> float:
        """Chassis origin over flat ground at the design position: 0.215 + 0.365 = 0.58 m."""
        return -self.wheel_z + self.contact_radius

    @cached_property
    def wheel_rate(self) -> float:
        """Torsion bar as a vertical wheel spring, k/L² (≈ 2.47e5 N/m)."""
        return self.torsion_k / self.trailing_arm_length**2

    @cached_property
    def wheel_damping(self) -> float:
        """Torsion-bar damping at the wheel, c/L² (≈ 4.94e3 N·s/m)."""
        return self.torsion_c / self.trailing_arm_length**2

    def road_wheel_mass(self, side: str) -> float:
        """One road wheel plus a fifth of its track's shoes (kg): the track rides on the wheels."""
        shoes = self.shoes_left if side == "left" else self.shoes_right
        return self.wheel_mass + shoes * self.shoe_mass / 5

    def road_wheel_inertia(self, side: str) -> tuple[float, float, float]:
        """Wheel inertia plus its share of the track as a thin ring of the contact radius (kg·m²).

        With all road wheels of a side spinning together, the rings' spin energy equals the belt's
        kinetic energy relative to the hull, ½·m_track·v².
        """
        ring = (self.road_wheel_mass(side) - self.wheel_mass) * self.contact_radius**2
        ixx, iyy, izz = self.wheel_inertia
        return (ixx + ring / 2, iyy + ring, izz + ring / 2)

    @cached_property
    def belt_ratio(self) -> float:
        """Road-wheel torque per sprocket torque, and sprocket speed per road-wheel speed (R / r_s).

        The belt speed is ω_sprocket·r_sprocket = ω_wheel·R_contact.
        """
        return self.contact_radius / self.sprocket_radius

    @cached_property
    def max_sprocket_speed(self) -> float:
        """Governor speed at the sprocket, top_speed / r_sprocket (rad/s)."""
        return self.top_speed / self.sprocket_radius

    @cached_property
    def final_drive(self) -> float:
        """Sprocket speed per transmission output speed, from the governor speed in top gear."""
        return self.max_sprocket_speed / (self.engine_max_rpm * RPM * self.gear_ratios[-1])

    @cached_property
    def max_side_torque(self) -> float:
        """Drive torque at one sprocket at stall (N·m): peak engine torque x converter stall ratio x
        first gear x final drive x efficiency, split equally between the two sprockets (≈ 8.9 kN·m)."""
        multiplication = self.converter_stall_ratio / (self.gear_ratios[0] * self.final_drive)
        return self.engine_max_torque * multiplication * self.driveline_efficiency / 2

    @cached_property
    def side_power(self) -> float:
        """Peak power at one sprocket after driveline losses (W)."""
        return self.engine_peak_power * self.driveline_efficiency / 2

    def side_drive_torque(self, throttle: float, omega_sprocket: float) -> float:
        """Drive torque at one sprocket (N·m), the power-limited engine map.

        T = throttle · min(T_max, P_side / |ω|) · g(ω), with the governor g fading linearly from 1 at
        95 % to 0 at 100 % of the governor speed (the ideal-gearbox approximation of the 4 gears).

        Args:
            throttle: Pedal in [0, 1].
            omega_sprocket: Sprocket speed (rad/s).
        """
        speed = abs(omega_sprocket)
        limit = min(self.max_side_torque, self.side_power / max(speed, 1e-6))
        top = self.max_sprocket_speed
        governor = min(max((top - speed) / (0.05 * top), 0.0), 1.0)
        return throttle * limit * governor

    @cached_property
    def slip_scale(self) -> float:
        """Slip ratio at which the shear force reaches 1 - 1/e of μ·N (≈ 0.093).

        Hock's empirical lateral-resistance coefficient μ_t = μ / (0.925 + 0.15·R/B) (as quoted by
        Wong, Theory of Ground Vehicles) gives, at large turn radius R = v/r, the turning-resistance
        moment μ_t·W·L/4 ≈ μ·W·L·B·r / (0.6·v). The shear law below, linear at small slip, gives
        μ·(W/n)·Σx²·r / (i_s·v) over the n road wheels at distances x from the track centres; equating
        both: i_s = 0.6·Σx² / (n·L·B).
        """
        xs = np.array([self.wheel_x_left, self.wheel_x_right])
        offsets = xs - xs.mean(axis=1, keepdims=True)
        gauge = 2 * self.track_y
        return float(0.6 * (offsets**2).sum() / (offsets.size * self.contact_length * gauge))

    def shear_force(self, normal: np.ndarray, slip: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Ground force on each track contact (N), opposing its slip. Shape: like `slip`.

        F = -μ·N·(1 - exp(-|v_s| / v_ref))·v_s / |v_s| with v_ref = v_creep + i_s·speed: an
        isotropic Janosi-Hanamoto-type law in the slip ratio |v_s| / speed, saturating at μ·N in every
        direction (so the lateral friction is as high as the longitudinal one).

        Args:
            normal: Normal force per contact (N). Shape: (n,).
            slip: Slip velocity of the contact point over the ground, ground plane (m/s). Shape: (n, 3).
            speed: Rolling speed of the contact, max(|ground speed|, |belt speed|) (m/s). Shape: (n,).
        """
        v_ref = self.creep_speed + self.slip_scale * speed
        magnitude = np.sqrt((slip * slip).sum(axis=-1))
        safe = np.maximum(magnitude, 1e-12)
        gain = np.where(magnitude > 1e-9, -np.expm1(-magnitude / v_ref) / safe, 1.0 / v_ref)
        return -(self.track_mu * normal * gain)[:, None] * slip

    @cached_property
    def total_mass(self) -> float:
        """Hull, 10 road wheels, both tracks, sprockets, idlers and trailing arms (≈ 11 343 kg)."""
        running_gear = 2 * (self.sprocket_mass + self.idler_mass) + 10 * (
            self.trailing_arm_mass + self.wheel_mass
        )
        return self.chassis_mass + running_gear + (self.shoes_left + self.shoes_right) * self.shoe_mass


def hull_in_arm_base() -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The hull box's lower and upper corners in the arm-base frame (m): HULL_MIN − MOUNT, HULL_MAX − MOUNT.

    (The arm-base frame has the chassis frame's axes.) With the default mount, x −4.22..0.164,
    y −0.85..0.85, z −1.38..0: the front face 0.164 m ahead of the arm base, the top face the roof.
    """
    low = [h - m for h, m in zip(HULL_MIN, MOUNT, strict=True)]
    high = [h - m for h, m in zip(HULL_MAX, MOUNT, strict=True)]
    return (low[0], low[1], low[2]), (high[0], high[1], high[2])


def ground_z_in_arm_base(spec: M113 | None = None) -> float:
    """Height of the flat ground in the arm-base frame with the chassis at its design ride height (m).

    −(ride height of the chassis origin + MOUNT z) = −(0.58 + 1.25) = −1.83 for the default `M113`.
    (In the backend's reach mode the chassis is fixed exactly there.)
    """
    return -((spec or M113()).ride_height + MOUNT[2])
