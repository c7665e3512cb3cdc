"""Backend `reacher.mujoco`: gymnasium's 2-link planar reacher in MuJoCo, driven by its two motors.

The model is `abstractor_reacher.model.reacher_xml()` (gymnasium's asset without the target). The
commands are gymnasium's actions: the normalized motor controls in [−1, 1] (torque = 200 N·m × ctrl),
held for one sample (`sample_dt`, a whole number of the model's 0.01 s RK4 steps; gymnasium's
frame skip of 2 is `sample_dt: 0.02`).

Reset: the arm at rest in a configuration drawn from the scene seed, joint0 uniform in [−π, π) and
joint1 uniform in [−`start_q1`, `start_q1`] (with `random_start: false`, at q = 0), so the same seed
always rebuilds the same start. joint0 is reported wrapped to [−π, π) and marked circular; joint1
runs into its ±3 rad limit, which MuJoCo resolves as a soft constraint (physics, not an episode
end: `reacher.limit` reports it). A step is unstable on a non-finite state, a MuJoCo bad-state
warning or a joint speed above 1000 rad/s.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from abstractor.contracts.backend import Backend, Signal, SignalCatalog, Simulation, StepInfo
from abstractor.contracts.mujoco_sim import BadStateWatch, mujoco_fingerprint, state_status
from abstractor.registry import NoParams, backends, import_module
from abstractor_reacher.model import BASE_BODY, GEAR, JOINT1_LIMIT, JOINTS, TIP_BODY, reacher_xml

MAX_QVEL = 1e3
"""rad/s: a joint faster than this means the integrator has blown up."""
LIMIT_TOLERANCE = 1e-3
"""rad: joint1 this close to (or past) its limit counts as at the limit."""


class ReacherParams(BaseModel):
    """Parameters of `reacher.mujoco`."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    random_start: bool = Field(
        default=True, description="Reset to a configuration drawn from the scene seed (else q = 0), at rest."
    )
    start_q1: float = Field(
        default=2.5,
        ge=0,
        lt=JOINT1_LIMIT,
        description="Random starts draw joint1 uniformly within ±start_q1 (rad); joint0 in [−π, π).",
    )


def _catalog() -> SignalCatalog:
    signals: list[Signal] = []
    signals.append(
        Signal("reacher.q.joint0", "rad", "base hinge angle about z, wrapped to [-pi, pi)", circular=True)
    )
    signals.append(Signal("reacher.q.joint1", "rad", "elbow hinge angle about z (limit ±3 rad)"))
    for joint in JOINTS:
        signals.append(Signal(f"reacher.qd.{joint}", "rad/s", f"{joint} speed"))
    for joint in JOINTS:
        signals.append(Signal(f"reacher.tau.{joint}", "N*m", f"{joint} motor torque (200 N*m x ctrl)"))
    for axis in "xy":
        signals.append(
            Signal(f"reacher.tip.{axis}", "m", f"fingertip {axis} in the base frame (world frame, z up)")
        )
    signals.append(Signal("reacher.limit", "1", "1 when joint1 is at its ±3 rad limit, else 0"))
    for joint in JOINTS:
        signals.append(
            Signal(
                f"reacher.ctrl.{joint}",
                "1",
                f"{joint} motor control (gymnasium's action); torque = 200 N*m x ctrl",
                "command",
                bounds=(-1.0, 1.0),
            )
        )
    return SignalCatalog(tuple(signals))


CATALOG = _catalog()
COMMANDS = CATALOG.of_kind("command")


@backends.register("reacher.mujoco", params=ReacherParams)
class ReacherBackend(Backend):
    """gymnasium's 2-link planar MuJoCo reacher (its own asset, target removed), torque-controlled."""

    regime_params = NoParams
    version = "5"

    def catalog(self) -> SignalCatalog:
        return CATALOG

    def fingerprint(self, regime: BaseModel) -> str:
        assert isinstance(self.params, ReacherParams)
        return mujoco_fingerprint(reacher_xml(), {"params": self.params.model_dump()})

    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> Simulation:
        assert isinstance(self.params, ReacherParams)
        return ReacherSim(self.params, seed, sample_dt)


