"""Helpers for backends built on MuJoCo: its silent resets, a fingerprint of what a backend builds, and
`MujocoSimulation`, the skeleton of a simulator.

MuJoCo checks every step for a position, velocity or acceleration that is NaN, infinite or huge
(above 1e10); on one it resets `MjData` to the model's initial state, counts a warning and goes on.
The state a backend reads afterwards is finite, so an ``isfinite`` check sees a jump back to the
start pose, not a blow-up. `BadStateWatch` reads those warning counters instead.

Importing this module does not import MuJoCo: the watch takes the module and the `MjData` it watches,
`mujoco_fingerprint` reads the installed version from the package metadata, and a `MujocoSimulation`
imports MuJoCo when it is made.
"""

from __future__ import annotations

import abc
import hashlib
import importlib.metadata
import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from abstractor.contracts.backend import Simulation, StepInfo
from abstractor.registry import import_module

BAD_STATE_WARNINGS = {
    "mjWARN_BADQPOS": "qpos",
    "mjWARN_BADQVEL": "qvel",
    "mjWARN_BADQACC": "qacc",
    "mjWARN_BADCTRL": "ctrl",
}
"""MuJoCo's warnings of a bad state (it resets the data) or a bad control (it drops every actuator force)."""


class BadStateWatch:
    """Tells whether MuJoCo reset a bad state (or dropped a bad control) since the last `arm`.

    MuJoCo's reset clears every warning counter and then counts the warning that caused it, so a
    counter does not grow on a second reset; `arm` zeroes the counters and `check` reports any that
    is not zero. Call `arm` at the start of `Simulation.reset` (a blow-up while settling is then
    reported by the first step) and `check` at the end of every `Simulation.step`.

    Args:
        mujoco: The imported ``mujoco`` module.
        data: The `mujoco.MjData` the simulation steps.
    """

    def __init__(self, mujoco: Any, data: Any) -> None:
        self.data = data
        self.kinds = [
            (int(getattr(mujoco.mjtWarning, name)), short) for name, short in BAD_STATE_WARNINGS.items()
        ]
        self.counters = data.warning.number  # a view of every warning's counter
        self.index = np.array([kind for kind, _ in self.kinds])

    def arm(self) -> None:
        """Zero the counters of the bad-state warnings."""
        self.counters[self.index] = 0

    def check(self) -> StepInfo | None:
        """``StepInfo(unstable=True)`` naming the bad quantities when MuJoCo found one, else None."""
        counts = self.counters[self.index]
        if not counts.any():
            return None
        bad = [short for (_, short), count in zip(self.kinds, counts, strict=True) if count > 0]
        state = [short for short in bad if short != "ctrl"]
        if state:
            reason = f"MuJoCo reset a non-finite or huge state (bad {', '.join(state)})"
            return StepInfo(unstable=True, reason=reason)
        return StepInfo(unstable=True, reason="MuJoCo dropped a non-finite or huge control")


def mujoco_version() -> str:
    """The installed MuJoCo's version (``mujoco.__version__``), read without importing it."""
    try:
        return importlib.metadata.version("mujoco")
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def mujoco_fingerprint(mjcf: str, physics: Any) -> str:
    """A sha256 (hex) of a generated model, the numbers a backend builds it from and MuJoCo's version.

    Args:
        mjcf: The MJCF text the backend compiles.
        physics: JSON-serialisable numbers the backend simulates with beyond the MJCF (dataclass
            fields, validated params); anything else is rendered with `repr`.
    """
    text = json.dumps(
        {"mjcf": mjcf, "physics": physics, "mujoco": mujoco_version()}, sort_keys=True, default=repr
    )
    return hashlib.sha256(text.encode()).hexdigest()


def state_status(watch: BadStateWatch, data: Any, max_qvel: float) -> StepInfo | None:
    """``StepInfo(unstable=True)`` on a bad state MuJoCo reset, a non-finite state or a speed above
    `max_qvel` (rad/s or m/s of any degree of freedom: the solver blew up), else None."""
    bad = watch.check()  # MuJoCo resets a NaN or huge state itself: the state read is finite
    if bad is not None:
        return bad
    top = float(np.abs(data.qvel).max())  # NaN when any speed is
    if not (math.isfinite(top) and np.isfinite(data.qpos).all()):
        return StepInfo(unstable=True, reason="non-finite state")
    if top > max_qvel:
        return StepInfo(unstable=True, reason=f"solver blow-up (|qvel| > {max_qvel:g})")
    return None


STABLE = StepInfo()
"""The status of a step that went well (`StepInfo` is frozen: one instance serves every step)."""


