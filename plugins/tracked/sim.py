"""`TrackedSim`: what the tracked vehicle's two simulators share (the model, the settle in `reset`, the
step and its status checks, the sample layout and rendering); `DriveSim` and `ReachSim` add their mode."""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from abstractor.contracts.backend import Simulation, StepInfo
from abstractor.contracts.mujoco_sim import BadStateWatch
from abstractor.registry import import_module
from plugins.tracked import arm, mjcf
from plugins.tracked.m113 import M113
from plugins.tracked.params import TrackedParams, TrackedRegime
from plugins.tracked.signals import COMMAND_HIGH, COMMAND_LOW, N_DRIVER

MAX_QVEL = 1e3  # rad/s or m/s of any degree of freedom: above it the solver has blown up
MAX_TILT = 1.2  # rad of roll or pitch: above it the vehicle has rolled over


class TrackedSim(Simulation, abc.ABC):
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
        self._mode_ids()
        self._prepare()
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

    @abc.abstractmethod
    def _mode_ids(self) -> None:
        """Look up the mode's joints, bodies and actuators."""

    def _prepare(self) -> None:
        """Anything the mode sets up once on the model, after the look-ups."""

    def _clear(self) -> None:
        """Zero the per-sample accumulators."""
        self.torque_sum = np.zeros(2)
        self.torque_count = 0
        self.contacts = 0
        self.first_contact = ""
        self.first_limit = ""

    @abc.abstractmethod
    def _rest(self) -> None:
        """Put the mode's state at rest before the settle."""

    def _ramp(self, scale: float) -> None:
        """Follow the gravity ramp of the settle (`scale` of full gravity)."""

    @abc.abstractmethod
    def _substep(self, command: np.ndarray, powered: bool) -> None:
        """One physics step under `command` (all commands; `powered`: the driveline may drive)."""

    @abc.abstractmethod
    def _mode_signals(self) -> tuple[np.ndarray, ...]:
        """Sprocket speeds and torques (2 each), arm q, q̇ and τ (4 each) of the sample."""

    def reset(self) -> None:
        """Rest on the ground: gravity (and the suspension preload) ramped in over 30 % of `settle_s`, then held.

        Drive mode holds the brakes; reach mode holds the arm's PD target at HOME.
        """
        mj = self.mj
        mj.mj_resetData(self.model, self.data)
        self.watch.arm()
        self._rest()
        steps = round(self.params.settle_s / self.params.physics_dt)
        ramp = max(1, round(0.3 * steps))
        hold = np.concatenate([[0.0, 0.0, 1.0], arm.HOME])
        for k in range(steps):
            scale = min(1.0, (k + 1) / ramp)
            self.model.opt.gravity[:] = self.gravity * scale
            self._ramp(scale)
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
        omega, torque, q, qd, tau = self._mode_signals()
        out += [*omega, *torque, *q, *qd, *tau, *self.tool_position(), self.contacts, *self.command]
        return np.asarray(out, dtype=np.float64)

    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        renderer = self.mj.Renderer(self.model, height, width)
        renderer.update_scene(self.data, camera="chase" if self.mode == "drive" else "arm")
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
