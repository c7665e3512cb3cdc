"""Backend `mujoco.vehicle`: an HMMWV-class wheeled vehicle on flat, bumpy or deformable-soil terrain."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from abstractor.contracts.backend import Backend, Signal, SignalCatalog, Simulation, StepInfo
from abstractor.contracts.mujoco_sim import BadStateWatch, mujoco_fingerprint
from abstractor.registry import backends, import_module
from plugins.vehicle import mjcf
from plugins.vehicle.hmmwv import HMMWV
from plugins.vehicle.powertrain import Powertrain
from plugins.vehicle.soil import SoilGrid, SoilParams
from plugins.vehicle.terrain import PATCH_RES, PATCH_SIZE, bumpy_patch

CORNERS = ("fl", "fr", "rl", "rr")
SOILS = {
    "hmmwv_demo": SoilParams(),
    "soft": SoilParams(k_phi=0.2e6, elastic_k=4e7),
    "hard": SoilParams(k_phi=2e7),
}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class VehicleParams(_Strict):
    """Parameters of the vehicle backend."""

    vehicle: Literal["hmmwv"] = Field(default="hmmwv", description="Which vehicle model to build.")
    physics_dt: float = Field(default=0.002, gt=0, le=0.004, description="Physics step in seconds.")
    settle_s: float = Field(default=1.0, ge=0.2, description="Seconds of gravity ramp and rest in reset().")


class TerrainParams(_Strict):
    """Terrain of one regime."""

    terrain: Literal["flat", "bumpy", "soft_soil"] = Field(default="flat", description="Terrain kind.")
    soil: Literal["hmmwv_demo", "soft", "hard"] = Field(
        default="hmmwv_demo", description="SCM parameter set on soft_soil (Chrono's demo sets)."
    )
    bump_amplitude: float = Field(default=0.3, gt=0, le=1.0, description="Peak bump height on bumpy (m).")
    patches: int = Field(default=16, gt=0, description="Size of the seeded bumpy-patch library.")
    patch: int | None = Field(default=None, ge=0, description="Fixed patch id; default: seed mod patches.")


def _catalog() -> SignalCatalog:
    s: list[Signal] = []
    for axis in "xyz":
        s.append(Signal(f"chassis.pos.{axis}", "m", f"chassis-frame origin position {axis}, world frame"))
    s.append(Signal("chassis.roll", "rad", "roll angle (ZYX Euler of the chassis)"))
    s.append(Signal("chassis.pitch", "rad", "pitch angle (ZYX Euler of the chassis)"))
    s.append(Signal("chassis.yaw", "rad", "yaw angle about world z (ZYX Euler)", circular=True))
    for axis in "xyz":
        s.append(Signal(f"chassis.vel_body.{axis}", "m/s", f"chassis-origin velocity {axis}, chassis frame"))
    for axis in "xyz":
        s.append(Signal(f"chassis.vel_world.{axis}", "m/s", f"chassis-origin velocity {axis}, world frame"))
    for axis in "xyz":
        s.append(
            Signal(f"chassis.ang_vel_body.{axis}", "rad/s", f"chassis angular velocity {axis}, chassis frame")
        )
    for c in CORNERS:
        w = f"wheel.{c}"
        s += [
            Signal(
                f"{w}.normal_force", "N", f"{c} tyre normal force (ground on tyre, along the contact normal)"
            ),
            Signal(f"{w}.omega", "rad/s", f"{c} wheel spin rate (positive rolling forward)"),
            Signal(
                f"{w}.slip_long",
                "1",
                f"{c} longitudinal slip (ωR − vx)/max(|vx|, |ωR|, 0.5 m/s), wheel frame",
            ),
            Signal(
                f"{w}.slip_angle", "rad", f"{c} slip angle atan2(vy, |vx|) of the wheel centre, wheel frame"
            ),
            Signal(
                f"{w}.sinkage", "m", f"{c} deepest tyre point below the undisturbed soil level (0 on rigid)"
            ),
            Signal(f"{w}.force_long", "N", f"{c} ground force on the tyre along the wheel heading"),
            Signal(f"{w}.force_lat", "N", f"{c} ground force on the tyre along the wheel's left axis"),
            Signal(f"{w}.torque", "N*m", f"{c} drive minus brake torque commanded at the wheel"),
            Signal(f"{w}.susp_travel", "m", f"{c} suspension compression from design ride height"),
        ]
    s.append(Signal("steering.fl.angle", "rad", "front-left road-wheel steer angle (positive left)"))
    s.append(Signal("steering.fr.angle", "rad", "front-right road-wheel steer angle (positive left)"))
    s.append(Signal("engine.speed", "rad/s", "engine crankshaft speed"))
    s.append(Signal("engine.gear", "1", "engaged forward gear, 1-6"))
    s.append(Signal("terrain.patch_id", "1", "bumpy-terrain patch id of the episode (-1 off bumpy)"))
    s.append(Signal("driver.steering", "1", "steering command, +1 full left", "command", bounds=(-1.0, 1.0)))
    s.append(Signal("driver.throttle", "1", "throttle pedal", "command", bounds=(0.0, 1.0)))
    s.append(Signal("driver.braking", "1", "brake pedal", "command", bounds=(0.0, 1.0)))
    return SignalCatalog(tuple(s))


CATALOG = _catalog()


@backends.register("mujoco.vehicle", params=VehicleParams)
class VehicleBackend(Backend):
    """HMMWV-class 4WD vehicle in MuJoCo on flat, bumpy or SCM deformable-soil terrain."""

    regime_params = TerrainParams
    version = "3"

    def catalog(self) -> SignalCatalog:
        return CATALOG

    def fingerprint(self, regime: BaseModel) -> str:
        assert isinstance(regime, TerrainParams) and isinstance(self.params, VehicleParams)
        soil = SOILS[regime.soil] if regime.terrain == "soft_soil" else None
        physics = {
            "params": self.params.model_dump(),
            "terrain": regime.model_dump(),
            "vehicle": asdict(HMMWV()),
            "soil": None if soil is None else asdict(soil),
        }
        return mujoco_fingerprint(vehicle_xml(self.params, regime), physics)

    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> Simulation:
        assert isinstance(regime, TerrainParams) and isinstance(self.params, VehicleParams)
        return VehicleSim(self.params, regime, seed, sample_dt)


def vehicle_xml(params: VehicleParams, terrain: TerrainParams) -> str:
    """The MJCF of the vehicle on `terrain` (a bumpy patch's heights are set after compiling)."""
    spec = HMMWV()
    hfield = ""
    if terrain.terrain == "bumpy":
        n = round(PATCH_SIZE / PATCH_RES) + 1
        ground, hfield = mjcf.hfield_ground("bumps", PATCH_SIZE, 2 * terrain.bump_amplitude, 1.0, n)
        ground = ground.replace('pos="0 0 0"', f'pos="0 0 {-terrain.bump_amplitude}"')
    else:
        ground = mjcf.flat_ground(spec)
    return mjcf.vehicle_xml(spec, ground, terrain.terrain != "soft_soil", params.physics_dt, hfield)


class VehicleSim(Simulation):
    """One vehicle on one terrain. `step` holds the driver command for `sample_dt`."""

    def __init__(self, params: VehicleParams, terrain: TerrainParams, seed: int, sample_dt: float) -> None:
        self.mj: Any = import_module("mujoco", "mujoco")
        substeps = sample_dt / params.physics_dt
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(
                f"sample_dt {sample_dt} must be a whole multiple of physics_dt {params.physics_dt}"
            )
        self.substeps = round(substeps)
        self.sample_dt = sample_dt
        self.params, self.terrain, self.seed = params, terrain, seed
        self.spec = HMMWV()
        self.soil_params = SOILS[terrain.soil] if terrain.terrain == "soft_soil" else None
        self.patch_id = -1
        self.model = self.mj.MjModel.from_xml_string(vehicle_xml(params, terrain))
        if terrain.terrain == "bumpy":
            self.patch_id = terrain.patch if terrain.patch is not None else seed % terrain.patches
            heights = bumpy_patch(self.patch_id, terrain.bump_amplitude)
            normalized = (heights + terrain.bump_amplitude) / (2 * terrain.bump_amplitude)
            self.model.hfield_data[:] = np.clip(normalized, 0, 1).ravel()
        self.data = self.mj.MjData(self.model)
        self.watch = BadStateWatch(self.mj, self.data)
        self._ids()
        self.powertrain = Powertrain(self.spec)
        self.soil: SoilGrid | None = None
        self.command = np.zeros(3)
        self.center_steer = 0.0
        self.wheel_torque = np.zeros(4)
        self._clear_forces()

    def _ids(self) -> None:
        m, mj = self.model, self.mj
        name = mj.mj_name2id
        self.chassis = name(m, mj.mjtObj.mjOBJ_BODY, "chassis")
        self.wheels = [name(m, mj.mjtObj.mjOBJ_BODY, f"wheel_{c}") for c in CORNERS]
        self.tires = [name(m, mj.mjtObj.mjOBJ_GEOM, f"tire_{c}") for c in CORNERS]
        self.spin_dofs = [m.jnt_dofadr[name(m, mj.mjtObj.mjOBJ_JOINT, f"spin_{c}")] for c in CORNERS]
        self.spin_qpos = [m.jnt_qposadr[name(m, mj.mjtObj.mjOBJ_JOINT, f"spin_{c}")] for c in CORNERS]
        susp = [name(m, mj.mjtObj.mjOBJ_JOINT, f"susp_{c}") for c in CORNERS]
        self.susp_dofs = [m.jnt_dofadr[j] for j in susp]
        self.susp_qpos = [m.jnt_qposadr[j] for j in susp]
        self.susp_ref = np.array([m.qpos_spring[a] for a in self.susp_qpos])
        steer = [name(m, mj.mjtObj.mjOBJ_JOINT, f"steer_{c}") for c in ("fl", "fr")]
        self.steer_qpos = [m.jnt_qposadr[j] for j in steer]
        self.drive_act = [name(m, mj.mjtObj.mjOBJ_ACTUATOR, f"drive_{c}") for c in CORNERS]
        self.steer_act = [name(m, mj.mjtObj.mjOBJ_ACTUATOR, f"steer_{c}") for c in ("fl", "fr")]
        self.k3 = np.array([c.k3 for c in self.spec.corners])
        self.gravity = self.model.opt.gravity.copy()

    def reset(self) -> None:
        """Rest on the terrain: gravity ramped in over 30 % of `settle_s`, brakes on, then held."""
        mj = self.mj
        mj.mj_resetData(self.model, self.data)
        self.watch.arm()
        self.powertrain.reset()
        self.soil = SoilGrid(self.soil_params) if self.soil_params is not None else None
        self.center_steer = 0.0
        steps = round(self.params.settle_s / self.params.physics_dt)
        ramp = max(1, round(0.3 * steps))
        hold = np.array([0.0, 0.0, 1.0])
        for k in range(steps):
            if k == steps - self.substeps:
                self._clear_forces()
            self.model.opt.gravity[:] = self.gravity * min(1.0, (k + 1) / ramp)
            self._substep(hold, powered=False)
        self.model.opt.gravity[:] = self.gravity
        self.command = np.zeros(3)
        self.time = 0.0

    def step(self, command: np.ndarray) -> StepInfo:
        command = np.asarray(command, dtype=np.float64)
        self.command = np.clip(command, [-1.0, 0.0, 0.0], [1.0, 1.0, 1.0])
        self._clear_forces()
        for _ in range(self.substeps):
            self._substep(self.command, powered=True)
        return self._status()

    def _substep(self, command: np.ndarray, powered: bool) -> None:
        m, d, spec, dt = self.model, self.data, self.spec, self.params.physics_dt
        steering, throttle, braking = command
        omega = d.qvel[self.spin_dofs]
        torque = self.powertrain.wheel_torque(float(omega.mean()), throttle, dt) if powered else 0.0
        self.wheel_torque = np.full(4, torque) - spec.max_brake_torque * braking * np.tanh(omega / 0.5)
        d.ctrl[self.drive_act] = np.full(4, torque)
        # Brakes as dry friction on the spin joints: they hold the vehicle at rest without chatter.
        m.dof_frictionloss[self.spin_dofs] = spec.max_brake_torque * braking + 1.0
        # Steering: rate-limited bicycle angle, Ackermann split to the two road wheels.
        target = steering * spec.max_steer
        self.center_steer += np.clip(target - self.center_steer, -spec.steer_rate * dt, spec.steer_rate * dt)
        d.ctrl[self.steer_act] = mjcf.ackermann(self.center_steer, spec)
        # Cubic part of the spring curve, rolling resistance on rigid ground.
        d.qfrc_applied[:] = 0.0
        compression = d.qpos[self.susp_qpos] - self.susp_ref
        d.qfrc_applied[self.susp_dofs] = -self.k3 * compression**3
        if self.soil is None:
            loads = np.maximum(compression * np.array([c.k1 for c in spec.corners]), 0.0)
            d.qfrc_applied[self.spin_dofs] = (
                -spec.rolling_resistance * loads * spec.tire_radius * np.tanh(omega / 0.5)
            )
        # Aerodynamic drag on the chassis.
        d.xfrc_applied[:] = 0.0
        v = d.qvel[0:3]
        d.xfrc_applied[self.chassis, 0:3] = -0.5 * spec.air_density * spec.drag_area * np.linalg.norm(v) * v
        if self.soil is None:
            self.mj.mj_step(m, d)
            self._accumulate_contacts()
            return
        self.mj.mj_step1(m, d)
        velocity = np.zeros(6)
        for body in self.wheels:
            self.mj.mj_objectVelocity(m, d, self.mj.mjtObj.mjOBJ_BODY, body, velocity, 0)
            axis = d.xmat[body].reshape(3, 3)[:, 1]
            contact = self.soil.wheel(
                d.xpos[body].copy(),
                axis,
                velocity[3:].copy(),
                velocity[:3].copy(),
                spec.tire_radius,
                spec.tire_width,
            )
            d.xfrc_applied[body, 0:3] = contact.force
            d.xfrc_applied[body, 3:6] = contact.torque
            k = self.wheels.index(body)
            self.force_sum[k] += contact.force
            self.normal_sum[k] += contact.normal_force
            self.sinkage_max[k] = max(self.sinkage_max[k], contact.sinkage)
        self.force_count += 1
        self.mj.mj_step2(m, d)

    def _clear_forces(self) -> None:
        self.force_sum = np.zeros((4, 3))
        self.normal_sum = np.zeros(4)
        self.sinkage_max = np.zeros(4)
        self.force_count = 0

    def _accumulate_contacts(self) -> None:
        """Add this physics step's tyre contact forces (ground on tyre, world frame)."""
        m, d, mj = self.model, self.data, self.mj
        frame_force = np.zeros(6)
        for i in range(d.ncon):
            contact = d.contact[i]
            for k, geom in enumerate(self.tires):
                if geom in (contact.geom1, contact.geom2):
                    mj.mj_contactForce(m, d, i, frame_force)
                    world = contact.frame.reshape(3, 3).T @ frame_force[:3]
                    # The contact frame's normal points from geom1 to geom2: flip to "ground on tyre".
                    self.force_sum[k] += world if contact.geom2 == geom else -world
                    self.normal_sum[k] += frame_force[0]
        self.force_count += 1

    def _status(self) -> StepInfo:
        d = self.data
        bad = self.watch.check()  # MuJoCo resets a NaN or huge state itself: the state read is finite
        if bad is not None:
            return bad
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return StepInfo(unstable=True, reason="non-finite state")
        roll, pitch, _ = _euler(d.xquat[self.chassis])
        if abs(roll) > 1.0 or abs(pitch) > 0.8:
            return StepInfo(unstable=True, reason=f"rollover (roll {roll:.2f}, pitch {pitch:.2f} rad)")
        if np.abs(d.qvel).max() > 1e3:
            return StepInfo(unstable=True, reason="solver blow-up (|qvel| > 1e3)")
        if self.patch_id >= 0 and np.abs(d.qpos[0:2]).max() > PATCH_SIZE / 2 - 10 * PATCH_RES:
            return StepInfo(terminated=True, reason="left the bumpy patch")
        return StepInfo()

    def read(self) -> np.ndarray:
        m, d, mj, spec = self.model, self.data, self.mj, self.spec
        velocity = np.zeros(6)
        mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_BODY, self.chassis, velocity, 1)
        roll, pitch, yaw = _euler(d.xquat[self.chassis])
        out = [*d.xpos[self.chassis], roll, pitch, yaw, *velocity[3:], *d.qvel[0:3], *velocity[:3]]
        forces = self._tyre_forces()
        for k, body in enumerate(self.wheels):
            mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_BODY, body, velocity, 0)
            axis = d.xmat[body].reshape(3, 3)[:, 1]
            forward = np.cross(axis, [0.0, 0.0, 1.0])
            forward /= np.linalg.norm(forward)
            left = np.cross([0.0, 0.0, 1.0], forward)
            vx, vy = velocity[3:] @ forward, velocity[3:] @ left
            omega = d.qvel[self.spin_dofs[k]]
            roll_speed = omega * spec.tire_radius
            slip = (roll_speed - vx) / max(abs(vx), abs(roll_speed), 0.5)
            normal, world_force, sinkage = forces[k]
            out += [
                normal,
                omega,
                slip,
                np.arctan2(vy, abs(vx) + 1e-3),
                sinkage,
                world_force @ forward,
                world_force @ left,
                self.wheel_torque[k],
                d.qpos[self.susp_qpos[k]],
            ]
        out += [d.qpos[a] for a in self.steer_qpos]
        out += [self.powertrain.engine_rpm / 60.0 * 2 * np.pi, self.powertrain.gear + 1, self.patch_id]
        out += list(self.command)
        return np.asarray(out, dtype=np.float64)

    def _tyre_forces(self) -> list[tuple[float, np.ndarray, float]]:
        """(normal force, world force, sinkage) per wheel, averaged over the last sample's physics steps.

        Averaging gives the impulse-mean force; single-step contact forces of sliding tyres chatter.
        """
        n = max(self.force_count, 1)
        return [(self.normal_sum[k] / n, self.force_sum[k] / n, self.sinkage_max[k]) for k in range(4)]

    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        renderer = self.mj.Renderer(self.model, height, width)
        renderer.update_scene(self.data, camera="chase")
        frame = renderer.render()
        renderer.close()
        return np.asarray(frame)


def _euler(quat: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of a MuJoCo quaternion (w, x, y, z)."""
    w, x, y, z = quat
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float(roll), float(pitch), float(yaw)
