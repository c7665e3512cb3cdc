"""Backend `mujoco.vehicle`: an HMMWV-class wheeled vehicle on flat, bumpy or deformable-soil terrain."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from abstractor.contracts.backend import Backend, SignalCatalog, Simulation, StepInfo
from abstractor.contracts.mujoco_sim import MujocoSimulation, euler_zyx, mujoco_fingerprint
from abstractor.registry import backends
from plugins.vehicle import mjcf, substep
from plugins.vehicle.driveline import Driveline
from plugins.vehicle.hmmwv import HMMWV
from plugins.vehicle.signals import CATALOG, CORNERS
from plugins.vehicle.soil import SoilGrid, SoilParams
from plugins.vehicle.terrain import PATCH_RES, PATCH_SIZE, bumpy_patch
from plugins.vehicle.tmeasy import hmmwv_tmeasy
from plugins.vehicle.tyres import HeightField, TyreContact, flat_ground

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


@backends.register("mujoco.vehicle", params=VehicleParams)
class VehicleBackend(Backend):
    """HMMWV-class 4WD vehicle in MuJoCo on flat, bumpy or SCM deformable-soil terrain."""

    regime_params = TerrainParams
    version = "9"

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
            "tyre": asdict(TYRE),
            "driveline": asdict(Driveline().data),
        }
        return mujoco_fingerprint(vehicle_xml(self.params, regime), physics)

    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> Simulation:
        assert isinstance(regime, TerrainParams) and isinstance(self.params, VehicleParams)
        return VehicleSim(self.params, regime, seed, sample_dt)


N_SIGNALS = len(CATALOG.names)
TYRE = hmmwv_tmeasy("json")
"""The TMeasy tyre on rigid ground: Chrono's GuessTruck80Par set of the HMMWV JSON (load index 108)."""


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
    return mjcf.vehicle_xml(spec, ground, params.physics_dt, hfield, Driveline())


