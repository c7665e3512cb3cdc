"""HMMWV driveline of shafts: engine, torque converter, 3-speed gearbox, three open differentials.

Data set: Chrono's *shafts* powertrain, the HMMWV C++ default, and nothing from the simple-map
six-speed one (its ratios, shift points and 0.5 s latency in `hmmwv.py` are not used here).
- Engine (`HMMWV_EngineShafts`, digest): the full-throttle map and loss table in `hmmwv.py`, used
  through `hmmwv.engine_torque`: T = throttle * map(rpm) + loss(rpm), as `powertrain.py` does. The rev
  cut-off is the map's own fade to −400 N*m at 2700 rpm, so under power the crank cannot pass
  about 2600 rpm. Crank inertia 1.1 kg*m² plus the gearbox input shaft 0.5 (the impeller side).
- Gearbox (`HMMWV_AutomaticTransmissionShafts.cpp`; only ratios, shift rpm and latency are in the
  digest): ratios 0.2 / 0.4 / 0.8 (output/input speed), upshift above 2500 rpm and downshift below
  1200 rpm of the in-gear (turbine) shaft, at most one shift per 1.0 s counted from t = 0, as in
  Chrono. In-gear shaft 0.3 kg*m², output shaft 0.5 kg*m². No reverse (the driver has none).
- Converter: capacity factor K = 15, 15, 15, 16, 18, 35 at speed ratio SR = 0, .25, .5, .75, .9, 1
  and torque ratio TR = 2, 1.8, 1.5, 1.15, 1 at SR = 0, .25, .5, .75, 1. Impeller torque
  (ω_engine / K(SR))², ω in rad/s; turbine torque TR(SR) times that, so the multiplication is 2.0 at
  stall (SR = 0), whatever the engine speed. Past SR = 1 the flow reverses (Chrono's rule: K read at
  2 − SR, TR = 1, the torque brakes the turbine). Chrono flips the sign at SR = 1 in one step; here
  it is ramped over SR 1 → 1.02 (a regularisation, not data) so the crank does not chatter there.
- Driveline (`HMMWV_Driveline4WD`): central, front and rear differentials open (Willis −1), conical
  gear 0.2 front and rear; propeller shaft and front / rear shafts 0.5 kg*m², differential boxes
  0.6. Chrono's 4WD template declares the central box but uses the driveshaft as its carrier; its
  0.6 is counted here on the driveshaft. Axle shafts 0.4 kg*m² each (suspension data) spin with the
  wheels. The gears are lossless, as in Chrono's shafts (the 0.9 efficiency in `hmmwv.py` is an
  assumption of the old model and is not used). Brakes stay with the backend, as now (4000 N*m).
- Idle: not in the data (Chrono's shafts engine has no idle control and runs down at zero
  throttle). A proportional governor adds throttle below `hmmwv.HMMWV.idle_rpm` (assumed 800 rpm).

Kinematics (wheel spin speeds w = fl, fr, rl, rr, given each step by the wheel bodies). An open
differential's carrier turns at the mean of its two outputs and sends half its torque to each:
    ω_front_box = (w_fl + w_fr)/2,   ω_rear_box = (w_rl + w_rr)/2,
    ω_front_shaft = ω_front_box / c,  ω_rear_shaft = ω_rear_box / c    (c = 0.2, conical gear)
    ω_driveshaft = (ω_front_shaft + ω_rear_shaft)/2 = mean(w) / c,   ω_turbine = ω_driveshaft / g.
Torque flows back the other way: the turbine torque T_t gives the driveshaft T_t / g, each of the
front and rear shafts half of it, each box that over c, each wheel half of that:
    T_wheel = T_t / (4 g c)   on all four wheels, whatever their speeds.
The power out, Σ T_wheel w_i = T_t ω_turbine, so the differentials pass power without loss.

Inertias. Everything after the converter is geared rigidly to the wheels, so it has no speed of its
own: its inertia belongs in the wheels' mass matrix, M_d = 0.4 I + J_box (f fᵀ + r rᵀ) + J_mean m mᵀ,
with f = (½, ½, 0, 0), r = (0, 0, ½, ½), m = (¼, ¼, ¼, ¼), J_box = 0.6 + 0.5/c² = 13.1 kg*m² on each
axle carrier and J_mean = (0.3/g² + 0.5 + 0.5 + 0.6)/c² on the mean wheel speed (227.5 kg*m² in 1st,
51.7 in 3rd). `lumped_inertias` and `wheel_inertia_matrix` give them; the host adds them to its wheel
dynamics (`step` returns torques for massless shafts, so nothing is counted twice). An explicit
correction from measured wheel accelerations would be unstable here: the reflected inertia is
several times the 7.3 kg*m² of a wheel in 1st gear. Only the crank is integrated here, with the
velocity update of semi-implicit Euler at the physics step: the converter torque is evaluated at the
step's speeds, applied unchanged to the crank and (through the gears) to the wheels, and the crank
speed is advanced, as MuJoCo advances the wheels under the same torques.

Lifted wheel. Because the open differentials force equal torque on all four wheels, a wheel with
almost no load torque reacts T_wheel only with its inertia (wheel and axle shaft, J_w = 7.7 kg*m², and
its share of the box it drives), so it accelerates; its spin raises the mean wheel speed, hence the
turbine speed, hence SR, and the converter's torque falls towards what that wheel can react: its
inertia torque while it spins up, its drag once it spins steadily (near 4 g c times the crank speed:
about 44 rad/s in 1st, 175 in 3rd). The loaded wheels receive that same torque, which is not small
while the free wheel spins up: by M_d above, the three of them push the vehicle with
(3 J_w + J_box/2)·dω/dt / r, so it gains about (3 J_w + J_box/2)·Δω / (r·m), roughly 1 m/s by the time
the free wheel reaches 1st gear's 44 rad/s and 2-3 m/s once its spin has shifted the gearbox up.
The old model gave T/4 too but had no engine or converter dynamics and multiplied torque at idle,
not at stall.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from plugins.vehicle.hmmwv import HMMWV, engine_torque

RAD_S_PER_RPM = 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class ShaftsData:
    """Chrono's HMMWV shafts powertrain and 4WD shafts driveline (SI; speeds in rpm where named)."""

    engine_inertia: float = 1.1 + 0.5  # crank (EngineShafts) + gearbox input shaft (impeller)
    ingear_inertia: float = 0.3  # converter turbine to gears
    driveshaft_inertia: float = 0.5 + 0.5 + 0.6  # gearbox output + propeller shaft + central box
    axle_shaft_inertia: float = 0.5  # front and rear shafts, central diff to conical gears
    diff_box_inertia: float = 0.6  # front and rear differential boxes (carriers)
    wheel_axle_inertia: float = 0.4  # suspension axle shaft, one per wheel
    gear_ratios: tuple[float, ...] = (0.2, 0.4, 0.8)  # output / input speed
    upshift_rpm: float = 2500.0  # in-gear shaft speed
    downshift_rpm: float = 1200.0
    shift_latency: float = 1.0  # s
    capacity_sr: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 0.9, 1.0)
    capacity_k: tuple[float, ...] = (15.0, 15.0, 15.0, 16.0, 18.0, 35.0)  # rad/s per sqrt(N*m)
    ratio_sr: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    torque_ratio: tuple[float, ...] = (2.0, 1.8, 1.5, 1.15, 1.0)
    reverse_flow_band: float = 0.02  # SR width of the ramp through SR = 1 (regularisation)
    idle_gain: float = 10.0  # governor throttle per relative speed deficit below idle (assumed)


