"""`TrackedSim`: what the tracked vehicle's two simulators share (the model, the settle, the sample
layout); `DriveSim` and `ReachSim` add their mode. The step, its status checks and rendering are
`abstractor.contracts.mujoco_sim.MujocoSimulation`'s."""

from __future__ import annotations

import abc

import numpy as np

from abstractor.contracts.backend import StepInfo
from abstractor.contracts.mujoco_sim import MujocoSimulation, euler_zyx
from plugins.tracked import arm, mjcf
from plugins.tracked.m113 import M113
from plugins.tracked.params import TrackedParams, TrackedRegime
from plugins.tracked.signals import COMMAND_HIGH, COMMAND_LOW, N_DRIVER


class TrackedSim(MujocoSimulation, abc.ABC):
    """One tracked vehicle in one mode. `step` holds the command for `sample_dt`.

    The scene has nothing random (flat ground, fixed initial state), so `seed` changes nothing. Reset
    ramps gravity (and, in drive mode, the suspension preload) in over 30 % of `settle_s`, then holds:
    drive mode holds the brakes, reach mode the arm's PD target at HOME. A roll or pitch above 1.2 rad
    is a rollover.
    """

    def __init__(self, params: TrackedParams, regime: TrackedRegime, seed: int, sample_dt: float) -> None:
        self.spec = M113()
        xml = mjcf.tracked_xml(self.spec, regime.mode, params.physics_dt)
        super().__init__(xml, params.physics_dt, sample_dt, params.settle_s)
        self.params, self.regime, self.seed = params, regime, seed
        self.mode = regime.mode
        self.camera = "chase" if self.mode == "drive" else "arm"
        self._ids()
        self.tilt_body = self.chassis
        self.hold = np.concatenate([[0.0, 0.0, 1.0], arm.HOME])
        self.command_low, self.command_high = COMMAND_LOW, COMMAND_HIGH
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
        self.torque_sum = np.zeros(2)
        self.torque_count = 0
        self.contacts = 0
        self.first_contact = ""
        self.first_limit = ""

    @abc.abstractmethod
    def _mode_signals(self) -> tuple[np.ndarray, ...]:
        """Sprocket speeds and torques (2 each), arm q, q̇ and τ (4 each) of the sample."""

    def _settled(self) -> None:
        self.command = np.concatenate([np.zeros(N_DRIVER), arm.HOME])
        self._clear()

    def _end(self) -> StepInfo | None:
        if self.first_contact:
            return StepInfo(terminated=True, reason=self.first_contact)
        if self.first_limit:
            return StepInfo(terminated=True, reason=self.first_limit)
        return None

    def tool_position(self) -> np.ndarray:
        """The tool site in the arm-base frame (m). Shape: (3,)."""
        d = self.data
        rotation = d.xmat[self.arm_base].reshape(3, 3)
        return np.asarray(rotation.T @ (d.site_xpos[self.tool] - d.xpos[self.arm_base]))

    def read(self) -> np.ndarray:
        m, d, mj = self.model, self.data, self.mj
        velocity = np.zeros(6)
        mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_XBODY, self.chassis, velocity, 1)
        out = [*d.xpos[self.chassis], *euler_zyx(d.xquat[self.chassis]), *velocity[3:], *velocity[:3]]
        omega, torque, q, qd, tau = self._mode_signals()
        out += [*omega, *torque, *q, *qd, *tau, *self.tool_position(), self.contacts, *self.command]
        return np.asarray(out, dtype=np.float64)
