"""Seeded open-loop driver maneuvers for a skid-steered tracked vehicle (steering, throttle, braking).

An episode is one of eleven maneuver families, with its amplitudes, frequencies and durations drawn per
episode. Most families start from rest with a straight launch (throttle ramped up) and then run their
steering pattern; the low-speed families (pivot turns, launch-brake, stop-and-go, coast-down) shape
the pedal themselves. Throttle and braking share one signed pedal value (positive throttle, negative
braking), so they are pressed together only in `pedal_mix`, which adds a braking level on top: a policy
commands both independently, and an NRD that never saw both pressed let a braked, throttled, steered
vehicle creep and turn (0.1 rad/s) where MuJoCo's stands still. The steering and the pedals are rate
limited from 0, then clipped to the signal bounds. Arm joint targets (`arm.q_cmd.<joint>`), when the catalog has them, are
held at the arm's HOME pose; any other command signal is held at 0 (clipped to its bounds).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from abstractor import registry as reg
from abstractor.contracts.backend import SignalCatalog
from abstractor.contracts.excitation import Excitation, Maneuver, command_matrix, rate_limit, require_driver
from plugins.tracked import arm

FAMILY_NAMES = (
    "step_steer",
    "doublet",
    "sine_steer",
    "chirp",
    "pivot",
    "launch_brake",
    "steer_while_braking",
    "multi_steer",
    "coast_down",
    "stop_and_go",
    "pedal_mix",
)
ARM_HOLD = {f"arm.q_cmd.{joint}": float(q) for joint, q in zip(arm.JOINTS, arm.HOME, strict=True)}
"""Arm targets held during driving maneuvers, by command-signal name."""


class TrackedManeuversParams(BaseModel):
    """Params of `tracked_maneuvers`; regimes override them."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    steering: str = Field(default="driver.steering", description="Skid-steer command signal, in [-1, 1].")
    throttle: str = Field(default="driver.throttle", description="Throttle command signal, in [0, 1].")
    braking: str = Field(default="driver.braking", description="Braking command signal, in [0, 1].")
    family_weights: dict[str, float] = Field(
        default_factory=lambda: dict.fromkeys(FAMILY_NAMES, 1.0),
        description="Relative weight of each maneuver family; families not listed are never drawn.",
    )
    duration_min_s: float = Field(default=12.0, gt=0, description="Shortest episode in seconds.")
    duration_max_s: float = Field(default=16.0, gt=0, description="Longest episode in seconds.")
    throttle_scale: float = Field(default=1.0, gt=0, le=1, description="Multiplies every throttle level.")
    steering_scale: float = Field(default=1.0, gt=0, le=1, description="Multiplies every steering amplitude.")
    steering_rate: float = Field(default=2.0, gt=0, description="Largest steering change per second.")
    pedal_rate: float = Field(default=2.0, gt=0, description="Largest throttle or braking change per second.")

    @field_validator("family_weights")
    @classmethod
    def _known_families(cls, weights: dict[str, float]) -> dict[str, float]:
        unknown = sorted(set(weights) - set(FAMILY_NAMES))
        if unknown:
            raise ValueError(f"unknown maneuver family {unknown}; known: {list(FAMILY_NAMES)}")
        if any(w < 0 for w in weights.values()):
            raise ValueError(f"maneuver family weights must be non-negative, got {weights}")
        if sum(weights.values()) <= 0:
            raise ValueError(f"maneuver family weights must sum to more than 0, got {weights}")
        return weights

    @model_validator(mode="after")
    def _ordered_durations(self) -> TrackedManeuversParams:
        if self.duration_min_s > self.duration_max_s:
            raise ValueError(
                f"duration_min_s ({self.duration_min_s}) must not exceed duration_max_s ({self.duration_max_s})"
            )
        return self


