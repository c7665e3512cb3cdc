"""Backend `mujoco.tracked`: an M113-class tracked vehicle with a 4-DOF arm on flat ground.

Two regime modes. In "drive" the vehicle skid-steers on its road-wheel track model (see
`plugins.tracked.mjcf`: five suspended road wheels per side, coupled into one belt, with a
track-ground shear law applied per physics step) and the arm is fixed at HOME; in "reach" the vehicle
is fixed at its ride height and the arm tracks joint targets through PD position actuators
(τ = clip(KP·(q_cmd − q) − KD·q̇, ±TORQUE_LIMIT), the damping integrated implicitly). A reach step
ends the episode (terminated) at the first penetrating contact of an arm geom or when a joint comes
within 1e-3 rad of its limit; every step reports unstable on a non-finite or huge state or a rollover.

Driveline (Chrono's SimpleTrackDriveline with a power-limited engine map): per physics step each
sprocket gets T = throttle · min(T_max, P_side / |ω_sprocket|), faded out at the governor speed
(`M113.side_drive_torque`); steering s > 0 turns left: the inner (left) sprocket torque is scaled by
(1 − |s|) and, for |s| > 0.5, the inner track is also braked with 2·(|s| − 0.5) of the maximum brake
torque. The brake pedal brakes both sprockets with up to 10 000 N·m each. Brakes are dry friction on
the road-wheel spin joints (MuJoCo frictionloss, which holds the vehicle at rest without chatter);
rolling resistance (load-proportional, smoothed Coulomb) and aerodynamic drag are applied forces.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from abstractor.contracts.backend import Backend, Signal, SignalCatalog, Simulation, StepInfo
from abstractor.contracts.mujoco_sim import BadStateWatch, mujoco_fingerprint
from abstractor.registry import backends, import_module
from plugins.tracked import arm, mjcf
from plugins.tracked.m113 import M113, G

N_DRIVER = 3
MAX_QVEL = 1e3  # rad/s or m/s of any degree of freedom: above it the solver has blown up
MAX_TILT = 1.2  # rad of roll or pitch: above it the vehicle has rolled over
LIMIT_MARGIN = 1e-3  # rad: an arm joint this close to its limit ends the episode


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class TrackedParams(_Strict):
    """Parameters of the tracked-vehicle backend."""

    vehicle: Literal["m113"] = Field(default="m113", description="Which vehicle model to build.")
    physics_dt: float = Field(default=0.002, gt=0, le=0.004, description="Physics step in seconds.")
    settle_s: float = Field(default=1.0, ge=0.2, description="Seconds of gravity ramp and rest in reset().")


class TrackedRegime(_Strict):
    """Mode and terrain of one regime."""

    mode: Literal["drive", "reach"] = Field(
        default="drive",
        description="drive: the vehicle moves, the arm is fixed at HOME; reach: the vehicle is fixed, the arm moves.",
    )
    terrain: Literal["flat"] = Field(default="flat", description="Terrain kind (rigid flat ground).")


def _catalog() -> SignalCatalog:
    s: list[Signal] = []
    for axis in "xyz":
        s.append(
            Signal(
                f"chassis.pos.{axis}", "m", f"chassis-frame origin (sprocket-axis height) {axis}, world frame"
            )
        )
    s.append(Signal("chassis.roll", "rad", "roll angle (ZYX Euler of the chassis frame in the world frame)"))
    s.append(
        Signal("chassis.pitch", "rad", "pitch angle (ZYX Euler of the chassis frame in the world frame)")
    )
    s.append(Signal("chassis.yaw", "rad", "yaw angle about world z (ZYX Euler)", circular=True))
    for axis in "xyz":
        s.append(
            Signal(f"chassis.vel_body.{axis}", "m/s", f"chassis-frame origin velocity {axis}, chassis frame")
        )
    for axis in "xyz":
        s.append(
            Signal(f"chassis.ang_vel_body.{axis}", "rad/s", f"chassis angular velocity {axis}, chassis frame")
        )
    for side in mjcf.SIDES:
        s.append(
            Signal(
                f"track.{side}.omega",
                "rad/s",
                f"{side} sprocket speed (positive driving forward), chassis frame",
            )
        )
    for side in mjcf.SIDES:
        s.append(
            Signal(
                f"track.{side}.torque",
                "N*m",
                f"{side} sprocket drive minus brake torque (positive forward), mean over the sample",
            )
        )
    for joint in arm.JOINTS:
        s.append(Signal(f"arm.q.{joint}", "rad", f"{joint} joint angle (HOME in drive mode)"))
    for joint in arm.JOINTS:
        s.append(Signal(f"arm.qd.{joint}", "rad/s", f"{joint} joint speed (0 in drive mode)"))
    for joint in arm.JOINTS:
        s.append(
            Signal(f"arm.tau.{joint}", "N*m", f"{joint} PD actuator torque after its limit (0 in drive mode)")
        )
    for axis in "xyz":
        s.append(
            Signal(f"arm.tool.{axis}", "m", f"tool-centre point {axis}, arm-base frame (x forward, z up)")
        )
    s.append(
        Signal(
            "arm.contacts", "1", "most simultaneous penetrating arm contacts during the sample (0 in drive)"
        )
    )
    s.append(
        Signal("driver.steering", "1", "skid-steer command, +1 full left", "command", bounds=(-1.0, 1.0))
    )
    s.append(Signal("driver.throttle", "1", "throttle pedal", "command", bounds=(0.0, 1.0)))
    s.append(Signal("driver.braking", "1", "brake pedal", "command", bounds=(0.0, 1.0)))
    for i, joint in enumerate(arm.JOINTS):
        s.append(
            Signal(
                f"arm.q_cmd.{joint}",
                "rad",
                f"{joint} PD target (ignored in drive mode)",
                "command",
                bounds=(float(arm.LOWER[i]), float(arm.UPPER[i])),
            )
        )
    return SignalCatalog(tuple(s))


CATALOG = _catalog()
COMMANDS = CATALOG.of_kind("command")
COMMAND_LOW = np.array([sig.bounds[0] for sig in COMMANDS if sig.bounds is not None])
COMMAND_HIGH = np.array([sig.bounds[1] for sig in COMMANDS if sig.bounds is not None])


@backends.register("mujoco.tracked", params=TrackedParams)
class TrackedBackend(Backend):
    """M113-class skid-steered tracked vehicle with a 4-DOF arm, in MuJoCo on flat ground."""

    regime_params = TrackedRegime
    version = "2"

    def catalog(self) -> SignalCatalog:
        return CATALOG

    def fingerprint(self, regime: BaseModel) -> str:
        assert isinstance(regime, TrackedRegime) and isinstance(self.params, TrackedParams)
        physics = {
            "params": self.params.model_dump(),
            "regime": regime.model_dump(),
            "vehicle": asdict(M113()),
        }
        return mujoco_fingerprint(mjcf.tracked_xml(M113(), regime.mode, self.params.physics_dt), physics)

    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> Simulation:
        assert isinstance(regime, TrackedRegime) and isinstance(self.params, TrackedParams)
        return TrackedSim(self.params, regime, seed, sample_dt)


class TrackedSim(Simulation):
    """One tracked vehicle in one mode. `step` holds the command for `sample_dt`.

    The scene has nothing random (flat ground, fixed initial state), so `seed` changes nothing.
    """

    def __init__(self, params: TrackedParams, regime: TrackedRegime, seed: int, sample_dt: float) -> None:
        self.mj: Any = import_module("mujoco", "mujoco")
        substeps = sample_dt / params.physics_dt
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(
                f"sample_dt {sample_dt} must be a whole multiple of physics_dt {params.physics_dt}"
            )
        self.substeps = round(substeps)
        self.sample_dt = sample_dt
        self.params, self.regime, self.seed = params, regime, seed
        self.mode = regime.mode
        self.spec = M113()
        self.model = self.mj.MjModel.from_xml_string(
            mjcf.tracked_xml(self.spec, self.mode, params.physics_dt)
        )
        self.data = self.mj.MjData(self.model)
        self.watch = BadStateWatch(self.mj, self.data)
        self.gravity = self.model.opt.gravity.copy()
        self._ids()
        if self.mode == "drive":
            self._set_springrefs()
        self._clear()
        self.command = np.concatenate([np.zeros(N_DRIVER), arm.HOME])

    def _ids(self) -> None:
        m, mj = self.model, self.mj
        obj = mj.mjtObj
        self.chassis = mj.mj_name2id(m, obj.mjOBJ_BODY, "chassis")
        self.arm_base = mj.mj_name2id(m, obj.mjOBJ_BODY, "arm_base")
        self.tool = mj.mj_name2id(m, obj.mjOBJ_SITE, "tool")
        arm_bodies = {mj.mj_name2id(m, obj.mjOBJ_BODY, link.name) for link in arm.LINKS}
        self.is_arm_geom = np.isin(m.geom_bodyid, list(arm_bodies))
        if self.mode == "drive":
            names = [name[6:] for _, name, _, _ in mjcf.wheel_positions(self.spec)]
            spin = [mj.mj_name2id(m, obj.mjOBJ_JOINT, f"spin_{n}") for n in names]
            susp = [mj.mj_name2id(m, obj.mjOBJ_JOINT, f"susp_{n}") for n in names]
            self.spin_dofs = m.jnt_dofadr[spin]
            self.susp_dofs = m.jnt_dofadr[susp]
            self.susp_qpos = m.jnt_qposadr[susp]
            self.wheel_bodies = np.array(
                [mj.mj_name2id(m, obj.mjOBJ_BODY, name) for _, name, _, _ in mjcf.wheel_positions(self.spec)]
            )
            treads = [mj.mj_name2id(m, obj.mjOBJ_GEOM, f"tread_{n}") for n in names]
            self.tread_of_geom = np.full(m.ngeom, -1)
            self.tread_of_geom[treads] = np.arange(len(treads))
            self.normal = np.zeros(len(treads))
            # Side means of the wheel speeds, and sprocket torques to road-wheel torques (belt ratio,
            # spread over the side's five wheels).
            sides = np.repeat(np.eye(2), mjcf.WHEELS_PER_SIDE, axis=0)
            self.side_mean = sides.T / mjcf.WHEELS_PER_SIDE
            self.per_wheel = sides * self.spec.belt_ratio / mjcf.WHEELS_PER_SIDE
            # Side of every degree of freedom: 0 left spin, 1 right spin, -1 anything else.
            self.dof_side = np.full(m.nv, -1)
            self.dof_side[self.spin_dofs] = np.repeat([0, 1], mjcf.WHEELS_PER_SIDE)
        else:
            joints = [mj.mj_name2id(m, obj.mjOBJ_JOINT, joint) for joint in arm.JOINTS]
            self.arm_qpos = m.jnt_qposadr[joints]
            self.arm_dofs = m.jnt_dofadr[joints]
            self.actuators = [mj.mj_name2id(m, obj.mjOBJ_ACTUATOR, f"pd_{joint}") for joint in arm.JOINTS]

    def _set_springrefs(self) -> None:
        """Springrefs that carry the static sprung load with every wheel at its design position."""
        m, d, spec = self.model, self.data, self.spec
        self.mj.mj_forward(m, d)
        total = m.body_subtreemass[self.chassis]
        com_total = d.subtree_com[self.chassis] * total
        wheel_mass = m.body_mass[self.wheel_bodies]
        sprung = total - wheel_mass.sum()
        com = (com_total - wheel_mass @ d.xipos[self.wheel_bodies]) / sprung - d.xpos[self.chassis]
        xy = d.xpos[self.wheel_bodies, :2] - d.xpos[self.chassis, :2]
        loads = mjcf.level_loads(xy[:, 0], xy[:, 1], sprung * G, (float(com[0]), float(com[1])))
        self.springref = -loads / spec.wheel_rate
        m.qpos_spring[self.susp_qpos] = self.springref
        self.wheel_weight = wheel_mass * G

    def _clear(self) -> None:
        """Zero the per-sample accumulators."""
        self.torque_sum = np.zeros(2)
        self.torque_count = 0
        self.contacts = 0
        self.first_contact = ""
        self.first_limit = ""

    def reset(self) -> None:
        """Rest on the ground: gravity (and the suspension preload) ramped in over 30 % of `settle_s`, then held.

        Drive mode holds the brakes; reach mode holds the arm's PD target at HOME.
        """
        mj = self.mj
        mj.mj_resetData(self.model, self.data)
        self.watch.arm()
        if self.mode == "drive":
            self.normal = np.zeros(len(self.wheel_bodies))
        else:
            self.data.qpos[self.arm_qpos] = arm.HOME
        steps = round(self.params.settle_s / self.params.physics_dt)
        ramp = max(1, round(0.3 * steps))
        hold = np.concatenate([[0.0, 0.0, 1.0], arm.HOME])
        for k in range(steps):
            scale = min(1.0, (k + 1) / ramp)
            self.model.opt.gravity[:] = self.gravity * scale
            if self.mode == "drive":  # the spring preload follows the weight: no bounce
                self.model.qpos_spring[self.susp_qpos] = self.springref * scale
            self._substep(hold, powered=False)
        self.model.opt.gravity[:] = self.gravity
        mj.mj_forward(self.model, self.data)
        self.command = np.concatenate([np.zeros(N_DRIVER), arm.HOME])
        self._clear()

    def step(self, command: np.ndarray) -> StepInfo:
        command = np.asarray(command, dtype=np.float64)
        self.command = np.clip(command, COMMAND_LOW, COMMAND_HIGH)
        self._clear()
        for _ in range(self.substeps):
            self._substep(self.command, powered=True)
        # Positions, velocities and actuator forces of the new state, for `read`.
        self.mj.mj_forward(self.model, self.data)
        return self._status()

    def _substep(self, command: np.ndarray, powered: bool) -> None:
        if self.mode == "drive":
            self._drive_substep(command[:N_DRIVER], powered)
        else:
            self.data.ctrl[self.actuators] = command[N_DRIVER:]
            self.mj.mj_step(self.model, self.data)
            self._check_arm()

    def _side_torques(
        self, command: np.ndarray, omega: np.ndarray, powered: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """(drive, brake) torque magnitudes per sprocket (left, right) in N·m, the skid-steer driveline.

        Args:
            command: (steering, throttle, braking).
            omega: Sprocket speeds (rad/s). Shape: (2,).
        """
        steering, throttle, braking = (float(c) for c in command)
        spec = self.spec
        drive = [spec.side_drive_torque(throttle, float(w)) if powered else 0.0 for w in omega]
        brake = [braking * spec.max_brake_torque] * 2
        if steering != 0.0:
            inner = 0 if steering > 0 else 1  # turning left, the left track is the inner one
            drive[inner] *= 1.0 - abs(steering)
            steer_brake = min(max(2.0 * (abs(steering) - 0.5), 0.0), 1.0) * spec.max_brake_torque
            brake[inner] = max(brake[inner], steer_brake)
        return np.array(drive), np.array(brake)

    def _drive_substep(self, command: np.ndarray, powered: bool) -> None:
        m, d, spec, mj = self.model, self.data, self.spec, self.mj
        omega_wheel = d.qvel[self.spin_dofs]
        omega = self.side_mean @ omega_wheel * spec.belt_ratio
        drive, brake = self._side_torques(command, omega, powered)
        # The brake is dry friction, part of the constraints mj_step1 builds.
        m.dof_frictionloss[self.spin_dofs] = self.per_wheel @ brake
        mj.mj_step1(m, d)
        compression = d.qpos[self.susp_qpos] - self.springref
        load = np.maximum(compression * spec.wheel_rate, 0.0) + self.wheel_weight
        rolling = spec.rolling_resistance * load * spec.contact_radius * np.tanh(omega_wheel / 0.5)
        d.qfrc_applied[self.spin_dofs] = self.per_wheel @ drive - rolling
        d.xfrc_applied[self.wheel_bodies] = self._track_forces(omega_wheel)
        v = d.qvel[0:3]
        d.xfrc_applied[self.chassis, 0:3] = -0.5 * spec.air_density * spec.drag_area * np.linalg.norm(v) * v
        mj.mj_step2(m, d)
        self.normal = self._normal_forces()
        self.torque_sum += drive
        if brake.any():
            self.torque_sum += self._brake_torques() / spec.belt_ratio
        self.torque_count += 1

    def _track_forces(self, omega_wheel: np.ndarray) -> np.ndarray:
        """Track-ground shear force and its moment on each road wheel, at the wheel's COM. Shape: (10, 6).

        The contact point is the lowest point of the wheel's mid-plane circle; its velocity comes from
        the wheel's com-based velocity (MuJoCo's cvel, about the chassis subtree COM).
        """
        d, spec, w = self.data, self.spec, self.wheel_bodies
        centre = d.xipos[w]
        axis = d.xmat[w][:, [1, 4, 7]]
        down = axis[:, 2:3] * axis
        down[:, 2] -= 1.0
        down *= spec.contact_radius / np.sqrt((down * down).sum(axis=1, keepdims=True))
        spin, linear = d.cvel[w, :3], d.cvel[w, 3:]
        ground = linear + _cross(spin, centre - d.subtree_com[self.chassis])
        slip = ground + _cross(spin, down)
        slip[:, 2] = 0.0
        speed = np.maximum(np.hypot(ground[:, 0], ground[:, 1]), np.abs(omega_wheel) * spec.contact_radius)
        force = spec.shear_force(self.normal, slip, speed)
        return np.concatenate([force, _cross(down, force)], axis=1)

    def _normal_forces(self) -> np.ndarray:
        """Ground normal force on each road wheel in the last physics step (N). Shape: (10,)."""
        d = self.data
        n = d.ncon
        if n == 0:
            return np.zeros(len(self.wheel_bodies))
        wheel = self.tread_of_geom[d.contact.geom[:n]].max(axis=1)
        address = d.contact.efc_address[:n]
        use = (wheel >= 0) & (address >= 0)
        return np.bincount(wheel[use], weights=d.efc_force[address[use]], minlength=len(self.wheel_bodies))

    def _brake_torques(self) -> np.ndarray:
        """Dry-friction (brake) torque on each side's road wheels in the last physics step (N·m). Shape: (2,)."""
        d = self.data
        rows = d.efc_type[: d.nefc] == self.mj.mjtConstraint.mjCNSTR_FRICTION_DOF
        if not rows.any():
            return np.zeros(2)
        sides = self.dof_side[d.efc_id[: d.nefc][rows]]
        forces = d.efc_force[: d.nefc][rows]
        return np.array([forces[sides == 0].sum(), forces[sides == 1].sum()])

    def _check_arm(self) -> None:
        """Count penetrating arm contacts and note the first contact and the first joint at a limit."""
        m, d, mj = self.model, self.data, self.mj
        if d.ncon:
            geoms = d.contact.geom[: d.ncon]
            hits = np.flatnonzero((d.contact.dist[: d.ncon] < 0) & self.is_arm_geom[geoms].any(axis=1))
            self.contacts = max(self.contacts, len(hits))
            if len(hits) and not self.first_contact:
                g1, g2 = geoms[hits[0]]
                name = lambda g: mj.mj_id2name(m, mj.mjtObj.mjOBJ_GEOM, int(g)) or f"geom{g}"  # noqa: E731
                self.first_contact = f"contact: {name(g1)}-{name(g2)}"
        if not self.first_limit:
            q = d.qpos[self.arm_qpos]
            near = (q <= arm.LOWER + LIMIT_MARGIN) | (q >= arm.UPPER - LIMIT_MARGIN)
            if near.any():
                self.first_limit = f"joint limit: {arm.JOINTS[int(np.flatnonzero(near)[0])]}"

    def _status(self) -> StepInfo:
        d = self.data
        bad = self.watch.check()  # MuJoCo resets a NaN or huge state itself: the state read is finite
        if bad is not None:
            return bad
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return StepInfo(unstable=True, reason="non-finite state")
        if np.abs(d.qvel).max() > MAX_QVEL:
            return StepInfo(unstable=True, reason=f"solver blow-up (|qvel| > {MAX_QVEL:g})")
        roll, pitch, _ = _euler(d.xquat[self.chassis])
        if abs(roll) > MAX_TILT or abs(pitch) > MAX_TILT:
            return StepInfo(unstable=True, reason=f"rollover (roll {roll:.2f}, pitch {pitch:.2f} rad)")
        if self.first_contact:
            return StepInfo(terminated=True, reason=self.first_contact)
        if self.first_limit:
            return StepInfo(terminated=True, reason=self.first_limit)
        return StepInfo()

    def tool_position(self) -> np.ndarray:
        """The tool site in the arm-base frame (m). Shape: (3,)."""
        d = self.data
        rotation = d.xmat[self.arm_base].reshape(3, 3)
        return np.asarray(rotation.T @ (d.site_xpos[self.tool] - d.xpos[self.arm_base]))

    def read(self) -> np.ndarray:
        m, d, mj = self.model, self.data, self.mj
        velocity = np.zeros(6)
        mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_XBODY, self.chassis, velocity, 1)
        out = [*d.xpos[self.chassis], *_euler(d.xquat[self.chassis]), *velocity[3:], *velocity[:3]]
        if self.mode == "drive":
            omega = self.side_mean @ d.qvel[self.spin_dofs] * self.spec.belt_ratio
            torque = self.torque_sum / max(self.torque_count, 1)
            q, qd, tau = arm.HOME, np.zeros(4), np.zeros(4)
        else:
            omega, torque = np.zeros(2), np.zeros(2)
            q, qd, tau = d.qpos[self.arm_qpos], d.qvel[self.arm_dofs], d.actuator_force[self.actuators]
        out += [*omega, *torque, *q, *qd, *tau, *self.tool_position(), self.contacts, *self.command]
        return np.asarray(out, dtype=np.float64)

    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        renderer = self.mj.Renderer(self.model, height, width)
        renderer.update_scene(self.data, camera="chase" if self.mode == "drive" else "arm")
        frame = renderer.render()
        renderer.close()
        return np.asarray(frame)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (n, 3) arrays (np.cross is several times slower on small arrays)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _euler(quat: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of a MuJoCo quaternion (w, x, y, z)."""
    w, x, y, z = quat
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float(roll), float(pitch), float(yaw)
