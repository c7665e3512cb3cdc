"""The shafts driveline (`plugins.vehicle.driveline`) on a pure-numpy plant of four HMMWV wheels.

The plant integrates the wheel spins with semi-implicit Euler at 2 ms, with the wheel inertia
(tyre 6.69 + rim 0.6243 kg*m²) plus the driveline's reflected inertia matrix, as the MuJoCo
backend will; the ground is a viscous reaction torque per wheel, made implicit in the plant.
"""

from __future__ import annotations

import numpy as np
import pytest

from plugins.vehicle.driveline import RAD_S_PER_RPM, Driveline, ShaftsData, converter
from plugins.vehicle.hmmwv import HMMWV

WHEEL_INERTIA = 6.69 + 0.6243
DT = 0.002
SPEC = HMMWV()
DATA = ShaftsData()


class WheelPlant:
    """Four wheel spins driven by the driveline, each held back by ground torque -damping * speed."""

    def __init__(self, driveline: Driveline, damping: np.ndarray) -> None:
        self.driveline, self.damping = driveline, np.asarray(damping, dtype=float)
        self.speed = np.zeros(4)
        self.accel = np.zeros(4)
        self.solve = {}
        for gear in range(len(DATA.gear_ratios)):
            mass = WHEEL_INERTIA * np.eye(4) + driveline.wheel_inertia_matrix(gear)
            self.solve[gear] = np.linalg.inv(mass + DT * np.diag(self.damping))

    def step(self, throttle: float) -> np.ndarray:
        torque = self.driveline.step(self.speed, throttle)
        self.accel = self.solve[self.driveline.gear_index] @ (torque - self.damping * self.speed)
        self.speed = self.speed + DT * self.accel
        return torque


def run_held(driveline: Driveline, speeds: list[float], throttle: float, seconds: float) -> np.ndarray:
    torque = np.zeros(4)
    for _ in range(round(seconds / DT)):
        torque = driveline.step(speeds, throttle)
    return torque


def stall_rpm() -> float:
    """Full-throttle crank speed where the engine map plus losses equals the stall impeller load."""

    def excess(rpm: float) -> float:
        full = np.interp(rpm, SPEC.engine_map_rpm, SPEC.engine_map_torque)
        loss = np.interp(rpm, SPEC.engine_loss_rpm, SPEC.engine_loss_torque)
        return float(full + loss - (rpm * RAD_S_PER_RPM / 15.0) ** 2)

    lo, hi = 1500.0, 2700.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def test_open_differentials_split_the_gearbox_torque_equally() -> None:
    dl = Driveline(dt=DT)
    torque = run_held(dl, [6.0] * 4, 1.0, 2.0)
    assert dl.gear == 1 and dl.output_torque > 1000.0
    # Each wheel: a quarter of the driveshaft torque, through the conical gear 0.2.
    np.testing.assert_allclose(torque, dl.output_torque / (4 * 0.2), rtol=1e-12)
    assert dl.output_torque == pytest.approx(dl.turbine_torque / 0.2, rel=1e-12)
    # Different left/right and front/rear speeds: the torques stay equal.
    speeds = [4.0, 6.0, 3.0, 7.5]
    torque = run_held(dl, speeds, 1.0, 0.5)
    np.testing.assert_allclose(torque, torque[0], rtol=1e-12)
    assert dl.front_box_speed == pytest.approx(5.0) and dl.rear_box_speed == pytest.approx(5.25)
    assert dl.front_shaft_speed == pytest.approx(25.0) and dl.rear_shaft_speed == pytest.approx(26.25)
    assert dl.driveshaft_speed == pytest.approx(np.mean(speeds) / 0.2)
    assert dl.turbine_speed == pytest.approx(np.mean(speeds) / 0.04)
    # The differentials pass power without loss: wheels' power = turbine power.
    assert float(torque @ speeds) == pytest.approx(dl.turbine_torque * dl.turbine_speed, rel=1e-12)


