"""The HMMWV tested as a vehicle: each measured number printed beside its target (issue 21).

    .venv/bin/python scripts/vehicle_tests.py [--json OUT] [--only NAME ...]

Every test drives `plugins.vehicle.backend.VehicleSim` (the simulator the datasets come from) with
its own closed-loop driver and reads the backend's signals. The targets come from the vehicle's own
numbers (`plugins.vehicle.hmmwv.HMMWV`, the MuJoCo model's masses and centre of mass) or from the
closed forms named beside them; the real vehicle's figures are printed for comparison only.

- static: tyre deflection under the static corner load against Fz/Cz (TMeasy Cz of Chrono's two HMMWV
  sets); static soil sinkage against Bekker's pressure-sinkage law integrated over the footprint of a
  rigid wheel at rest (`static_sinkage`).
- tyre_rig: one tyre of the backend's contact (`plugins.vehicle.tyres`, relaxation settled) held at
  the deflection of pn and of 2pn on flat ground at 10 m/s, swept over longitudinal and lateral slip:
  the initial slopes, the maxima and the slips of the maxima against the TMeasy set's values.
- drawbar: one rigid wheel of the HMMWV's size under 6.5 kN rolling at 2 m/s over fresh SCM soil (the
  backend's soil model, `SoilGrid.wheel`, vertical equilibrium by a 120 kg hub) at slips 0.05-0.5:
  drawbar pull against Bekker-Wong-Janosi: thrust (b·L·c + W·tan φ)(1 − K/(i·L)(1 − e^(−i·L/K))),
  compaction resistance b·k·z0^(n+1)/(n+1), L = √(D·z0), z0 Bekker's rolling sinkage. The backend's
  2.5 cm grid is judged; slips 0.05 and 0.1 on Chrono's demo grid (5 cm) are printed beside it.
- turn: lateral load transfer in a steady turn against m·a_y·h/track (and each axle's share).
- braking: the front axle's load gain under full braking against m·a_x·h/wheelbase.
- split_mu: one front tyre on a frictionless patch (its TMeasy friction scaled to 0; a lifted wheel
  reacts no torque either): full throttle for 3 s; open differentials spin that wheel and the
  vehicle gains < 0.5 m/s.
- top_speed: full throttle on flat; the top speed against the one the torque map, converter, top
  gear, drag, rolling resistance and engine cut-off allow; 0-50 km/h time.
- understeer: a constant steering command at rising speeds; the understeer gradient
  d(δ − L·r/v)/d(a_y), positive for understeer.
- bumpy: the excitation's episodes on the bumpy terrain; rollovers counted.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from plugins.vehicle.backend import CATALOG, TYRE, TerrainParams, VehicleParams, VehicleSim
from plugins.vehicle.driveline import RAD_S_PER_RPM, Driveline, converter
from plugins.vehicle.hmmwv import HMMWV, engine_torque
from plugins.vehicle.soil import SoilGrid, SoilParams
from plugins.vehicle.tyres import TyreContact, flat_ground

DT = 0.02
CORNERS = ("fl", "fr", "rl", "rr")
CZ = {"json": 235_455.0, "cpp": 411_121.0}
"""TMeasy vertical stiffness (N/m) of Chrono's two HMMWV sets (digest, Wheel and tyres)."""
G = 9.81
Row = dict[str, Any]


class Drive:
    """A VehicleSim read by signal name, with a speed-holding throttle."""

    def __init__(self, terrain: str = "flat", seed: int = 0, **regime: Any) -> None:
        self.sim = VehicleSim(VehicleParams(), TerrainParams(terrain=terrain, **regime), seed, DT)  # type: ignore[arg-type]
        self.sim.reset()
        self.signals = self.read()
        self.info: Any = None

    def read(self) -> dict[str, float]:
        return dict(zip(CATALOG.names, self.sim.read().tolist(), strict=True))

    def step(self, steering: float, throttle: float, braking: float) -> dict[str, float]:
        self.info = self.sim.step(np.array([steering, throttle, braking]))
        self.signals = self.read()
        return self.signals

    def hold(self, speed: float, steering: float, seconds: float) -> list[dict[str, float]]:
        """Hold `speed` (m/s, P throttle, brake when 1 m/s over) with a constant steering command."""
        out = []
        for _ in range(round(seconds / DT)):
            error = speed - self.signals["chassis.vel_body.x"]
            self.step(
                steering, float(np.clip(0.4 * error, 0.0, 1.0)), float(np.clip(-0.3 * (error + 1.0), 0, 1))
            )
            out.append(self.signals)
        return out

    def mass_and_cg(self) -> tuple[float, float]:
        """Total mass (kg) and centre-of-mass height above the ground (m) of the MuJoCo model."""
        m, d = self.sim.model, self.sim.data
        return float(m.body_subtreemass[0]), float(d.subtree_com[0][2])


