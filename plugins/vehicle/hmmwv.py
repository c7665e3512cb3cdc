"""HMMWV-class vehicle parameters, from the public Chrono HMMWV data (digest in
`shared/reference/vehicle-and-soil-parameters.md`). SI units, ISO frame (x forward, y left, z up).

Where the MuJoCo model simplifies Chrono's, the numbers are converted here and the conversion is
stated next to them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Corner:
    """One suspension corner, converted from the double-wishbone spring/damper to the wheel.

    The double wishbone is modelled as a vertical slide joint at the wheel centre. Spring and shock
    act on the lower arm at motion ratio MR = (spring arm point − LCA chassis point) / (LCA upright
    point − LCA chassis point) in y: (0.543 − 0.307) / (0.787 − 0.307) ≈ 0.49, so wheel rates are
    k₁·MR², k₃·MR⁴ and c·MR². Travel limits come from the spring stops divided by MR: front
    (0.30 − 0.246)/MR ≈ 0.11 rebound, (0.246 − 0.15)/MR ≈ 0.19 bump; rear (0.35 − 0.306)/MR ≈ 0.09,
    (0.306 − 0.15)/MR ≈ 0.32.
    """

    name: str
    x: float
    y: float
    steered: bool
    k1: float  # wheel rate, N/m
    k3: float  # cubic wheel rate, N/m^3
    damping: float  # N*s/m
    travel: tuple[float, float]  # (rebound, bump) in m, relative to design ride height


MOTION_RATIO = (0.543 - 0.307) / (0.787 - 0.307)
_MR2, _MR4 = MOTION_RATIO**2, MOTION_RATIO**4


@dataclass(frozen=True)
class HMMWV:
    """The numbers the MuJoCo HMMWV is built from."""

    # Chassis (HMMWV_Chassis.json): sprung mass, COM in the chassis frame, centroidal inertia.
    chassis_mass: float = 2086.52
    chassis_com: tuple[float, float, float] = (0.056, 0.0, 0.213)
    chassis_inertia: tuple[float, float, float] = (1078.52, 2955.66, 3570.20)
    # Wheel centres from the suspension hardpoints: x = +1.649 / −1.653, track 1.820, 0.026 below origin.
    wheel_z: float = -0.026
    corners: tuple[Corner, ...] = field(
        default_factory=lambda: (
            Corner("fl", 1.649, 0.910, True, 167062 * _MR2, 3.6085e7 * _MR4, 19015.57 * _MR2, (-0.11, 0.19)),
            Corner("fr", 1.649, -0.910, True, 167062 * _MR2, 3.6085e7 * _MR4, 19015.57 * _MR2, (-0.11, 0.19)),
            Corner(
                "rl", -1.653, 0.910, False, 369149 * _MR2, 7.9736e7 * _MR4, 36725.22 * _MR2, (-0.09, 0.32)
            ),
            Corner(
                "rr", -1.653, -0.910, False, 369149 * _MR2, 7.9736e7 * _MR4, 36725.22 * _MR2, (-0.09, 0.32)
            ),
        )
    )
    # Unsprung: 120.3 kg per corner with the tyre; the wheel body carries rim 18.8 + tyre 37.6 kg.
    unsprung_mass: float = 120.3
    wheel_mass: float = 18.8 + 37.6
    wheel_inertia: tuple[float, float, float] = (0.4634 + 3.84, 0.6243 + 6.69, 0.4634 + 3.84)
    # TMeasy tyre geometry; friction mu0 and rolling-resistance coefficient.
    tire_radius: float = 0.4699
    tire_width: float = 0.3175
    tire_mu: float = 0.8
    rolling_resistance: float = 0.015
    # Steering: declared maximum 30.23 degrees at the road wheels; wheelbase 3.302 m from hardpoints.
    max_steer: float = np.deg2rad(30.23)
    wheelbase: float = 3.302
    track: float = 1.820
    steer_rate: float = 1.2  # rad/s at the road wheels (assumed; hydraulic assist), not in the data
    # Engine (HMMWV_EngineShafts.json): full-throttle map, rpm -> N*m, and losses.
    engine_map_rpm: tuple[float, ...] = (
        -100,
        800,
        900,
        1000,
        1100,
        1200,
        1300,
        1400,
        1500,
        1600,
        1700,
        1800,
        1900,
        2000,
        2100,
        2200,
        2300,
        2400,
        2500,
        2700,
    )
    engine_map_torque: tuple[float, ...] = (
        300,
        382,
        490,
        579,
        650,
        706,
        746,
        774,
        789,
        793,
        788,
        774,
        754,
        728,
        697,
        664,
        628,
        593,
        558,
        -400,
    )
    engine_loss_rpm: tuple[float, ...] = (0, 1000, 2000, 3000)
    engine_loss_torque: tuple[float, ...] = (0, -50, -70, -90)
    idle_rpm: float = 800.0  # not in the data; the lowest rpm of the map
    conical_ratio: float = 0.2  # front and rear; the gearbox and converter: plugins/vehicle/driveline.py
    # Brakes: 4000 N*m per wheel.
    max_brake_torque: float = 4000.0
    # Aerodynamic drag, not in the data: Cd 0.7 x frontal area 3.6 m^2 (a boxy 2.2 m wide vehicle).
    drag_area: float = 0.7 * 3.6
    air_density: float = 1.2

    @property
    def total_mass(self) -> float:
        """Sprung plus four unsprung corners, kg (2573.1 in the digest)."""
        return self.chassis_mass + 4 * self.unsprung_mass


def engine_torque(spec: HMMWV, rpm: np.ndarray | float, throttle: float) -> np.ndarray | float:
    """Engine torque (N*m) at `rpm`: throttle times the full-load map, plus the loss map."""
    full = np.interp(rpm, spec.engine_map_rpm, spec.engine_map_torque)
    loss = np.interp(rpm, spec.engine_loss_rpm, spec.engine_loss_torque)
    return throttle * full + loss
