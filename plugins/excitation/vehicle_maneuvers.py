"""Seeded open-loop driver maneuvers for a wheeled vehicle (steering, throttle, braking).

An episode is one maneuver family in one speed band. It starts from rest with a straight launch
(throttle ramped up), then runs the family's steering pattern, and may end with a braking stop. The
throttle and braking share one signed pedal value (positive throttle, negative braking), so they are
pressed together only in `pedal_mix`, which adds a braking level on top: a policy commands both
independently, and an NRD that never saw both pressed drove a braked, throttled HMMWV 31 m where
MuJoCo moved 2 m (issue 19's probe). The pedals and the steering are rate limited, then clipped to the
signal bounds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from abstractor import registry as reg
from abstractor.contracts.backend import SignalCatalog
from abstractor.contracts.excitation import Excitation, Maneuver, command_matrix, rate_limit, require_driver

FAMILY_WEIGHTS = {
    "multi_steer": 0.30,
    "sustained_turn": 0.20,
    "sine_steer": 0.15,
    "chirp": 0.15,
    "doublet": 0.10,
    "steer_while_braking": 0.10,
    "pedal_mix": 0.10,
}
BAND_WEIGHTS = {"low": 0.25, "medium": 0.25, "fast": 0.25, "mixed": 0.25}


@dataclass(frozen=True)
class Band:
    """Ranges a speed band draws from (each a (low, high) pair).

    Attributes:
        throttle: Throttle level while driving, before `throttle_scale`.
        steering: Steering amplitude (normalized), before `steering_scale`.
        segment_s: Duration of one maneuver segment (a steering hold, a sine period, a doublet) in s.
    """

    throttle: tuple[float, float]
    steering: tuple[float, float]
    segment_s: tuple[float, float]


BANDS = {
    "low": Band(throttle=(0.25, 0.45), steering=(0.5, 1.0), segment_s=(2.0, 4.0)),
    "medium": Band(throttle=(0.45, 0.7), steering=(0.3, 0.7), segment_s=(3.0, 5.0)),
    "fast": Band(throttle=(0.7, 1.0), steering=(0.1, 0.35), segment_s=(4.0, 7.0)),
    "mixed": Band(throttle=(0.25, 1.0), steering=(0.1, 1.0), segment_s=(2.0, 7.0)),
}


def _check_weights(weights: dict[str, float], known: tuple[str, ...], what: str) -> dict[str, float]:
    unknown = sorted(set(weights) - set(known))
    if unknown:
        raise ValueError(f"unknown {what} {unknown}; known: {list(known)}")
    if any(w < 0 for w in weights.values()):
        raise ValueError(f"{what} weights must be non-negative, got {weights}")
    if sum(weights.values()) <= 0:
        raise ValueError(f"{what} weights must sum to more than 0, got {weights}")
    return weights


class VehicleManeuversParams(BaseModel):
    """Params of `vehicle_maneuvers`; regimes override them (e.g. soft soil: 12-18 s, scales < 1)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    steering: str = Field(default="driver.steering", description="Steering command signal, in [-1, 1].")
    throttle: str = Field(default="driver.throttle", description="Throttle command signal, in [0, 1].")
    braking: str = Field(default="driver.braking", description="Braking command signal, in [0, 1].")
    family_weights: dict[str, float] = Field(
        default_factory=lambda: dict(FAMILY_WEIGHTS),
        description="Relative weight of each maneuver family; families not listed are never drawn.",
    )
    band_weights: dict[str, float] = Field(
        default_factory=lambda: dict(BAND_WEIGHTS),
        description="Relative weight of each speed band (low, medium, fast, mixed); unlisted bands get 0.",
    )
    duration_min_s: float = Field(default=20.0, gt=0, description="Shortest episode in seconds.")
    duration_max_s: float = Field(default=20.0, gt=0, description="Longest episode in seconds.")
    throttle_scale: float = Field(default=1.0, gt=0, le=1, description="Multiplies every throttle level.")
    steering_scale: float = Field(default=1.0, gt=0, le=1, description="Multiplies every steering amplitude.")
    steering_rate: float = Field(default=1.0, gt=0, description="Largest steering change per second.")
    pedal_rate: float = Field(default=2.0, gt=0, description="Largest throttle or braking change per second.")
    stop_probability: float = Field(
        default=0.5, ge=0, le=1, description="Chance that an episode ends with a braking stop."
    )

    @field_validator("family_weights")
    @classmethod
    def _known_families(cls, weights: dict[str, float]) -> dict[str, float]:
        return _check_weights(weights, tuple(FAMILY_WEIGHTS), "maneuver family")

    @field_validator("band_weights")
    @classmethod
    def _known_bands(cls, weights: dict[str, float]) -> dict[str, float]:
        return _check_weights(weights, tuple(BANDS), "speed band")

    @model_validator(mode="after")
    def _ordered_durations(self) -> VehicleManeuversParams:
        if self.duration_min_s > self.duration_max_s:
            raise ValueError(
                f"duration_min_s ({self.duration_min_s}) must not exceed duration_max_s ({self.duration_max_s})"
            )
        return self