@dataclass(frozen=True)
class Draw:
    """What every family generator gets.

    Attributes:
        t: Time since the episode start in s. Shape: (n_steps,).
        launch_s: Duration of the straight launch of the launching families in s.
        throttle: Cruise throttle level, scaled by `throttle_scale`.
        steering: Steering amplitude, scaled by `steering_scale`.
        segment_s: Duration of one maneuver segment (a steering hold, a doublet) in s.
        throttle_scale: Scales throttle levels a family draws itself.
        steering_scale: Scales steering levels a family draws itself.
    """

    t: np.ndarray
    launch_s: float
    throttle: float
    steering: float
    segment_s: float
    throttle_scale: float
    steering_scale: float

    @property
    def after(self) -> np.ndarray:
        """Time since the launch ended (negative during the launch). Shape: (n_steps,)."""
        return self.t - self.launch_s


# A family returns the steering and the pedal targets (pedal > 0 throttle, < 0 braking), each (n_steps,),
# and optionally a braking level (n_steps,) pressed on top of the pedal.
Family = Callable[[np.random.Generator, Draw], tuple[np.ndarray, ...]]


def _segments(d: Draw) -> np.ndarray:
    """Index of the segment each step falls in after the launch (-1 during the launch). Shape: (n_steps,)."""
    return np.where(d.after < 0, -1, np.floor(d.after / d.segment_s)).astype(np.int64)