def start_configuration(params: ReacherParams, seed: int) -> np.ndarray:
    """The reset configuration of scene `seed` (rad). Shape: (2,)."""
    if not params.random_start:
        return np.zeros(len(JOINTS))
    rng = np.random.default_rng(seed)
    return np.array([rng.uniform(-math.pi, math.pi), rng.uniform(-params.start_q1, params.start_q1)])


def wrap(angle: float) -> float:
    """`angle` wrapped to [−π, π)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


class ReacherSim(Simulation):
    """One reacher. `step` holds the motor controls for `sample_dt`."""

    def __init__(self, params: ReacherParams, seed: int, sample_dt: float) -> None:
        self.mj: Any = import_module("mujoco", "mujoco")
        self.model = self.mj.MjModel.from_xml_string(reacher_xml())
        self.data = self.mj.MjData(self.model)
        self.watch = BadStateWatch(self.mj, self.data)
        substeps = sample_dt / self.model.opt.timestep
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(
                f"sample_dt {sample_dt} must be a whole multiple of the reacher's timestep "
                f"{self.model.opt.timestep}"
            )
        self.substeps = round(substeps)
        self.sample_dt = sample_dt
        self.start = start_configuration(params, seed)
        self.tip = self.mj.mj_name2id(self.model, self.mj.mjtObj.mjOBJ_BODY, TIP_BODY)
        self.base = self.mj.mj_name2id(self.model, self.mj.mjtObj.mjOBJ_BODY, BASE_BODY)
        self.ctrl = np.zeros(len(JOINTS))

    def reset(self) -> None:
        """At rest in the seed's start configuration, motors off."""
        self.mj.mj_resetData(self.model, self.data)
        self.watch.arm()
        self.data.qpos[:] = self.start
        self.ctrl = np.zeros(len(JOINTS))
        self.data.ctrl[:] = self.ctrl
        self.mj.mj_forward(self.model, self.data)

    def step(self, command: np.ndarray) -> StepInfo:
        self.ctrl = np.clip(np.asarray(command, dtype=np.float64), -1.0, 1.0)
        self.data.ctrl[:] = self.ctrl
        for _ in range(self.substeps):
            self.mj.mj_step(self.model, self.data)
        self.mj.mj_forward(self.model, self.data)
        return state_status(self.watch, self.data, MAX_QVEL) or StepInfo()

    def tip_position(self) -> np.ndarray:
        """The fingertip in the base frame (m). Shape: (3,)."""
        d = self.data
        rotation = d.xmat[self.base].reshape(3, 3)
        return np.asarray(rotation.T @ (d.xpos[self.tip] - d.xpos[self.base]))

    def read(self) -> np.ndarray:
        d = self.data
        q, qd = d.qpos, d.qvel
        limit = float(abs(q[1]) >= JOINT1_LIMIT - LIMIT_TOLERANCE)
        tip = self.tip_position()
        return np.array(
            [wrap(float(q[0])), q[1], qd[0], qd[1], *(GEAR * self.ctrl), tip[0], tip[1], limit, *self.ctrl],
            dtype=np.float64,
        )

    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        """A top-down view of the arena."""
        # gymnasium's MJCF keeps MuJoCo's default 640 x 480 offscreen buffer: grow it to the frame.
        visual = self.model.vis.global_
        visual.offwidth, visual.offheight = max(visual.offwidth, width), max(visual.offheight, height)
        camera = self.mj.MjvCamera()
        camera.lookat[:] = (0.0, 0.0, 0.0)
        camera.distance, camera.elevation, camera.azimuth = 0.9, -90.0, 90.0
        renderer = self.mj.Renderer(self.model, height, width)
        renderer.update_scene(self.data, camera=camera)
        frame = renderer.render()
        renderer.close()
        return np.asarray(frame)