def converter(data: ShaftsData, w_in: float, w_out: float) -> tuple[float, float, float]:
    """(impeller torque, turbine torque, speed ratio) of the torque converter, N*m and rad/s.

    The impeller torque loads the engine (positive: the engine drives); the turbine torque drives
    the in-gear shaft. A backward-turning impeller transmits nothing; a backward turbine reads as
    stall (SR = 0).
    """
    if w_in <= 1e-9:
        return 0.0, 0.0, 0.0
    sr = max(w_out / w_in, 0.0)
    if sr <= 1.0:
        k = float(np.interp(sr, data.capacity_sr, data.capacity_k))
        t_in = (w_in / k) ** 2
        return t_in, float(np.interp(sr, data.ratio_sr, data.torque_ratio)) * t_in, sr
    k = float(np.interp(max(2.0 - sr, 0.0), data.capacity_sr, data.capacity_k))
    sign = 1.0 - 2.0 * min((sr - 1.0) / data.reverse_flow_band, 1.0)
    t_in = sign * (w_in / k) ** 2
    return t_in, t_in, sr


STATE = (
    "gear_index", "since_shift", "engine_speed", "engine_torque", "impeller_torque", "turbine_torque",
    "speed_ratio", "throttle", "output_torque", "axle_torque", "front_box_speed", "rear_box_speed",
    "front_shaft_speed", "rear_shaft_speed", "driveshaft_speed", "turbine_speed",
)  # fmt: skip
"""The driveline's state and what it logs, in the order of `Driveline.state` (the compiled step's)."""