def _launched(d: Draw, steer: np.ndarray, pedal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Straight launch (throttle ramped from 0 to the cruise level), then the family's pattern."""
    launching = d.after < 0
    ramp = d.throttle * d.t / d.launch_s
    return np.where(launching, 0.0, steer), np.where(launching, ramp, pedal)


def _per_segment(values: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """`values[seg]`, 0 during the launch. Shape: like `seg`."""
    return np.where(seg < 0, 0.0, values[np.maximum(seg, 0)])


def _cycles(
    rng: np.random.Generator, t: np.ndarray, on: tuple[float, float], off: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Alternating on/off phases of drawn durations (s) from t = 0.

    Returns:
        (cycle index, in the on phase) per step, each shaped like `t`.
    """
    edges, start = [], 0.0
    while start <= t[-1]:
        on_end = start + rng.uniform(*on)
        end = on_end + rng.uniform(*off)
        edges.append((start, on_end, end))
        start = end
    bounds = np.array(edges)
    cycle = np.searchsorted(bounds[:, 2], t, side="right")
    cycle = np.minimum(cycle, len(edges) - 1)
    return cycle, t < bounds[cycle, 1]


def step_steer(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Steering steps: a held level of random sign every other segment, straight in between."""
    seg = _segments(d)
    n = max(int(seg.max()), 0) + 1
    levels = d.steering * rng.uniform(0.5, 1.0, n) * rng.choice([-1.0, 1.0], n) * (np.arange(n) % 2 == 1)
    return _launched(d, _per_segment(levels, seg), np.full_like(d.t, d.throttle))


def doublet(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Per segment, a steering pulse one way, then the other way, then straight."""
    hold = rng.uniform(0.25, 0.4) * d.segment_s
    seg, within = _segments(d), np.mod(np.maximum(d.after, 0.0), d.segment_s)
    signs = _per_segment(rng.choice([-1.0, 1.0], size=max(int(seg.max()), 0) + 1), seg)
    shape = np.select([within < hold, within < 2 * hold], [1.0, -1.0], 0.0)
    return _launched(d, d.steering * signs * shape, np.full_like(d.t, d.throttle))


def sine_steer(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """A steering sine of one drawn frequency (0.1-0.5 Hz)."""
    phase = 2 * np.pi * rng.uniform(0.1, 0.5) * np.maximum(d.after, 0.0)
    return _launched(d, d.steering * rng.choice([-1.0, 1.0]) * np.sin(phase), np.full_like(d.t, d.throttle))


def chirp(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """A steering sine whose frequency sweeps linearly from 0.05-0.1 Hz to 0.5-1 Hz."""
    f0, f1 = rng.uniform(0.05, 0.1), rng.uniform(0.5, 1.0)
    tau = np.maximum(d.after, 0.0)
    span = max(float(d.after[-1]), 1e-9)
    phase = 2 * np.pi * (f0 * tau + 0.5 * (f1 - f0) * tau**2 / span)
    return _launched(d, d.steering * rng.choice([-1.0, 1.0]) * np.sin(phase), np.full_like(d.t, d.throttle))


def pivot(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Pivot-like turns from low speed: near-full steering for 2-4 s, then a braked stop.

    The throttle of a turn is drawn from [0, 1]·scale: too little to pivot is data too (the vehicle
    stays put), and the steering stays on, at a new level, during a third of the stops.
    """
    cycle, on = _cycles(rng, d.t, (2.0, 4.0), (1.0, 2.0))
    n = int(cycle.max()) + 1
    steer = d.steering_scale * rng.uniform(0.8, 1.0, n) * rng.choice([-1.0, 1.0], n)
    throttle = d.throttle_scale * rng.uniform(0.0, 1.0, n)
    brake = rng.uniform(0.5, 1.0, n)
    stop_steer = np.where(rng.random(n) < 1 / 3, rng.uniform(-1.0, 1.0, n), 0.0) * d.steering_scale
    return np.where(on, steer[cycle], stop_steer[cycle]), np.where(on, throttle[cycle], -brake[cycle])


def launch_brake(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Cycles of a straight launch (3-6 s, nearly straight) and a hard braking (2-3 s)."""
    cycle, on = _cycles(rng, d.t, (3.0, 6.0), (2.0, 3.0))
    n = int(cycle.max()) + 1
    throttle = d.throttle_scale * rng.uniform(0.5, 1.0, n)
    brake = rng.uniform(0.4, 1.0, n)
    drift = d.steering * rng.uniform(-0.2, 0.2, n)
    return np.where(on, drift[cycle], 0.0), np.where(on, throttle[cycle], -brake[cycle])


def steer_while_braking(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """After the launch, cycles of driving straight for a segment, then braking 1.5-3 s while steering."""
    cycle, on = _cycles(rng, np.maximum(d.after, 0.0), (d.segment_s, d.segment_s), (1.5, 3.0))
    n = int(cycle.max()) + 1
    steer = d.steering * rng.uniform(0.5, 1.0, n) * rng.choice([-1.0, 1.0], n)
    brake = rng.uniform(0.2, 0.8, n)
    return _launched(d, np.where(on, 0.0, steer[cycle]), np.where(on, d.throttle, -brake[cycle]))


def multi_steer(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Random steering levels in [-amplitude, amplitude], one per segment, at per-segment throttle."""
    seg = _segments(d)
    n = max(int(seg.max()), 0) + 1
    steer = _per_segment(rng.uniform(-d.steering, d.steering, n), seg)
    throttle = _per_segment(d.throttle_scale * rng.uniform(0.3, 1.0, n), seg)
    return _launched(d, steer, throttle)


def coast_down(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Accelerate straight for 4-8 s at 0.6-1 throttle, then coast (no pedal), steering small steps."""
    drive_s = rng.uniform(4.0, 8.0)
    throttle = d.throttle_scale * rng.uniform(0.6, 1.0)
    coasting = d.t >= drive_s
    seg = np.floor(np.maximum(d.t - drive_s, 0.0) / d.segment_s).astype(np.int64)
    levels = d.steering * rng.uniform(-0.5, 0.5, int(seg.max()) + 1)
    return np.where(coasting, levels[seg], 0.0), np.where(coasting, 0.0, throttle)


def stop_and_go(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, np.ndarray]:
    """Cycles of going (2-4 s, gentle steering) and stopping and waiting (1.5-3 s).

    A stop brakes (0.5-1) or, one time in three, only releases the pedal; while waiting the steering
    is held at a random level in [-1, 1]·scale half of the time (standing still under any steering
    and pedal is part of the vehicle's behaviour a policy can ask for).
    """
    cycle, on = _cycles(rng, d.t, (2.0, 4.0), (1.5, 3.0))
    n = int(cycle.max()) + 1
    throttle = d.throttle_scale * rng.uniform(0.3, 0.8, n)
    steer = d.steering * rng.uniform(-0.3, 0.3, n)
    brake = np.where(rng.random(n) < 1 / 3, 0.0, rng.uniform(0.5, 1.0, n))
    wait_steer = np.where(rng.random(n) < 0.5, rng.uniform(-1.0, 1.0, n), 0.0) * d.steering_scale
    return np.where(on, steer[cycle], wait_steer[cycle]), np.where(on, throttle[cycle], -brake[cycle])


def pedal_mix(rng: np.random.Generator, d: Draw) -> tuple[np.ndarray, ...]:
    """Both pedals at once, from rest: per 1-3 s segment a steering level in [-1, 1]·scale, a throttle in
    [0, 1]·scale and, two segments in three, a braking level in [0, 1] pressed with it (the vehicle then
    stands, creeps or turns slowly, depending on which wins)."""
    cycle, _ = _cycles(rng, d.t, (1.0, 3.0), (0.0, 0.0))
    n = int(cycle.max()) + 1
    steer = d.steering_scale * rng.uniform(-1.0, 1.0, n)
    throttle = d.throttle_scale * rng.uniform(0.0, 1.0, n)
    brake = np.where(rng.random(n) < 2 / 3, rng.uniform(0.0, 1.0, n), 0.0)
    return steer[cycle], throttle[cycle], brake[cycle]


FAMILIES: dict[str, Family] = {
    "step_steer": step_steer,
    "doublet": doublet,
    "sine_steer": sine_steer,
    "chirp": chirp,
    "pivot": pivot,
    "launch_brake": launch_brake,
    "steer_while_braking": steer_while_braking,
    "multi_steer": multi_steer,
    "coast_down": coast_down,
    "stop_and_go": stop_and_go,
    "pedal_mix": pedal_mix,
}


@reg.excitations.register("tracked_maneuvers", params=TrackedManeuversParams)
class TrackedManeuvers(Excitation):
    """Seeded skid-steer driver maneuvers (steps, doublets, sines, chirps, pivots, braking, coasting).

    Steering, throttle and braking are looked up by the names in the params; arm targets of the
    catalog are held at HOME, any other command signal at 0 (clipped to its bounds).
    """

    params: TrackedManeuversParams

    def families(self) -> tuple[str, ...]:
        return tuple(name for name in FAMILY_NAMES if self.params.family_weights.get(name, 0.0) > 0)

    def episode(self, rng: np.random.Generator, commands: SignalCatalog, sample_dt: float) -> Maneuver:
        """Draw one maneuver.

        Returns:
            The commands in catalog order, shape (n_steps, len(commands)), n_steps = duration / sample_dt.

        Raises:
            UsageError: the catalog lacks the steering, throttle or braking signal, or sample_dt <= 0.
        """
        p = self.params
        require_driver("tracked_maneuvers", (p.steering, p.throttle, p.braking), commands, sample_dt)

        names = self.families()
        weights = np.array([p.family_weights[name] for name in names])
        family = names[int(rng.choice(len(names), p=weights / weights.sum()))]
        n_steps = max(1, round(rng.uniform(p.duration_min_s, p.duration_max_s) / sample_dt))
        d = Draw(
            t=np.arange(n_steps) * sample_dt,
            launch_s=rng.uniform(1.0, 2.5),
            throttle=p.throttle_scale * rng.uniform(0.4, 1.0),
            steering=p.steering_scale * rng.uniform(0.3, 1.0),
            segment_s=rng.uniform(1.5, 4.0),
            throttle_scale=p.throttle_scale,
            steering_scale=p.steering_scale,
        )
        steer, pedal, *extra = FAMILIES[family](rng, d)
        steer = rate_limit(steer, p.steering_rate * sample_dt)
        pedal = rate_limit(pedal, p.pedal_rate * sample_dt)
        braking = np.maximum(-pedal, 0.0)
        if extra:  # a braking level on top of the pedal
            braking = np.minimum(braking + rate_limit(extra[0], p.pedal_rate * sample_dt), 1.0)
        columns = {p.steering: steer, p.throttle: np.maximum(pedal, 0.0), p.braking: braking}
        return Maneuver(command_matrix(commands, columns, n_steps, ARM_HOLD), family)