def normals(rows: list[dict[str, float]]) -> np.ndarray:
    return np.array([[r[f"wheel.{c}.normal_force"] for c in CORNERS] for r in rows]).mean(axis=0)


def static_sinkage(load: float, radius: float, width: float, k: float, n: float) -> float:
    """Sinkage z0 (m) of a rigid wheel at rest under `load`: Bekker's pressure k·z^n integrated over
    the whole footprint under the circle, W = b·∫ k·(z0 − (R − √(R² − x²)))^n dx (both halves: a wheel at
    rest loads its front and rear alike; the rolling closed form loads the front half only)."""
    low, high = 1e-5, radius
    for _ in range(80):
        z0 = 0.5 * (low + high)
        half = math.sqrt(radius**2 - (radius - z0) ** 2)
        x = np.linspace(-half, half, 4001)
        depth = np.maximum(z0 - (radius - np.sqrt(radius**2 - x**2)), 0.0)
        carried = width * k * float(np.trapezoid(depth**n, x))
        low, high = (z0, high) if carried < load else (low, z0)
    return 0.5 * (low + high)


def static() -> list[Row]:
    out: list[Row] = []
    car = Drive()
    fz = np.array([car.signals[f"wheel.{c}.normal_force"] for c in CORNERS])
    spec = car.sim.spec
    heights = np.array([car.sim.data.xpos[body][2] for body in car.sim.wheels])
    deflection = TYRE.r0 - heights
    for name, cz in CZ.items():
        target = fz / cz
        used = (
            abs(cz - TYRE.cz) < 1.0
        )  # the backend's tyre is one of the two sets; the other is for comparison
        out.append({"test": "static", "quantity": f"tyre deflection, front / rear (m), Cz {name} {cz:.0f} N/m"
                    + ("" if used else " (the other set, not the backend's)"),
                    "measured": [float(deflection[0]), float(deflection[2])], "target": [float(target[0]), float(target[2])],
                    "tolerance": "10 %" if used else "printed",
                    "pass": bool(np.all(np.abs(deflection - target) <= 0.1 * target)) if used else None})  # fmt: skip
    soil = Drive("soft_soil")
    params = soil.sim.soil_params
    assert params is not None
    for k, c in ((0, "front"), (2, "rear")):
        load = soil.signals[f"wheel.{CORNERS[k]}.normal_force"]
        sinkage = soil.signals[f"wheel.{CORNERS[k]}.sinkage"]
        sink_target = static_sinkage(
            load, spec.tire_radius, spec.tire_width, params.k_c / spec.tire_width + params.k_phi, params.n
        )
        out.append({"test": "static", "quantity": f"soil sinkage, {c} wheel at {load:.0f} N (m)", "measured": sinkage,
                    "target": sink_target, "tolerance": "10 %", "pass": abs(sinkage - sink_target) <= 0.1 * sink_target})  # fmt: skip
    return out


def rig_curve(load: float, axis: str, slips: np.ndarray, speed: float = 10.0) -> np.ndarray:
    """Steady force (N) of one tyre at `load` along `axis` ("x" or "y") at each of `slips` (TMeasy's
    slip definitions), four slips at a time on the four wheels of a `TyreContact`."""
    out = []
    for start in range(0, len(slips), 4):
        batch = np.resize(slips[start : start + 4], 4)
        tyres = TyreContact(flat_ground(), TYRE, 0.002)
        deflection = load / TYRE.cz
        radius = TYRE.r0 - deflection / 3
        centres = np.tile([0.0, 0.0, TYRE.r0 - deflection], (4, 1))
        axes = np.tile([0.0, 1.0, 0.0], (4, 1))
        velocity = np.tile([speed, 0.0, 0.0], (4, 1))
        if axis == "x":  # (r·Ω − v) / (r·|Ω| + v_N) = s
            spin = (speed + batch * TYRE.v_n) / (radius * (1.0 - batch))
        else:  # free rolling, sideways speed: −v_y / (r·|Ω| + v_N) = s
            spin = np.full(4, speed / radius)
            velocity[:, 1] = -batch * (speed + TYRE.v_n)
        for _ in range(500):  # 1 s: the tread deflections settle
            force, _, _, _ = tyres.step(centres, axes, velocity, spin[:, None] * axes, spin, np.ones(4))
        out.append(force[: min(4, len(slips) - start), 0 if axis == "x" else 1])
    return np.concatenate(out)