@dataclass(frozen=True)
class Draw:
    """What every family generator gets: the time axis and the episode's band draws.

    Attributes:
        t: Time since the launch ended in s (negative during the launch). Shape: (n_steps,).
        band: The speed band's ranges; per-segment throttle levels are drawn from `band.throttle`.
        throttle: Cruise throttle level, scaled by `throttle_scale`.
        steering: Steering amplitude, scaled by `steering_scale`.
        segment_s: Duration of one maneuver segment in s.
        throttle_scale: Scales throttle levels a family draws itself.
    """

    t: np.ndarray
    band: Band
    throttle: float
    steering: float
    segment_s: float
    throttle_scale: float


# A family returns the steering and the pedal targets (pedal > 0 throttle, < 0 braking), each (n_steps,),
# and optionally a braking level pressed on top of the pedal's throttle.
Family = Callable[[np.random.Generator, Draw], tuple[np.ndarray, ...]]


def _segments(d: Draw) -> np.ndarray:
    """Index of the maneuver segment each step falls in (-1 during the launch). Shape: (n_steps,)."""
    return np.where(d.t < 0, -1, np.floor(d.t / d.segment_s)).astype(np.int64)


def _n_segments(seg: np.ndarray) -> int:
    """How many segments `_segments` numbered (at least 1, also when the launch fills the episode)."""
    return max(int(seg.max()), 0) + 1


def _cruise(rng: np.random.Generator, d: Draw) -> np.ndarray:
    """A throttle level per segment, drawn in the band (wide for mixed). Shape: (n_steps,)."""
    seg = _segments(d)
    levels = d.throttle_scale * rng.uniform(*d.band.throttle, size=_n_segments(seg))
    return np.where(seg < 0, 0.0, levels[np.maximum(seg, 0)])