class VehicleSim(MujocoSimulation):
    """One vehicle on one terrain. `step` holds the driver command for `sample_dt`.

    Tyre forces come from TMeasy on rigid ground (`plugins.vehicle.tyres`) and from the SCM soil
    (`plugins.vehicle.soil`) on deformable ground; MuJoCo collides only the hull with the ground. The
    drive torques come from the shafts driveline (`plugins.vehicle.driveline`), whose shafts after
    the torque converter are MuJoCo joints geared to the wheels. The settle, step, status checks and
    rendering are `MujocoSimulation`'s; a roll above 1.0 rad or a pitch above 0.8 rad is a rollover,
    and leaving a bumpy patch's margin ends the episode.
    """

    compiled = True
    """False: `_substep` runs `_substep_reference` (plain numpy; the tests' reference)."""
    forward_after_step = False
    """Version 4 reads the kinematics `mj_step2` leaves (those of the last physics step's start)."""
    tilt_limits = (1.0, 0.8)

    def __init__(self, params: VehicleParams, terrain: TerrainParams, seed: int, sample_dt: float) -> None:
        self.params, self.terrain, self.seed = params, terrain, seed
        self.spec = HMMWV()
        self.soil_params = SOILS[terrain.soil] if terrain.terrain == "soft_soil" else None
        self.patch_id = -1
        ground = flat_ground()
        heights: np.ndarray | None = None
        if terrain.terrain == "bumpy":
            self.patch_id = terrain.patch if terrain.patch is not None else seed % terrain.patches
            heights = bumpy_patch(self.patch_id, terrain.bump_amplitude)
            ground = HeightField(
                np.clip(heights, -terrain.bump_amplitude, terrain.bump_amplitude), PATCH_SIZE
            )

        def set_heights(model: Any) -> None:
            if heights is not None:
                normalized = (heights + terrain.bump_amplitude) / (2 * terrain.bump_amplitude)
                model.hfield_data[:] = np.clip(normalized, 0, 1).ravel()

        xml = vehicle_xml(params, terrain)
        super().__init__(xml, params.physics_dt, sample_dt, params.settle_s, edit=set_heights)
        # Soil yields plastically: a slow ramp keeps the settling overshoot from digging a deeper rut.
        self.ramp_fraction = 0.8 if self.soil_params is not None else 0.3
        self._ids()
        self.tilt_body = self.chassis
        self.hold = np.array([0.0, 0.0, 1.0])
        self.command_low, self.command_high = np.array([-1.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
        self.driveline = Driveline(self.spec, dt=params.physics_dt)
        self.tyres = TyreContact(ground, TYRE, params.physics_dt)
        self.kernel_ground = np.array([params.physics_dt, ground.size, ground.step])
        self.mu_scale = np.full(4, self.spec.tire_mu / TYRE.mu0)
        self.soil: SoilGrid | None = None
        self.command = np.zeros(3)
        self.wheel_torque = np.zeros(4)
        self.gear_armature = np.array(
            [self.driveline.lumped_inertias(g)[2] for g in range(len(self.driveline.data.gear_ratios))]
        )
        self._clear()

    def _ids(self) -> None:
        m, mj = self.model, self.mj
        name = mj.mj_name2id
        self.chassis = name(m, mj.mjtObj.mjOBJ_BODY, "chassis")
        self.wheels = [name(m, mj.mjtObj.mjOBJ_BODY, f"wheel_{c}") for c in CORNERS]
        self.spin_dofs = [m.jnt_dofadr[name(m, mj.mjtObj.mjOBJ_JOINT, f"spin_{c}")] for c in CORNERS]
        self.spin_qpos = [m.jnt_qposadr[name(m, mj.mjtObj.mjOBJ_JOINT, f"spin_{c}")] for c in CORNERS]
        self.mean_shaft = m.jnt_dofadr[name(m, mj.mjtObj.mjOBJ_JOINT, "shaft_mean")]
        susp = [name(m, mj.mjtObj.mjOBJ_JOINT, f"susp_{c}") for c in CORNERS]
        self.susp_dofs = [m.jnt_dofadr[j] for j in susp]
        self.susp_qpos = [m.jnt_qposadr[j] for j in susp]
        self.susp_ref = np.array([m.qpos_spring[a] for a in self.susp_qpos])
        steer = [name(m, mj.mjtObj.mjOBJ_JOINT, f"steer_{c}") for c in ("fl", "fr")]
        self.steer_qpos = [m.jnt_qposadr[j] for j in steer]
        self.drive_act = [name(m, mj.mjtObj.mjOBJ_ACTUATOR, f"drive_{c}") for c in CORNERS]
        self.steer_act = [name(m, mj.mjtObj.mjOBJ_ACTUATOR, f"steer_{c}") for c in ("fl", "fr")]
        self.k3 = np.array([c.k3 for c in self.spec.corners])
        # What the compiled step (`plugins.vehicle.substep`) reads.
        self.kernel_wheels = np.asarray(self.wheels, dtype=np.int64)
        self.kernel_index = np.asarray(
            [
                *self.spin_dofs,
                *self.drive_act,
                *self.steer_act,
                *self.susp_dofs,
                *self.susp_qpos,
                self.chassis,
            ],
            dtype=np.int64,
        )
        spec = self.spec
        self.kernel_constants = np.array([
            spec.max_brake_torque, spec.max_steer, spec.steer_rate, spec.wheelbase, spec.track,
            0.5 * spec.air_density * spec.drag_area, self.params.physics_dt,
        ])  # fmt: skip
        self.kinematics = np.zeros((4, 4, 3))  # centres, axes, linear and angular velocities
        self.omega = np.zeros(4)
        self.steer = np.zeros(1)
        self.views = substep.Views(m, self.data)

    @property
    def center_steer(self) -> float:
        """The rate-limited bicycle steering angle (rad); the road wheels' angles follow by Ackermann."""
        return float(self.steer[0])

    @center_steer.setter
    def center_steer(self, value: float) -> None:
        self.steer[0] = value

    def _rest(self) -> None:
        """Driveline, tyres and soil at rest; brakes on while gravity is ramped in over 30 % of `settle_s`
        (80 % on soil)."""
        self.driveline.reset()
        self._gear_inertia()
        self.tyres.reset()
        self.soil = SoilGrid(self.soil_params) if self.soil_params is not None else None
        self.center_steer = 0.0

    def _settled(self) -> None:
        self.driveline.reset(self.data.qvel[self.spin_dofs])
        self._gear_inertia()
        self.command = np.zeros(3)
        self.time = 0.0

    def _gear_inertia(self) -> None:
        """The shafts turning at the mean wheel speed weigh with the engaged gear."""
        self.model.dof_armature[self.mean_shaft] = self.driveline.lumped_inertias()[2]

    def _substep(self, command: np.ndarray, powered: bool) -> None:
        if not self.compiled:
            self._substep_reference(command, powered)
            return
        m, d, line, tyres, v = self.model, self.data, self.driveline, self.tyres, self.views
        shifted = substep.controls(
            command, powered, self.steer, line.state, line.tables, line.lengths, line.constants, v.qpos,
            v.qvel, v.ctrl, v.qfrc_applied, v.xfrc_applied, v.dof_frictionloss, self.kernel_index,
            self.kernel_constants, self.susp_ref, self.k3, self.omega, self.wheel_torque,
        )  # fmt: skip
        if shifted:
            self._gear_inertia()
        self.mj.mj_step1(m, d)
        substep.after_step1(
            v.xpos, v.xmat, v.xipos, v.cvel, v.subtree_com, v.body_rootid, self.kernel_wheels,
            self.kinematics, self.soil is None, self.omega, self.mu_scale, tyres.table, tyres.xe, tyres.ye,
            tyres.deflection, tyres.slip, self.kernel_ground, tyres.ground.heights, v.xfrc_applied,
            self.force_sum, self.normal_sum,
        )  # fmt: skip
        if self.soil is not None and self.soil.compiled:
            spec = self.spec
            self.soil.wheels(self.kinematics, spec.tire_radius, spec.tire_width, self.kernel_wheels,
                             v.xfrc_applied, self.force_sum, self.normal_sum, self.sinkage_max)  # fmt: skip
        elif self.soil is not None:
            self._soil_forces(*self.kinematics)
        self.force_count += 1
        self.mj.mj_step2(m, d)

    def _substeps(self, command: np.ndarray) -> None:
        if self.compiled and self.soil is None and (steps := substep.MUJOCO_STEPS) is not None:
            substep.rigid_steps(self.substeps, *substep.rigid_step_args(self, steps, command))
            self.force_count += self.substeps
        else:
            super()._substeps(command)

    def _soil_forces(
        self, centres: np.ndarray, axes: np.ndarray, linvel: np.ndarray, angvel: np.ndarray
    ) -> None:
        assert self.soil is not None
        d, spec = self.data, self.spec
        for k, body in enumerate(self.wheels):
            contact = self.soil.wheel(centres[k].copy(), axes[k].copy(), linvel[k].copy(),
                                      angvel[k].copy(), spec.tire_radius, spec.tire_width)  # fmt: skip
            d.xfrc_applied[body, 0:3] = contact.force
            d.xfrc_applied[body, 3:6] = contact.torque
            self.force_sum[k] += contact.force
            self.normal_sum[k] += contact.normal_force
            self.sinkage_max[k] = max(self.sinkage_max[k], contact.sinkage)

    def _substep_reference(self, command: np.ndarray, powered: bool) -> None:
        """`_substep` in plain numpy, MuJoCo's `mj_objectVelocity` and Python loops."""
        m, d, spec, dt = self.model, self.data, self.spec, self.params.physics_dt
        steering, throttle, braking = command
        omega = d.qvel[self.spin_dofs]
        gear = self.driveline.gear_index
        drive = self.driveline.step(omega, throttle) if powered else np.zeros(4)
        if self.driveline.gear_index != gear:
            self._gear_inertia()
        self.wheel_torque = drive - spec.max_brake_torque * braking * np.tanh(omega / 0.5)
        d.ctrl[self.drive_act] = drive
        # Brakes as dry friction on the spin joints: they hold the vehicle at rest without chatter.
        m.dof_frictionloss[self.spin_dofs] = spec.max_brake_torque * braking + 1.0
        # Steering: rate-limited bicycle angle, Ackermann split to the two road wheels.
        target = steering * spec.max_steer
        self.center_steer += np.clip(target - self.center_steer, -spec.steer_rate * dt, spec.steer_rate * dt)
        d.ctrl[self.steer_act] = mjcf.ackermann(self.center_steer, spec)
        # Cubic part of the spring curve.
        d.qfrc_applied[:] = 0.0
        compression = d.qpos[self.susp_qpos] - self.susp_ref
        d.qfrc_applied[self.susp_dofs] = -self.k3 * compression**3
        # Aerodynamic drag on the chassis.
        d.xfrc_applied[:] = 0.0
        v = d.qvel[0:3]
        d.xfrc_applied[self.chassis, 0:3] = -0.5 * spec.air_density * spec.drag_area * np.linalg.norm(v) * v
        self.mj.mj_step1(m, d)
        velocity = np.zeros(6)
        centres, axes, linvel, angvel = np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 3))
        for k, body in enumerate(self.wheels):
            self.mj.mj_objectVelocity(m, d, self.mj.mjtObj.mjOBJ_BODY, body, velocity, 0)
            centres[k], axes[k] = d.xpos[body], d.xmat[body].reshape(3, 3)[:, 1]
            angvel[k], linvel[k] = velocity[:3], velocity[3:]
        if self.soil is None:
            force, torque, normal, _ = self.tyres.step(centres, axes, linvel, angvel, omega, self.mu_scale)
            for k, body in enumerate(self.wheels):
                d.xfrc_applied[body, 0:3], d.xfrc_applied[body, 3:6] = force[k], torque[k]
                self.force_sum[k] += force[k]
                self.normal_sum[k] += normal[k]
                self.sinkage_max[k] = 0.0
        else:
            self._soil_forces(centres, axes, linvel, angvel)
        self.force_count += 1
        self.mj.mj_step2(m, d)

    def _clear(self) -> None:
        self.force_sum = np.zeros((4, 3))
        self.normal_sum = np.zeros(4)
        self.sinkage_max = np.zeros(4)
        self.force_count = 0

    def _end(self) -> StepInfo | None:
        if self.patch_id >= 0 and np.abs(self.data.qpos[0:2]).max() > PATCH_SIZE / 2 - 10 * PATCH_RES:
            return StepInfo(terminated=True, reason="left the bumpy patch")
        return None

    def read(self) -> np.ndarray:
        if not self.compiled:
            return self._read_reference()
        m, d, mj, v = self.model, self.data, self.mj, self.views
        out = np.empty(N_SIGNALS)
        velocity = np.zeros(6)
        # The chassis frame's origin (XBODY), as the pose signals; BODY would be the centre of mass.
        mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_XBODY, self.chassis, velocity, 1)
        out[0:3] = v.xpos[self.chassis]
        out[3:6] = euler_zyx(v.xquat[self.chassis])
        out[6:9], out[9:12], out[12:15] = velocity[3:], v.qvel[0:3], velocity[:3]
        if self.soil is not None:
            radius = np.full(4, self.spec.tire_radius)
        else:
            radius = TYRE.r0 - self.tyres.deflection / 3.0
        ix = self.kernel_index
        substep.wheel_signals(
            v.xpos, v.xmat, v.xipos, v.cvel, v.subtree_com, v.body_rootid, self.kernel_wheels, v.qvel, v.qpos,
            ix[substep.SPIN : substep.SPIN + 4], ix[substep.SUSP_QPOS : substep.SUSP_QPOS + 4], radius,
            self.normal_sum, self.force_sum, self.force_count, self.sinkage_max, self.wheel_torque, out[15:51],
        )  # fmt: skip
        out[51:53] = v.qpos[self.steer_qpos]
        out[53], out[54], out[55] = self.driveline.engine_speed, self.driveline.gear, self.patch_id
        out[56:59] = self.command
        return out

    def _read_reference(self) -> np.ndarray:
        """`read` in plain numpy and MuJoCo's `mj_objectVelocity`."""
        m, d, mj, spec = self.model, self.data, self.mj, self.spec
        velocity = np.zeros(6)
        mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_XBODY, self.chassis, velocity, 1)
        roll, pitch, yaw = euler_zyx(d.xquat[self.chassis])
        head = [*d.xpos[self.chassis], roll, pitch, yaw, *velocity[3:], *d.qvel[0:3], *velocity[:3]]
        # Per wheel, averaged over the last sample's physics steps.
        n = max(self.force_count, 1)
        normal, world_force = self.normal_sum / n, self.force_sum / n
        frames = self._ground_frames()
        forward, left, v = frames[:, 0], frames[:, 1], frames[:, 2]
        vx, vy = (v * forward).sum(axis=1), (v * left).sum(axis=1)
        omega = d.qvel[self.spin_dofs]
        radius = spec.tire_radius if self.soil is not None else TYRE.r0 - self.tyres.deflection / 3.0
        roll_speed = omega * radius
        slip = (roll_speed - vx) / np.maximum(np.maximum(np.abs(vx), np.abs(roll_speed)), 0.5)
        wheels = np.stack(
            [
                normal,
                omega,
                slip,
                np.arctan2(vy, np.abs(vx) + 1e-3),
                self.sinkage_max,
                (world_force * forward).sum(axis=1),
                (world_force * left).sum(axis=1),
                self.wheel_torque,
                d.qpos[self.susp_qpos],
            ],
            axis=1,
        )
        tail = [*d.qpos[self.steer_qpos], self.driveline.engine_speed, self.driveline.gear, self.patch_id]
        return np.concatenate([head, wheels.ravel(), tail, self.command]).astype(np.float64)

    def _ground_frames(self) -> np.ndarray:
        """Per wheel: its heading on level ground (spin axis × ẑ, normalized), its left (ẑ × heading) and
        its centre-of-mass velocity, world frame. Shape: (4, 3, 3)."""
        m, d, mj = self.model, self.data, self.mj
        frames = np.zeros((4, 3, 3))
        velocity = np.zeros(6)
        for k, body in enumerate(self.wheels):
            mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_BODY, body, velocity, 0)
            axis = d.xmat[body].reshape(3, 3)[:, 1]
            forward = np.cross(axis, [0.0, 0.0, 1.0])
            forward /= np.linalg.norm(forward)
            frames[k] = forward, np.cross([0.0, 0.0, 1.0], forward), velocity[3:]
        return frames