def tyre_rig() -> list[Row]:
    rows: list[Row] = []
    for load, tag in ((TYRE.pn, "pn"), (2 * TYRE.pn, "p2n")):
        for axis in ("x", "y"):
            slope, peak, where = (
                getattr(TYRE, f"{name}_{tag}") for name in (f"df{axis}0", f"f{axis}m", f"s{axis}m")
            )
            small = rig_curve(load, axis, np.array([1e-4]))[0] / 1e-4
            slips = np.arange(0.002, 2.5 * where, 0.002)
            curve = rig_curve(load, axis, slips)
            measured = [small, float(curve.max()), float(slips[curve.argmax()])]
            target = [slope, peak, where]
            rows.append({"test": "tyre_rig", "quantity": f"F{axis} at Fz = {tag} ({load:.0f} N): initial slope (N), "
                         "maximum (N), slip of the maximum", "measured": measured, "target": target,
                         "tolerance": "10 %", "pass": all(abs(m - t) <= 0.1 * t for m, t in zip(measured, target, strict=True))})  # fmt: skip
    return rows


def drawbar(load: float = 6500.0, speed: float = 2.0) -> list[Row]:
    rows = _drawbar(SoilParams(), load, speed)
    coarse = _drawbar(replace(SoilParams(), grid=0.05), load, speed, slips=(0.05, 0.1))
    for row in coarse:  # why the backend's grid is finer than Chrono's demo: printed, not judged
        row.update(
            quantity=row["quantity"].replace("drawbar pull", "on Chrono's 5 cm grid:"), tolerance="printed"
        )
        row["pass"] = None
    return rows + coarse


def _drawbar(
    p: SoilParams, load: float, speed: float, slips: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3, 0.5)
) -> list[Row]:
    spec, dt, hub = HMMWV(), 0.002, 120.0
    radius, width = spec.tire_radius, spec.tire_width
    k, n = p.k_c / width + p.k_phi, p.n
    z0 = (3 * load / ((3 - n) * (p.k_c + width * p.k_phi) * math.sqrt(2 * radius))) ** (2 / (2 * n + 1))
    length = math.sqrt(2 * radius * z0)
    resistance = width * k * z0 ** (n + 1) / (n + 1)
    rows: list[Row] = []
    for slip in slips:
        grid, height, climb, x = SoilGrid(p), radius - 0.03, 0.0, 0.0
        spin = speed / (radius * (1 - slip))
        pulls = []
        for step in range(1500):
            contact = grid.wheel(np.array([x, 0.0, height]), np.array([0.0, 1.0, 0.0]), np.array([speed, 0.0, climb]),
                                 np.array([0.0, spin, 0.0]), radius, width)  # fmt: skip
            climb = 0.995 * (climb + dt * (contact.force[2] - load) / hub)  # light damping settles the hub
            height, x = height + dt * climb, x + dt * speed
            if step >= 1000:
                pulls.append(contact.force[0])
        thrust = (width * length * p.cohesion + load * math.tan(math.radians(p.friction_angle_deg))) * (
            1 - p.janosi_k / (slip * length) * (1 - math.exp(-slip * length / p.janosi_k))
        )
        target, pull = thrust - resistance, float(np.mean(pulls))
        rows.append({"test": "drawbar", "quantity": f"drawbar pull at slip {slip:g} (N), sinkage {radius - height:.3f} "
                     f"m (Bekker's rolling z0 {z0:.3f})", "measured": pull, "target": target, "tolerance": "15 %",
                     "pass": abs(pull - target) <= 0.15 * abs(target)})  # fmt: skip
    return rows


def turn() -> list[Row]:
    car = Drive()
    mass, height = car.mass_and_cg()
    spec = car.sim.spec
    car.hold(10.0, 0.25, 12.0)
    rows = car.hold(10.0, 0.25, 4.0)
    fz = normals(rows)
    a_y = float(np.mean([r["chassis.vel_body.x"] * r["chassis.ang_vel_body.z"] for r in rows]))
    # Load moves to the outer (right, for a left turn) wheels: (F_outer - F_inner) / 2 per axle.
    front, rear = (fz[1] - fz[0]) / 2, (fz[3] - fz[2]) / 2
    if a_y < 0:
        front, rear = -front, -rear
    target = mass * abs(a_y) * height / spec.track
    total = front + rear
    return [{"test": "turn", "quantity": f"lateral load transfer at a_y {a_y:.2f} m/s^2 (N); front share {front / total:.0%}",
             "measured": float(total), "target": target, "tolerance": "15 %", "pass": abs(total - target) <= 0.15 * target}]  # fmt: skip