def test_a_lifted_wheel_spins_up_and_the_loaded_wheels_get_only_what_it_reacts() -> None:
    dl = Driveline(dt=DT)
    # fl, fr, rl loaded by 20 kN*m*s/rad (a vehicle that barely moves); rr lifted, bearing drag only.
    plant = WheelPlant(dl, np.array([2e4, 2e4, 2e4, 0.05]))
    spin_up = None
    for k in range(round(10.0 / DT)):
        before = plant.speed.copy()
        torque = plant.step(1.0)
        np.testing.assert_allclose(torque, torque[3], rtol=1e-12)  # open diffs: equal on all four
        if k == round(0.5 / DT):
            boxes = (before, dl.rear_box_speed, dl.rear_shaft_speed, dl.driveshaft_speed)
            spin_up = (torque[3], plant.accel.copy(), plant.speed.copy(), dl.gear_index, boxes)
    assert spin_up is not None
    drive, accel, speed, gear, (lifted, rear_box, rear_shaft, driveshaft) = spin_up
    # While it spins up, the lifted wheel reacts the drive torque with its inertia: wheel 7.31 +
    # axle 0.4 + the shafts it turns (13.1/4 + 227.5/16 in 1st) = 25.2 kg*m².
    inertia = WHEEL_INERTIA + dl.wheel_inertia_matrix(gear)[3, 3]
    assert gear == 0 and inertia == pytest.approx(25.2, abs=0.05)
    assert drive > 1000.0 and accel[3] > 40.0
    assert drive == pytest.approx(inertia * accel[3] + 0.05 * speed[3], rel=0.02)
    # Carriers turn at the mean of their outputs: the lifted wheel at ~2x its box (its partner at
    # 0.03 rad/s against 24.8), the rear shaft at ~2x the driveshaft (front box nearly held).
    assert lifted[3] == pytest.approx(2 * rear_box - lifted[2], rel=1e-12)
    assert abs(lifted[2]) < 0.002 * lifted[3] and lifted[3] == pytest.approx(2 * rear_box, rel=0.003)
    assert rear_shaft == pytest.approx(2 * driveshaft, rel=0.01)
    # Steady state: 3rd gear, the crank at the map's cut-off, the lifted wheel at ~4 g c of the
    # turbine (about 175.7 rad/s), and every wheel's drive torque down to its drag, 0.05 * 175.7.
    assert dl.gear == 3
    assert 2590.0 < dl.engine_rpm < 2620.0
    assert plant.speed[3] == pytest.approx(4 * 0.2 * 0.8 * dl.turbine_speed, rel=1e-4)
    assert plant.speed[3] == pytest.approx(175.7, abs=1.0)
    assert torque[0] == pytest.approx(0.05 * plant.speed[3], rel=0.02)
    stall = run_held(Driveline(dt=DT), [0.0] * 4, 1.0, 3.0)[0]
    assert torque[0] < 0.005 * stall  # 8.8 N*m against 3913 N*m with all four wheels held
    assert np.all(np.abs(plant.speed[:3]) < 1e-3)  # the vehicle barely moves


def test_the_converter_multiplies_at_stall_and_creeps_little_at_idle() -> None:
    dl = Driveline(dt=DT)
    torque = run_held(dl, [0.0] * 4, 1.0, 3.0)
    rpm = dl.engine_rpm
    torque_later = run_held(dl, [0.0] * 4, 1.0, 0.2)
    # Finite stall speed: map + losses = (ω/15)², about 2534 rpm, and settled there.
    assert rpm == pytest.approx(stall_rpm(), abs=2.0)
    assert rpm == pytest.approx(2534.0, abs=5.0)
    assert dl.engine_rpm == pytest.approx(rpm, abs=0.1)
    np.testing.assert_allclose(torque_later, torque, rtol=1e-4)
    # Turbine torque = stall torque ratio 2.0 x engine torque (313 N*m) -> 3913 N*m per wheel.
    assert dl.speed_ratio == 0.0
    assert dl.turbine_torque == pytest.approx(2.0 * dl.engine_torque, rel=1e-3)
    assert torque[0] == pytest.approx(2.0 * dl.engine_torque / (4 * 0.2 * 0.2), rel=1e-3)
    assert torque[0] == pytest.approx(3913.0, rel=0.005)
    stall_turbine = dl.turbine_torque
    # Idle, throttle 0: the (assumed) governor holds ~785 rpm; the creep is 2 x (ω/15)², ~60 N*m.
    dl.reset()
    creep = run_held(dl, [0.0] * 4, 0.0, 3.0)
    assert 770.0 < dl.engine_rpm < 800.0
    assert dl.turbine_torque == pytest.approx(2.0 * (dl.engine_speed / 15.0) ** 2, rel=1e-3)
    assert dl.turbine_torque < 0.12 * stall_turbine
    assert creep[0] == pytest.approx(376.0, rel=0.02)


