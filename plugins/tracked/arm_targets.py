"""Seeded smooth joint-target sequences for an arm (the tracked vehicle's `reach` mode).

The target q_cmd starts at the arm's HOME pose. A random goal is drawn uniformly within the joint
limits (the command bounds of the catalog) shrunk by `margin`, and q_cmd moves towards it by at most
`max_step` per joint and sample; a new goal is drawn every `retarget_s` (jittered). The driver
commands, when the catalog has them, are zero with the brake fully on; any other command signal is
held at 0 (clipped to its bounds).

The margin keeps the PD-driven joints off their limits, where the backend ends the episode: the
joints lag the moving target and overshoot it when it stops, and the shoulder sags below it under the
arm's weight. In `mujoco.tracked`'s reach mode the joints went at most 0.033 rad past the goal range
over 300 seeded 4 s episodes, so the default 0.15 rad leaves ample room; episodes then end at the first
contact (hull or ground, about 2 s on average) or run their full length, not at a joint limit.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from abstractor import registry as reg
from abstractor.contracts.backend import SignalCatalog
from abstractor.contracts.excitation import Excitation, Maneuver, command_matrix
from abstractor.errors import UsageError
from plugins.tracked import arm

FAMILY = "targets"
DRIVER_HOLD = {"driver.steering": 0.0, "driver.throttle": 0.0, "driver.braking": 1.0}
"""Driver commands held while the arm moves, by command-signal name."""


class ArmTargetsParams(BaseModel):
    """Params of `arm_targets`; regimes override them."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    joints: tuple[str, ...] = Field(
        default=tuple(f"arm.q_cmd.{joint}" for joint in arm.JOINTS),
        min_length=1,
        description="Joint-target command signals, in the order of `home` and `max_step`.",
    )
    home: tuple[float, ...] = Field(
        default=tuple(float(q) for q in arm.HOME), description="Start targets (rad), one per joint."
    )
    max_step: tuple[float, ...] = Field(
        default=(0.05, 0.04, 0.04, 0.04), description="Largest target change per sample (rad), one per joint."
    )
    margin: float = Field(
        default=0.15,
        ge=0,
        description="Goals keep this far inside the joint limits (rad): room for the PD's overshoot and sag.",
    )
    retarget_s: float = Field(default=1.0, gt=0, description="Mean seconds between two goals.")
    retarget_jitter: float = Field(
        default=0.25, ge=0, lt=1, description="Each interval is retarget_s times U(1 - jitter, 1 + jitter)."
    )
    duration_s: float = Field(default=4.0, gt=0, description="Episode length in seconds.")

    @model_validator(mode="after")
    def _one_per_joint(self) -> ArmTargetsParams:
        n = len(self.joints)
        if len(self.home) != n or len(self.max_step) != n:
            raise ValueError(
                f"home ({len(self.home)}) and max_step ({len(self.max_step)}) need one value per joint ({n})"
            )
        if any(step <= 0 for step in self.max_step):
            raise ValueError(f"max_step must be positive, got {self.max_step}")
        return self


@reg.excitations.register("arm_targets", params=ArmTargetsParams)
class ArmTargets(Excitation):
    """Smooth random joint targets: rate-limited moves towards goals drawn within the joint limits."""

    params: ArmTargetsParams

    def families(self) -> tuple[str, ...]:
        return (FAMILY,)

    def _limits(self, commands: SignalCatalog) -> tuple[np.ndarray, np.ndarray]:
        """Goal range per joint: the command bounds shrunk by `margin` (rad)."""
        p = self.params
        missing = [name for name in p.joints if name not in commands]
        if missing:
            raise UsageError(
                f"arm_targets needs the command signals {missing}, which the backend lacks "
                f"(its commands: {list(commands.names)}); set the param joints"
            )
        bounds = [commands[name].bounds for name in p.joints]
        if any(b is None for b in bounds):
            raise UsageError(f"arm_targets needs bounds (the joint limits) on the signals {list(p.joints)}")
        low = np.array([b[0] for b in bounds if b is not None]) + p.margin
        high = np.array([b[1] for b in bounds if b is not None]) - p.margin
        if (low >= high).any():
            raise UsageError(f"arm_targets: margin {p.margin} rad leaves no room inside the joint limits")
        return low, high

    def episode(self, rng: np.random.Generator, commands: SignalCatalog, sample_dt: float) -> Maneuver:
        """Draw one target sequence.

        Returns:
            The commands in catalog order, shape (n_steps, len(commands)), n_steps = duration_s / sample_dt;
            the first row holds `home`.

        Raises:
            UsageError: a joint-target signal is missing or unbounded, or sample_dt <= 0.
        """
        p = self.params
        if sample_dt <= 0:
            raise UsageError(f"arm_targets needs sample_dt > 0, got {sample_dt}")
        low, high = self._limits(commands)
        n_steps = max(1, round(p.duration_s / sample_dt))
        max_step = np.array(p.max_step)
        q = np.array(p.home, dtype=np.float64)
        targets = np.empty((n_steps, len(q)))
        goal, next_goal_s = q, 0.0
        for k in range(n_steps):
            targets[k] = q
            if k * sample_dt >= next_goal_s - 1e-9:
                goal = rng.uniform(low, high)
                next_goal_s += p.retarget_s * rng.uniform(1 - p.retarget_jitter, 1 + p.retarget_jitter)
            gap = goal - q
            q = np.where(np.abs(gap) <= max_step, goal, q + np.sign(gap) * max_step)
        columns = {name: targets[:, j] for j, name in enumerate(p.joints)}
        return Maneuver(command_matrix(commands, columns, n_steps, DRIVER_HOLD), FAMILY)