def euler_zyx(quat: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw, rad) of a MuJoCo quaternion (w, x, y, z)."""
    w, x, y, z = quat.tolist()
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(min(max(2 * (w * y - z * x), -1.0), 1.0))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class MujocoSimulation(Simulation, abc.ABC):
    """The skeleton a MuJoCo simulator of a ground robot shares: sub-steps, settle, step, status, render.

    `step` clips the command to [`command_low`, `command_high`], clears the sample's accumulators
    (`_clear`), runs `_substep` once per physics step and returns `_status`. `reset` resets the data,
    puts the robot at rest (`_rest`) and settles it for `settle_s` under the `hold` command with gravity
    ramped in over `ramp_fraction` of the settle (`_ramp` follows the ramp), clearing the accumulators
    before the settle's last sample so that they describe it; `_settled` finishes. `_status` reports
    unstable on a bad state MuJoCo reset (`BadStateWatch`), a non-finite state, any speed above
    `max_qvel`, or the `tilt_body`'s roll or pitch past `tilt_limits`; then the subclass's own end
    (`_end`).

    A subclass sets `tilt_body`, `hold`, `command_low` and `command_high` in its `__init__` after calling
    this one, and implements `_rest`, `_substep` and `read`.

    Args:
        xml: The MJCF text of the scene.
        physics_dt: The physics step (s); the MJCF's timestep should be the same.
        sample_dt: The sample period (s), a whole multiple of `physics_dt`.
        settle_s: Seconds of the settle in `reset`.
        edit: Called with the compiled model before its data is made (e.g. to set height-field data).

    Raises:
        ValueError: `sample_dt` is not a whole multiple of `physics_dt`.
    """

    max_qvel: float = 1e3
    """Speed (rad/s or m/s) of any degree of freedom above which the solver has blown up."""
    tilt_limits: tuple[float, float] = (1.2, 1.2)
    """|roll| and |pitch| (rad) above which the robot has rolled over."""
    ramp_fraction: float = 0.3
    """Fraction of the settle over which gravity is ramped in."""
    forward_after_step: bool = True
    """Whether `step` runs `mj_forward` after the last physics step, so that `read` sees the kinematics
    of the new state."""
    camera: str = "chase"
    """The camera `render` looks through."""

    def __init__(
        self,
        xml: str,
        physics_dt: float,
        sample_dt: float,
        settle_s: float,
        edit: Callable[[Any], None] | None = None,
    ) -> None:
        self.mj: Any = import_module("mujoco", "mujoco")
        substeps = sample_dt / physics_dt
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(f"sample_dt {sample_dt} must be a whole multiple of physics_dt {physics_dt}")
        self.substeps = round(substeps)
        self.sample_dt, self.physics_dt, self.settle_s = sample_dt, physics_dt, settle_s
        self.model = self.mj.MjModel.from_xml_string(xml)
        if edit is not None:
            edit(self.model)
        self.data = self.mj.MjData(self.model)
        self.watch = BadStateWatch(self.mj, self.data)
        self.gravity = self.model.opt.gravity.copy()
        self.tilt_body = 0
        self.hold = np.zeros(0)
        self.command_low = self.command_high = np.zeros(0)
        self.command = np.zeros(0)

    @abc.abstractmethod
    def _rest(self) -> None:
        """Put the state (and any state of the subclass) at rest before the settle."""

    def _ramp(self, scale: float) -> None:
        """Follow the settle's gravity ramp (`scale` of full gravity)."""

    @abc.abstractmethod
    def _substep(self, command: np.ndarray, powered: bool) -> None:
        """One physics step under `command` (`powered` False while settling)."""

    def _clear(self) -> None:
        """Zero the per-sample accumulators."""

    def _settled(self) -> None:
        """Finish `reset` after the settle."""

    def _end(self) -> StepInfo | None:
        """The subclass's own end of an episode after a stable step, or None."""
        return None

    def reset(self) -> None:
        """Reset the data, put the robot at rest (`_rest`), settle it under `hold` while gravity ramps in, then `_settled`."""
        mj = self.mj
        mj.mj_resetData(self.model, self.data)
        self.watch.arm()
        self._rest()
        steps = round(self.settle_s / self.physics_dt)
        ramp = max(1, round(self.ramp_fraction * steps))
        for k in range(steps):
            if k == steps - self.substeps:
                self._clear()
            scale = min(1.0, (k + 1) / ramp)
            self.model.opt.gravity[:] = self.gravity * scale
            self._ramp(scale)
            self._substep(self.hold, powered=False)
        self.model.opt.gravity[:] = self.gravity
        if self.forward_after_step:
            mj.mj_forward(self.model, self.data)
        self._settled()

    def step(self, command: np.ndarray) -> StepInfo:
        """Hold the clipped `command` for `sample_dt` (one `_substep` per physics step); the step's status."""
        self.command = np.clip(np.asarray(command, dtype=np.float64), self.command_low, self.command_high)
        self._clear()
        self._substeps(self.command)
        if self.forward_after_step:
            self.mj.mj_forward(self.model, self.data)
        return self._status()

    def _substeps(self, command: np.ndarray) -> None:
        """The sample's powered physics steps: one `_substep` each (a backend may run them in one call)."""
        for _ in range(self.substeps):
            self._substep(command, powered=True)

    def _status(self) -> StepInfo:
        bad = state_status(self.watch, self.data, self.max_qvel)
        if bad is not None:
            return bad
        roll, pitch, _ = euler_zyx(self.data.xquat[self.tilt_body])
        if abs(roll) > self.tilt_limits[0] or abs(pitch) > self.tilt_limits[1]:
            return StepInfo(unstable=True, reason=f"rollover (roll {roll:.2f}, pitch {pitch:.2f} rad)")
        return self._end() or STABLE

    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        """An RGB frame (height, width, 3) of the scene through `camera`."""
        renderer = self.mj.Renderer(self.model, height, width)
        renderer.update_scene(self.data, camera=self.camera)
        frame = renderer.render()
        renderer.close()
        return np.asarray(frame)