def braking() -> list[Row]:
    car = Drive()
    mass, height = car.mass_and_cg()
    spec = car.sim.spec
    car.hold(15.0, 0.0, 10.0)
    still = normals(car.hold(15.0, 0.0, 2.0))
    rows = []
    for _ in range(round(1.5 / DT)):
        rows.append(car.step(0.0, 0.0, 1.0))
        if rows[-1]["chassis.vel_body.x"] < 3.0:
            break
    window = rows[round(0.4 / DT) :]
    speeds = np.array([r["chassis.vel_body.x"] for r in window])
    a_x = float(-(speeds[-1] - speeds[0]) / (DT * (len(speeds) - 1)))
    gain = float(normals(window)[:2].sum() - still[:2].sum())
    target = mass * a_x * height / spec.wheelbase
    return [{"test": "braking", "quantity": f"front axle load gain at a_x -{a_x:.2f} m/s^2 (N)", "measured": gain,
             "target": target, "tolerance": "15 %", "pass": abs(gain - target) <= 0.15 * target}]  # fmt: skip


def split_mu() -> list[Row]:
    car = Drive()
    car.sim.mu_scale[0] = 0.0  # the FL tyre on a frictionless patch (it then reacts no torque)
    car.sim.reset()
    car.signals = car.read()
    start = car.signals["chassis.vel_body.x"]
    rows = [car.step(0.0, 1.0, 0.0) for _ in range(round(3.0 / DT))]
    gain = rows[-1]["chassis.vel_body.x"] - start
    spin = rows[-1]["wheel.fl.omega"], float(np.mean([rows[-1][f"wheel.{c}.omega"] for c in CORNERS[1:]]))
    # Open differentials give each gripping wheel the torque the free wheel reacts while it spins up. By
    # the driveline's wheel mass matrix (plugins.vehicle.driveline: 0.4 I + J_box (f f' + r r') + J_mean m m')
    # the three push with (3 J_w + J_box/2)·dω/dt (J_w: wheel and axle shaft; the mean shaft's inertia
    # loads all four wheels alike and pushes nothing), so the vehicle gains about that times Δω over r·m;
    # it stays under the bar only while Δω stays under `limit`.
    mass, _ = car.mass_and_cg()
    box, _, _ = car.sim.driveline.lumped_inertias(0)
    push = 3 * (car.sim.spec.wheel_inertia[1] + car.sim.driveline.data.wheel_axle_inertia) + box / 2
    bound, limit = push * spin[0] / (TYRE.r0 * mass), 0.5 * TYRE.r0 * mass / push
    return [{"test": "split_mu", "quantity": f"speed gained in 3 s, FL on zero friction (m/s); FL / others "
             f"{spin[0]:.0f} / {spin[1]:.1f} rad/s; spin-up push (3 J_w + J_box/2)·Δω/(r·m) {bound:.2f} m/s "
             f"(3 J_w + J_box/2 = {push:.1f} kg·m²; under 0.5 m/s needs Δω < {limit:.0f} rad/s)",
             "measured": float(gain), "target": 0.5, "tolerance": "below", "pass": gain < 0.5}]  # fmt: skip


def predicted_top_speed(spec: HMMWV, mass: float) -> float:
    """Speed (m/s) where the top gear's wheel force meets drag and rolling resistance.

    At each speed the crank runs where its full-throttle torque (map plus losses, with the map's
    cut-off) equals the converter's impeller torque; the wheels get the turbine torque through the
    top gear and the conical gears (lossless shafts). Tyre rolling radius: the unloaded one.
    """
    drive = Driveline(spec)
    data, radius = drive.data, TYRE.r0
    top = data.gear_ratios[-1]
    best = 0.0
    for v in np.arange(1.0, 60.0, 0.01):
        turbine = v / radius / (drive.conical * top)
        low, high = turbine, 4000 * RAD_S_PER_RPM  # the crank turns at least as fast as the turbine
        for _ in range(60):
            mid = 0.5 * (low + high)
            surplus = float(engine_torque(spec, mid / RAD_S_PER_RPM, 1.0)) - converter(data, mid, turbine)[0]
            low, high = (mid, high) if surplus > 0 else (low, mid)
        force = converter(data, low, turbine)[1] / (top * drive.conical) / radius
        resist = 0.5 * spec.air_density * spec.drag_area * v * v + TYRE.rr * mass * G
        if force < resist:
            break
        best = float(v)
    return best