def multi_steer(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Random steering steps, one level in [-amplitude, amplitude] per segment."""
    seg = _segments(d)
    levels = rng.uniform(-d.steering, d.steering, size=_n_segments(seg))
    return np.where(seg < 0, 0.0, levels[np.maximum(seg, 0)]), _cruise(rng, d)


def sustained_turn(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """One steady turn at constant throttle for the whole episode."""
    steer = rng.choice([-1.0, 1.0]) * d.steering * rng.uniform(0.6, 1.0)
    return np.where(d.t < 0, 0.0, steer), np.where(d.t < 0, 0.0, d.throttle)


def sine_steer(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """A sine of steering with one period per segment."""
    phase = 2 * np.pi * np.maximum(d.t, 0.0) / d.segment_s
    return d.steering * rng.choice([-1.0, 1.0]) * np.sin(phase), _cruise(rng, d)


def chirp(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """A steering sine whose frequency sweeps linearly from 0.05-0.1 Hz to 0.5-1 Hz."""
    f0, f1 = rng.uniform(0.05, 0.1), rng.uniform(0.5, 1.0)
    tau = np.maximum(d.t, 0.0)
    span = max(float(d.t[-1]), 1e-9)
    phase = 2 * np.pi * (f0 * tau + 0.5 * (f1 - f0) * tau**2 / span)
    return d.steering * rng.choice([-1.0, 1.0]) * np.sin(phase), np.where(d.t < 0, 0.0, d.throttle)


def doublet(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Per segment, a steering pulse one way, then the other way, then straight."""
    hold = rng.uniform(0.25, 0.4) * d.segment_s
    seg, within = _segments(d), np.mod(np.maximum(d.t, 0.0), d.segment_s)
    signs = rng.choice([-1.0, 1.0], size=_n_segments(seg))[np.maximum(seg, 0)]
    shape = np.select([within < hold, within < 2 * hold], [1.0, -1.0], 0.0)
    return np.where(seg < 0, 0.0, d.steering * signs * shape), _cruise(rng, d)


def steer_while_braking(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Cycles of driving straight for one segment, then braking for 1.5-3 s while steering."""
    brake_s = rng.uniform(1.5, 3.0)
    cycle = np.floor(np.maximum(d.t, 0.0) / (d.segment_s + brake_s)).astype(np.int64)
    braking = (d.t >= 0) & (np.mod(np.maximum(d.t, 0.0), d.segment_s + brake_s) >= d.segment_s)
    n_cycles = int(cycle.max()) + 1
    steer_levels = rng.uniform(0.5, 1.0, n_cycles) * rng.choice([-1.0, 1.0], n_cycles) * d.steering
    brake_levels = rng.uniform(0.2, 0.8, n_cycles)
    steer = np.where(braking, steer_levels[cycle], 0.0)
    pedal = np.where(braking, -brake_levels[cycle], np.where(d.t < 0, 0.0, d.throttle))
    return steer, pedal


def pedal_mix(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, ...]:
    """Both pedals at once: per segment a steering level in [-amplitude, amplitude], the band's
    throttle and, two segments in three, a braking level in [0, 1] pressed with it (the vehicle then
    slows, holds or creeps, depending on which wins)."""
    seg = _segments(d)
    n = _n_segments(seg)
    steer = rng.uniform(-d.steering, d.steering, size=n)
    brake = np.where(rng.random(n) < 2 / 3, rng.uniform(0.0, 1.0, n), 0.0)
    index = np.maximum(seg, 0)
    return np.where(seg < 0, 0.0, steer[index]), _cruise(rng, d), np.where(seg < 0, 0.0, brake[index])


FAMILIES: dict[str, Family] = {
    "multi_steer": multi_steer,
    "sustained_turn": sustained_turn,
    "sine_steer": sine_steer,
    "chirp": chirp,
    "doublet": doublet,
    "steer_while_braking": steer_while_braking,
    "pedal_mix": pedal_mix,
}


def _pick(rng: np.random.Generator, weights: dict[str, float], names: tuple[str, ...]) -> str:
    p = np.array([weights.get(name, 0.0) for name in names])
    return names[int(rng.choice(len(names), p=p / p.sum()))]


@reg.excitations.register("vehicle_maneuvers", params=VehicleManeuversParams)
class VehicleManeuvers(Excitation):
    """Seeded driver maneuvers (multi-steer, turns, sines, chirps, doublets, braking, both pedals) over
    speed bands.

    Steering, throttle and braking are looked up by the names in the params; any other command
    signal of the catalog is held at 0 (clipped to its bounds).
    """

    params: VehicleManeuversParams

    def families(self) -> tuple[str, ...]:
        return tuple(name for name in FAMILIES if self.params.family_weights.get(name, 0.0) > 0)

    def episode(self, rng: np.random.Generator, commands: SignalCatalog, sample_dt: float) -> Maneuver:
        """Draw one maneuver.

        Returns:
            The commands in catalog order, shape (n_steps, len(commands)), n_steps = duration / sample_dt.

        Raises:
            UsageError: the catalog lacks the steering, throttle or braking signal, or sample_dt <= 0.
        """
        p = self.params
        require_driver("vehicle_maneuvers", (p.steering, p.throttle, p.braking), commands, sample_dt)

        family = _pick(rng, p.family_weights, self.families())
        band = BANDS[_pick(rng, p.band_weights, tuple(BANDS))]
        n_steps = max(1, round(rng.uniform(p.duration_min_s, p.duration_max_s) / sample_dt))
        launch_s = rng.uniform(1.0, 2.5)
        d = Draw(
            t=np.arange(n_steps) * sample_dt - launch_s,
            band=band,
            throttle=p.throttle_scale * rng.uniform(*band.throttle),
            steering=p.steering_scale * rng.uniform(*band.steering),
            segment_s=rng.uniform(*band.segment_s),
            throttle_scale=p.throttle_scale,
        )
        steer, pedal, *extra = FAMILIES[family](rng, d)
        overlay = extra[0] if extra else np.zeros(n_steps)
        launching = d.t < 0  # straight, throttle ramped linearly from rest to the cruise level
        pedal = np.where(launching, d.throttle * (1.0 + d.t / launch_s), pedal)
        if family not in ("steer_while_braking", "pedal_mix") and rng.random() < p.stop_probability:
            stopping = d.t >= d.t[-1] - rng.uniform(2.0, 4.0)
            steer = np.where(stopping & ~launching, 0.0, steer)
            pedal = np.where(stopping & ~launching, -rng.uniform(0.3, 0.9), pedal)

        steer = rate_limit(steer, p.steering_rate * sample_dt)
        pedal = rate_limit(pedal, p.pedal_rate * sample_dt)
        overlay = rate_limit(overlay, p.pedal_rate * sample_dt)
        braking = np.minimum(np.maximum(-pedal, 0.0) + overlay, 1.0)
        columns = {p.steering: steer, p.throttle: np.maximum(pedal, 0.0), p.braking: braking}
        return Maneuver(command_matrix(commands, columns, n_steps), family)
