"""Excitation `reacher_torques`: seeded smooth random motor torques for the reacher's two joints.

Each episode draws one family (uniformly):

- ``doublets``: per joint, a train of move-and-stop pulses. A pulse is one full sine period,
  u(t) = A·sin(2π t / T) for t in [0, T], with A uniform in [−`max_ctrl`, `max_ctrl`] and T uniform
  in `doublet_s`, separated by rests uniform in [0, `rest_s`]. Its first half accelerates the joint
  and its second half brakes it again, so the joint ends near rest a displacement ≈ 200·A·T² / (2π·I)
  away (I ≈ 1 kg·m², the armature): reaching-like motions whose speeds stay bounded.
- ``smooth``: per joint, a piecewise-linear interpolation of knots uniform in
  [−`smooth_ctrl`, `smooth_ctrl`] every `knot_s` (uniform range) seconds, starting from 0. Its
  non-zero mean torques build up speed and drive joint1 into its ±3 rad limit, so the data also shows
  sustained motion and the limit.

Open-loop and state-blind by contract: the motors are the reacher's normalized controls (gymnasium's
actions), clipped to their bounds. Command signals other than `joints` are held at 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from abstractor import registry as reg
from abstractor.contracts.backend import SignalCatalog
from abstractor.contracts.excitation import Excitation, Maneuver
from abstractor.errors import UsageError
from abstractor_reacher.model import JOINTS

FAMILIES = ("doublets", "smooth")


def _positive_range(value: tuple[float, float], name: str) -> None:
    if not 0 < value[0] <= value[1]:
        raise ValueError(f"{name} must be an ordered pair of positive seconds, got {value}")


class ReacherTorquesParams(BaseModel):
    """Params of `reacher_torques`; regimes override them."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    joints: tuple[str, ...] = Field(
        default=tuple(f"reacher.ctrl.{joint}" for joint in JOINTS),
        min_length=1,
        description="The motor command signals it drives.",
    )
    duration_s: float = Field(default=3.0, gt=0, description="Episode length in seconds.")
    max_ctrl: float = Field(
        default=0.3, gt=0, le=1, description="Largest doublet amplitude (units of ctrl; torque = 200·ctrl)."
    )
    doublet_s: tuple[float, float] = Field(
        default=(0.15, 0.6), description="Range of a doublet's period T (s)."
    )
    rest_s: float = Field(default=0.3, ge=0, description="Longest rest between two doublets (s).")
    smooth_ctrl: float = Field(
        default=0.08, gt=0, le=1, description="Largest knot of the smooth family (units of ctrl)."
    )
    knot_s: tuple[float, float] = Field(
        default=(0.1, 0.4), description="Range of the interval between two knots (s)."
    )
    families: tuple[str, ...] = Field(
        default=FAMILIES, min_length=1, description=f"Families drawn from, uniformly; any of {FAMILIES}."
    )

    @field_validator("joints", "doublet_s", "knot_s", "families", mode="before")
    @classmethod
    def _tuples_from_lists(cls, value: Any) -> Any:
        # Resolved specs keep params in JSON form (lists).
        return tuple(value) if isinstance(value, list) else value

    @model_validator(mode="after")
    def _consistent(self) -> ReacherTorquesParams:
        _positive_range(self.doublet_s, "doublet_s")
        _positive_range(self.knot_s, "knot_s")
        unknown = sorted(set(self.families) - set(FAMILIES))
        if unknown:
            raise ValueError(f"unknown families {unknown}; known: {list(FAMILIES)}")
        return self


@reg.excitations.register("reacher_torques", params=ReacherTorquesParams)
class ReacherTorques(Excitation):
    """Smooth random motor torques: move-and-stop sine doublets or interpolated random knots."""

    params: ReacherTorquesParams

    def families(self) -> tuple[str, ...]:
        return self.params.families

    def episode(self, rng: np.random.Generator, commands: SignalCatalog, sample_dt: float) -> Maneuver:
        """Draw one torque sequence.

        Returns:
            The commands in catalog order, shape (n_steps, len(commands)), n_steps = duration_s / sample_dt.

        Raises:
            UsageError: a joint's command signal is missing, or sample_dt <= 0.
        """
        p = self.params
        if sample_dt <= 0:
            raise UsageError(f"reacher_torques needs sample_dt > 0, got {sample_dt}")
        missing = [name for name in p.joints if name not in commands]
        if missing:
            raise UsageError(
                f"reacher_torques needs the command signals {missing}, which the backend lacks "
                f"(its commands: {list(commands.names)}); set the param joints"
            )
        n_steps = max(1, round(p.duration_s / sample_dt))
        t = np.arange(n_steps) * sample_dt
        family = p.families[int(rng.integers(len(p.families)))]
        draw = self._doublets if family == "doublets" else self._smooth
        out = np.zeros((n_steps, len(commands)))
        for name in p.joints:
            out[:, commands.index(name)] = draw(rng, t)
        for j, signal in enumerate(commands):
            if signal.bounds is not None:
                out[:, j] = np.clip(out[:, j], *signal.bounds)
        return Maneuver(out, family)

    def _doublets(self, rng: np.random.Generator, t: np.ndarray) -> np.ndarray:
        p = self.params
        u = np.zeros_like(t)
        start = rng.uniform(0.0, p.rest_s)
        while start < t[-1]:
            period = rng.uniform(*p.doublet_s)
            amplitude = rng.uniform(-p.max_ctrl, p.max_ctrl)
            inside = (t >= start) & (t < start + period)
            u[inside] = amplitude * np.sin(2 * np.pi * (t[inside] - start) / period)
            start += period + rng.uniform(0.0, p.rest_s)
        return u

    def _smooth(self, rng: np.random.Generator, t: np.ndarray) -> np.ndarray:
        p = self.params
        knots = [0.0]
        while knots[-1] < t[-1]:
            knots.append(knots[-1] + rng.uniform(*p.knot_s))
        values = rng.uniform(-p.smooth_ctrl, p.smooth_ctrl, len(knots))
        values[0] = 0.0
        return np.interp(t, knots, values)