def top_speed() -> list[Row]:
    car = Drive()
    mass, _ = car.mass_and_cg()
    speeds, t50 = [], math.nan
    for k in range(round(120.0 / DT)):
        speeds.append(car.step(0.0, 1.0, 0.0)["chassis.vel_body.x"])
        if math.isnan(t50) and speeds[-1] >= 50 / 3.6:
            t50 = (k + 1) * DT
    top = float(np.mean(speeds[-round(5.0 / DT) :]))
    target = predicted_top_speed(car.sim.spec, mass)
    return [
        {"test": "top_speed", "quantity": "top speed on flat (m/s); the real HMMWV: about 31", "measured": top,
         "target": target, "tolerance": "10 %", "pass": abs(top - target) <= 0.1 * target},
        {"test": "top_speed", "quantity": "0-50 km/h (s)", "measured": t50, "target": None, "tolerance": "printed",
         "pass": None},
    ]  # fmt: skip


def understeer() -> list[Row]:
    points = []
    for speed in (4.0, 7.0, 10.0, 13.0):
        car = Drive()
        car.hold(speed, 0.3, 10.0)
        rows = car.hold(speed, 0.3, 3.0)
        v = np.mean([r["chassis.vel_body.x"] for r in rows])
        r = np.mean([r["chassis.ang_vel_body.z"] for r in rows])
        delta = np.mean([(r_["steering.fl.angle"] + r_["steering.fr.angle"]) / 2 for r_ in rows])
        points.append((v * r, delta - car.sim.spec.wheelbase * r / v))
    a_y, excess = np.array(points).T
    gradient = float(np.polyfit(a_y, excess, 1)[0])  # rad per m/s^2
    return [{"test": "understeer", "quantity": "understeer gradient (deg/g), a_y "
             + ", ".join(f"{a:.1f}" for a in a_y) + " m/s^2", "measured": math.degrees(gradient) * G,
             "target": 0.0, "tolerance": "above", "pass": gradient > 0}]  # fmt: skip


def bumpy(episodes: int = 6) -> list[Row]:
    from abstractor import registry as reg
    from abstractor.registry import validate_params

    info = reg.excitations.get("vehicle_maneuvers")
    excitation = info.obj(validate_params(info.params, {}))
    commands = CATALOG.of_kind("command")
    rolled, reasons = 0, []
    for seed in range(episodes):
        car = Drive("bumpy", seed)
        maneuver = excitation.episode(np.random.default_rng(seed), commands, DT)
        for command in maneuver.commands:
            car.step(*command)
            if car.info.unstable or car.info.terminated:
                reasons.append(car.info.reason)
                rolled += "rollover" in (car.info.reason or "")
                break
    return [{"test": "bumpy", "quantity": f"rollovers in {episodes} excitation episodes on bumpy (ends: "
             f"{', '.join(reasons) or 'none'})", "measured": rolled, "target": 0, "tolerance": "equal",
             "pass": rolled == 0}]  # fmt: skip


TESTS: dict[str, Callable[[], list[Row]]] = {
    "static": static, "tyre_rig": tyre_rig, "drawbar": drawbar, "turn": turn, "braking": braking, "split_mu": split_mu, "top_speed": top_speed,
    "understeer": understeer, "bumpy": bumpy,
}  # fmt: skip


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, list):
        return " / ".join(_fmt(v) for v in value)
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="also write the rows here")
    parser.add_argument("--only", nargs="*", choices=sorted(TESTS), help="run only these tests")
    args = parser.parse_args()
    rows: list[Row] = []
    for name in args.only or TESTS:
        for row in TESTS[name]():
            rows.append(row)
            verdict = {True: "PASS", False: "FAIL", None: ""}[row["pass"]]
            print(f"{row['test']:<11}{row['quantity']:<88}{_fmt(row['measured']):>18}  target "
                  f"{_fmt(row['target']):>18} ({row['tolerance']})  {verdict}", flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2, default=lambda v: v.item()))  # numpy scalars


if __name__ == "__main__":
    main()