@pytest.mark.parametrize(
    ("wheel_speed", "throttle"), [(2.0, 1.0), (6.0, 1.0), (9.0, 1.0), (6.0, 0.4), (9.5, 0.2)]
)
def test_output_power_never_exceeds_engine_power(wheel_speed: float, throttle: float) -> None:
    dl = Driveline(dt=DT)
    torque = run_held(dl, [wheel_speed] * 4, throttle, 10.0)
    out = float(torque.sum() * wheel_speed)
    tr = float(np.interp(dl.speed_ratio, DATA.ratio_sr, DATA.torque_ratio))
    assert 0.0 < dl.speed_ratio < 1.0
    assert 0.0 < out <= dl.engine_power
    # Steady crank: engine torque = impeller load, so the efficiency is TR(SR) * SR.
    assert dl.engine_torque == pytest.approx(dl.impeller_torque, rel=1e-3)
    assert out / dl.engine_power == pytest.approx(tr * dl.speed_ratio, rel=2e-3)


def test_gears_shift_at_the_turbine_shift_points() -> None:
    dl = Driveline(dt=DT)
    shifts: list[tuple[int, float]] = []
    speed, gear = 0.0, dl.gear
    for k in range(round(40.0 / DT)):  # 0 -> 40 -> 0 rad/s at 2 rad/s²
        speed = 2.0 * min(k * DT, 40.0 - k * DT)
        dl.step([speed] * 4, 0.5)
        if dl.gear != gear:
            shifts.append((dl.gear, speed))
            gear = dl.gear
    # Up above 2500 rpm of the in-gear shaft: wheel = 261.8 rad/s * g * c = 10.47 and 20.94 rad/s;
    # down below 1200 rpm: 125.7 * 0.8 * 0.2 = 20.11, then 125.7 * 0.4 * 0.2 = 10.05 rad/s.
    up, down = 2500 * RAD_S_PER_RPM, 1200 * RAD_S_PER_RPM
    assert [g for g, _ in shifts] == [2, 3, 2, 1]
    want = [up * 0.2 * 0.2, up * 0.4 * 0.2, down * 0.8 * 0.2, down * 0.4 * 0.2]
    np.testing.assert_allclose([s for _, s in shifts], want, atol=0.01)


def test_shift_latency_is_one_second_from_the_start() -> None:
    dl = Driveline(dt=DT)
    times: list[float] = []
    for k in range(round(3.0 / DT)):
        before = dl.gear
        dl.step([30.0] * 4, 1.0)
        if dl.gear != before:
            times.append(k * DT)
    np.testing.assert_allclose(times, [1.0, 2.0], atol=1.5 * DT)
    assert dl.gear == 3
    dl.reset()
    assert dl.gear == 1 and dl.engine_rpm == pytest.approx(800.0) and dl.since_shift == 0.0


def test_reverse_flow_brakes_the_turbine_and_is_continuous_through_sr_one() -> None:
    w_in = 250.0
    sr = np.linspace(0.9, 1.2, 301)
    turbine = np.array([converter(DATA, w_in, s * w_in)[1] for s in sr])
    assert turbine[0] > 0 and turbine[-1] < 0
    # At most ~7 N*m per 0.001 of SR; Chrono's sign flip at SR = 1 would be a 2 x 51 N*m jump here.
    assert np.max(np.abs(np.diff(turbine))) < 10.0
    assert converter(DATA, w_in, 1.1 * w_in)[1] == pytest.approx(-((w_in / 18.0) ** 2))


def test_the_compiled_step_is_the_reference_step() -> None:
    """`Driveline.step` (numba) against `step_reference` over a drive that shifts up and down, runs
    the turbine past the crank (reverse flow) and idles: every state value equal to 1e-12."""
    from plugins.vehicle.driveline import STATE

    rng = np.random.default_rng(0)
    compiled, reference = Driveline(), Driveline()
    t = np.arange(0.0, 12.0, compiled.dt)
    wheel = np.interp(t, [0, 4, 7, 9, 12], [0, 60, 90, 5, 0]) + rng.normal(0, 0.5, (4, t.size))
    throttle = np.where((t > 7) & (t < 9), 0.0, np.clip(np.sin(t) + 0.6, 0, 1))
    gears, ratios = set(), []
    for k in range(t.size):
        a = compiled.step(wheel[:, k], throttle[k])
        b = reference.step_reference(wheel[:, k], throttle[k])
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(compiled.state, reference.state, rtol=1e-12, atol=1e-9, err_msg=str(STATE))
        gears.add(compiled.gear)
        ratios.append(compiled.speed_ratio)
    assert gears == {1, 2, 3} and max(ratios) > 1.0 and min(ratios) < 0.5