class _Slot:
    """An attribute stored in the owner's ``state`` array at `STATE`'s index of its name."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.index = STATE.index(name)

    def __get__(self, obj: Driveline, owner: type | None = None) -> float:
        return float(obj.state[self.index])

    def __set__(self, obj: Driveline, value: float) -> None:
        obj.state[self.index] = value


class _IntSlot(_Slot):
    def __get__(self, obj: Driveline, owner: type | None = None) -> int:
        return int(obj.state[self.index])


class Driveline:
    """Engine + converter + gearbox + open differentials; call `step` once per physics step.

    State: crank speed, gear, time since the last shift. The shafts after the converter follow the
    wheels (see the module docstring); their speeds are kept as attributes for logging.
    """

    compiled = True
    """False: `step` runs `step_reference` (plain Python and numpy; the tests' reference)."""

    gear_index = _IntSlot()
    """Engaged gear, 0-based."""
    since_shift, engine_speed, engine_torque = _Slot(), _Slot(), _Slot()
    impeller_torque, turbine_torque, speed_ratio, throttle = _Slot(), _Slot(), _Slot(), _Slot()
    output_torque, axle_torque = _Slot(), _Slot()
    front_box_speed, rear_box_speed, front_shaft_speed = _Slot(), _Slot(), _Slot()
    rear_shaft_speed, driveshaft_speed, turbine_speed = _Slot(), _Slot(), _Slot()

    def __init__(self, spec: HMMWV | None = None, data: ShaftsData | None = None, dt: float = 0.002) -> None:
        self.spec = spec if spec is not None else HMMWV()
        self.data = data if data is not None else ShaftsData()
        self.dt = dt
        self.conical = self.spec.conical_ratio  # 0.2 front and rear, the same in both data sets
        d, spec = self.data, self.spec
        tables = (d.gear_ratios, spec.engine_map_rpm, spec.engine_map_torque, spec.engine_loss_rpm,
                  spec.engine_loss_torque, d.capacity_sr, d.capacity_k, d.ratio_sr, d.torque_ratio)  # fmt: skip
        self.tables = np.zeros((len(tables), max(len(t) for t in tables)))
        for row, values in zip(self.tables, tables, strict=True):
            row[: len(values)] = values
        self.lengths = np.array([len(t) for t in tables], dtype=np.int64)
        self.constants = np.array([
            d.upshift_rpm * RAD_S_PER_RPM, d.downshift_rpm * RAD_S_PER_RPM, d.shift_latency,
            spec.idle_rpm * RAD_S_PER_RPM, d.idle_gain, d.reverse_flow_band, self.conical, d.engine_inertia, dt,
        ])  # fmt: skip
        self.state = np.zeros(len(STATE))
        self.reset()

    def reset(self, wheel_speeds: Sequence[float] | np.ndarray | None = None) -> None:
        """First gear, crank at idle, shift timer at zero; shaft speeds from `wheel_speeds`."""
        self.gear_index = 0
        self.since_shift = 0.0
        self.engine_speed = self.spec.idle_rpm * RAD_S_PER_RPM
        self.engine_torque = 0.0  # crank torque from the map and losses, N*m
        self.impeller_torque = 0.0
        self.turbine_torque = 0.0
        self.output_torque = 0.0  # gearbox output (driveshaft) torque, N*m
        self.speed_ratio = 0.0
        self.throttle = 0.0  # after the idle governor
        self.axle_torque = 0.0
        self._kinematics(np.zeros(4) if wheel_speeds is None else np.asarray(wheel_speeds, dtype=float))

    @property
    def wheel_torque(self) -> np.ndarray:
        """The drive torque on each wheel spin (fl, fr, rl, rr; equal: open differentials), N*m."""
        return np.full(4, self.axle_torque)

    @property
    def gear(self) -> int:
        """Current forward gear, 1-based."""
        return self.gear_index + 1

    @property
    def gear_ratio(self) -> float:
        return self.data.gear_ratios[self.gear_index]

    @property
    def engine_rpm(self) -> float:
        return self.engine_speed / RAD_S_PER_RPM

    @property
    def engine_power(self) -> float:
        """Crank torque times crank speed, W."""
        return self.engine_torque * self.engine_speed

    def lumped_inertias(self, gear_index: int | None = None) -> tuple[float, float, float]:
        """Driveline inertia lumped on (front box, rear box, mean wheel) speeds, kg*m².

        Front: box + front shaft reflected through the conical gear (ω_shaft = ω_box / c); rear the
        same; mean: in-gear shaft through the gear and the conical gear, plus the driveshaft parts,
        all turning at mean(w)/c (times 1/g for the in-gear shaft). The wheel axles (0.4 each) come
        on top, on the wheels' own speeds.
        """
        d, c = self.data, self.conical
        g = d.gear_ratios[self.gear_index if gear_index is None else gear_index]
        box = d.diff_box_inertia + d.axle_shaft_inertia / c**2
        mean = (d.ingear_inertia / g**2 + d.driveshaft_inertia) / c**2
        return box, box, mean

    def wheel_inertia_matrix(self, gear_index: int | None = None) -> np.ndarray:
        """The driveline's 4x4 contribution to the mass matrix of the wheel spins (fl, fr, rl, rr)."""
        front, rear, mean = self.lumped_inertias(gear_index)
        f = np.array([0.5, 0.5, 0.0, 0.0])
        r = np.array([0.0, 0.0, 0.5, 0.5])
        m = np.full(4, 0.25)
        return (
            self.data.wheel_axle_inertia * np.eye(4)
            + front * np.outer(f, f)
            + rear * np.outer(r, r)
            + mean * np.outer(m, m)
        )

    def _kinematics(self, w: np.ndarray) -> None:
        c = self.conical
        self.front_box_speed = 0.5 * float(w[0] + w[1])
        self.rear_box_speed = 0.5 * float(w[2] + w[3])
        self.front_shaft_speed = self.front_box_speed / c
        self.rear_shaft_speed = self.rear_box_speed / c
        self.driveshaft_speed = 0.5 * (self.front_shaft_speed + self.rear_shaft_speed)
        self.turbine_speed = self.driveshaft_speed / self.gear_ratio

    def _shift(self) -> None:
        d = self.data
        if self.since_shift < d.shift_latency:
            return
        if self.turbine_speed > d.upshift_rpm * RAD_S_PER_RPM:
            if self.gear_index < len(d.gear_ratios) - 1:
                self.gear_index += 1
                self.since_shift = 0.0
        elif self.turbine_speed < d.downshift_rpm * RAD_S_PER_RPM and self.gear_index > 0:
            self.gear_index -= 1
            self.since_shift = 0.0

    def step(self, wheel_speeds: Sequence[float] | np.ndarray, throttle: float) -> np.ndarray:
        """Drive torques (N*m) on the four wheel spins for this physics step, then advance the crank.

        Args:
            wheel_speeds: Spin rates of fl, fr, rl, rr (rad/s, positive rolling forward).
            throttle: Pedal in [0, 1].
        """
        if not self.compiled:
            return self.step_reference(wheel_speeds, throttle)
        w = np.asarray(wheel_speeds, dtype=np.float64)
        shafts_step(w, float(throttle), self.state, self.tables, self.lengths, self.constants)
        return np.full(4, self.state[9])

    def step_reference(self, wheel_speeds: Sequence[float] | np.ndarray, throttle: float) -> np.ndarray:
        """`step` in plain Python and numpy."""
        d, spec = self.data, self.spec
        w = np.asarray(wheel_speeds, dtype=float)
        self._kinematics(w)
        self._shift()
        self.turbine_speed = self.driveshaft_speed / self.gear_ratio
        idle = spec.idle_rpm * RAD_S_PER_RPM
        governor = min(1.0, d.idle_gain * max(0.0, idle - self.engine_speed) / idle)
        self.throttle = max(min(max(throttle, 0.0), 1.0), governor)
        self.engine_torque = float(engine_torque(spec, self.engine_rpm, self.throttle))
        self.impeller_torque, self.turbine_torque, self.speed_ratio = converter(
            d, self.engine_speed, self.turbine_speed
        )
        self.output_torque = self.turbine_torque / self.gear_ratio
        self.axle_torque = self.output_torque / (4.0 * self.conical)
        accel = (self.engine_torque - self.impeller_torque) / d.engine_inertia
        self.engine_speed = max(self.engine_speed + self.dt * accel, 0.0)
        self.since_shift += self.dt
        return self.wheel_torque


@numba.njit(cache=True)
def _interp(x: float, xs: np.ndarray, ys: np.ndarray, n: int) -> float:
    """``np.interp(x, xs[:n], ys[:n])`` for increasing `xs`: held at the ends, linear between."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    j = 0
    while x >= xs[j + 1]:
        j += 1
    if x == xs[j]:
        return ys[j]
    slope = (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j])
    return slope * (x - xs[j]) + ys[j]


@numba.njit(cache=True)
def shafts_step(w, throttle, state, tables, lengths, constants):
    """`Driveline.step_reference`, compiled: advances `state` (`STATE`'s order) in place.

    `tables`: rows gear ratios, engine map rpm and torque, loss rpm and torque, converter capacity SR
    and K, torque-ratio SR and TR, each `lengths` long; `constants`: upshift and downshift speeds,
    shift latency, idle speed (rad/s), idle gain, reverse-flow band, conical ratio, crank inertia, dt.
    """
    upshift, downshift, latency, idle, idle_gain, band, conical, inertia, dt = (
        constants[0], constants[1], constants[2], constants[3], constants[4], constants[5], constants[6],
        constants[7], constants[8],
    )  # fmt: skip
    ratios = tables[0]
    gear = int(state[0])
    since_shift, engine_speed = state[1], state[2]
    front_box = 0.5 * (w[0] + w[1])
    rear_box = 0.5 * (w[2] + w[3])
    front_shaft = front_box / conical
    rear_shaft = rear_box / conical
    driveshaft = 0.5 * (front_shaft + rear_shaft)
    turbine = driveshaft / ratios[gear]
    if since_shift >= latency:
        if turbine > upshift:
            if gear < lengths[0] - 1:
                gear += 1
                since_shift = 0.0
        elif turbine < downshift and gear > 0:
            gear -= 1
            since_shift = 0.0
    ratio = ratios[gear]
    turbine = driveshaft / ratio
    governor = min(1.0, idle_gain * max(0.0, idle - engine_speed) / idle)
    pedal = max(min(max(throttle, 0.0), 1.0), governor)
    rpm = engine_speed / RAD_S_PER_RPM
    crank = pedal * _interp(rpm, tables[1], tables[2], lengths[1]) + _interp(
        rpm, tables[3], tables[4], lengths[3]
    )
    if engine_speed <= 1e-9:
        impeller, turbine_torque, sr = 0.0, 0.0, 0.0
    else:
        sr = max(turbine / engine_speed, 0.0)
        if sr <= 1.0:
            impeller = (engine_speed / _interp(sr, tables[5], tables[6], lengths[5])) ** 2
            turbine_torque = _interp(sr, tables[7], tables[8], lengths[7]) * impeller
        else:
            k = _interp(max(2.0 - sr, 0.0), tables[5], tables[6], lengths[5])
            sign = 1.0 - 2.0 * min((sr - 1.0) / band, 1.0)
            impeller = sign * (engine_speed / k) ** 2
            turbine_torque = impeller
    output = turbine_torque / ratio
    state[0], state[1] = gear, since_shift + dt
    state[2] = max(engine_speed + dt * ((crank - impeller) / inertia), 0.0)
    state[3], state[4], state[5], state[6], state[7] = crank, impeller, turbine_torque, sr, pedal
    state[8], state[9] = output, output / (4.0 * conical)
    state[10], state[11], state[12], state[13] = front_box, rear_box, front_shaft, rear_shaft
    state[14], state[15] = driveshaft, turbine
