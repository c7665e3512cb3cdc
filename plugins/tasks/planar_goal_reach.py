"""The `planar_goal_reach` task: drive a planar vehicle to a goal point (the NRD paper's tracked-vehicle task).

Each env warm-starts from a recorded segment whose last sample is slow (below `max_start_speed`) and
gets a goal `distance` m away at a uniformly random `bearing` relative to its start heading. The
policy acts every `action_repeat` model steps (10 Hz over the 50 Hz model by default).

Action. The policy's raw outputs are squashed to each action channel's range,
a_j = low_j + (high_j − low_j)·(tanh(raw_j) + 1)/2; the defaults cap throttle and braking at 0.6.

Observation (float32, 11-D with three actions, in this order)::

    [ v̂x / velocity_scale, v̂y / velocity_scale, r̂ / yaw_rate_scale                 3
      goal in the body frame (x_b, y_b) / distance_scale, distance / distance_scale    3
      sin θ_e, cos θ_e  (θ_e = atan2(y_b, x_b), the bearing of the goal)               2
      last action, mapped back to [−1, 1] per channel ]                                 n_action

Reward, per policy step, with d the distance to the goal before (d₀) and after (d₁) the step::

    r = progress_weight·(d₀ − d₁) − heading_weight·|θ_e| − action_rate_weight·‖a_t − a_{t−1}‖²
        − pedal_weight·τ·β − yaw_rate_weight·max(|r̂| − yaw_rate_free, 0)² − time_penalty
        + arrival_bonus·1[arrived]

(the paper: 10, 0.05, 0.01, 0.05, 0.5 above 0.4 rad/s, 0.1 and 50 within 0.75 m). The goal is
reached ("arrived") when d < `success_radius` and, when `stop_speed` is set, the speed is below it
(on a course's last waypoint: the ones before it are passed through);
`centre_bonus` adds centre_bonus·(1 − d/success_radius) at arrival, so stopping on the goal pays
more than stopping at the tolerance edge. Arrival terminates the episode (the last waypoint of a
course, see below).

Terminations: arrival, a non-finite state or pose, d > `max_distance` or, with `min_forward_speed`,
v̂x below it (both cost `leave_penalty`). The last one keeps the policy inside the data's support: a
vehicle without a reverse gear never rolls backwards in its data, and a policy that learns to reverse
inside the NRD exploits its extrapolation (seen: the M113 NRD drifting to −0.8 m/s at a standstill
under braking, which the simulator does not). Truncation: `max_steps`.

Courses. `course: random` (training, and the transfer's `goals` battery) draws one goal per
episode; `course: figure8` chains 8 waypoints on a lemniscate of Gerono, (x, y) = A·(sin t, sin t·cos t)
at t = kπ/4, k = 1..8, in the start frame, spanning ±A in x and ±A/2 in y, waypoints 4 and 8 at the
start: reaching a waypoint moves the goal on to the next one. The transfer runs it twice with the
same policy: `figure8` at the spec's `figure8_size` and `figure8_paper` at A = 30 m, the paper's
route "spanning ±30 m" (App. G; the paper gives only that extent, so y keeps the lemniscate's ±A/2).

Transfer verdicts. Beside the task's own `success` (its arrival rule: `success_radius`, `stop_speed`)
every episode is judged by two fixed rules on its recorded trace, whatever the task's params:
`success_paper` (the paper's: within 0.75 m at any speed, `PAPER_SUCCESS_RADIUS`; the paper's episode
ends at that first entry) and `success_stop` (within 0.75 m below `STOP_SPEED`, or below the task's
`stop_speed` when it has one), so a policy trained with either rule is scored by both. On a course,
the waypoints before the last are passed through at any speed under every rule.

Resets. Each reset draws a uniformly random segment among the slow ones and a goal from a
`torch.Generator` seeded by `seed`. With `evaluation: true` env i takes slow segment i mod n and the
i-th goal of a list drawn once from `seed`, so a battery is the same for every policy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator

from abstractor import registry as reg
from abstractor.contracts.env import Layout, Provider, Segment, WarmStart, check_segments
from abstractor.contracts.kit import SegmentBank, action_rate_l2
from abstractor.contracts.task import (
    Battery,
    Task,
    TaskParams,
    derived_problems,
    finite_or_none,
    missing_names,
    unknown_names,
)
from abstractor.errors import UsageError
from plugins.tasks.trajectory_tracking_params import POSE_OUTPUTS, world_to_body

FIGURE8_WAYPOINTS = 8

PAPER_SUCCESS_RADIUS = 0.75
"""The paper's success tolerance (m): a goal is reached at the first entry within it, at any speed (NRD paper
Sec. 5.4.1, reward term b·1[d < 0.75] and Table tab:tracked-arm-ppo "Success tolerance 0.75 m"; Sec. 5.5:
"100/100 goals within 0.75 m", the policy "stops on entering the goal region")."""

STOP_SPEED = 1.0
"""Speed (m/s) below which an entry within `PAPER_SUCCESS_RADIUS` counts as a stop for `success_stop` when the
task has no `stop_speed` of its own: the default profile's `task.params.stop_speed` in specs/tracked_vehicle.yaml."""

PAPER_FIGURE8_HALF_WIDTH = 30.0
"""Half-width A (m) of the `figure8_paper` battery: the paper's figure-8 route "spanning ±30 m" (App. G, Chrono
Policy Evaluation for Tracked Vehicle and Robot Arm); y spans ±A/2 on the lemniscate."""


class PlanarGoalReachParams(TaskParams):
    """Params of `planar_goal_reach` (defaults: the NRD paper's tracked-vehicle goal task)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    pose: str = Field(default="pose", description="Derived entry with outputs x, y (m) and yaw (rad).")
    vx: str = Field(default="vx", description="State channel of the body-frame forward speed (m/s).")
    vy: str = Field(default="vy", description="State channel of the body-frame lateral speed (m/s).")
    yaw_rate: str = Field(default="wz", description="State channel of the yaw rate (rad/s).")
    action_range: dict[str, list[float]] = Field(
        default_factory=lambda: {"steering": [-1.0, 1.0], "throttle": [0.0, 0.6], "braking": [0.0, 0.6]},
        description="Per action channel: [low, high] that tanh(raw) is mapped onto; every action channel "
        "needs one.",
    )
    pedals: list[str] = Field(
        default_factory=lambda: ["throttle", "braking"],
        description="The two action channels whose product τ·β is penalized; [] for none.",
    )
    distance: list[float] = Field(
        default_factory=lambda: [20.0, 40.0], description="[min, max] goal distance from the start (m)."
    )
    bearing: list[float] = Field(
        default_factory=lambda: [-math.pi, math.pi],
        description="[min, max] goal bearing relative to the start heading (rad).",
    )
    success_radius: float = Field(default=0.75, gt=0, description="Arrival radius around the goal (m).")
    stop_speed: float | None = Field(
        default=None, gt=0, description="Arrival also needs the speed below this (m/s); None: any speed."
    )
    max_start_speed: float = Field(
        default=0.5, gt=0, description="Warm-start only from segments whose last sample is slower (m/s)."
    )
    progress_weight: float = Field(default=10.0, ge=0, description="Reward per metre of progress.")
    heading_weight: float = Field(default=0.05, ge=0, description="Penalty per rad of |θ_e|.")
    action_rate_weight: float = Field(default=0.01, ge=0, description="Penalty on ‖a_t − a_{t−1}‖².")
    pedal_weight: float = Field(default=0.05, ge=0, description="Penalty on τ·β.")
    yaw_rate_weight: float = Field(default=0.5, ge=0, description="Penalty on max(|r| − free, 0)².")
    yaw_rate_free: float = Field(default=0.4, ge=0, description="Yaw rate that is free of penalty (rad/s).")
    time_penalty: float = Field(default=0.1, ge=0, description="Penalty per policy step.")
    arrival_bonus: float = Field(default=50.0, ge=0, description="Bonus at arrival.")
    centre_bonus: float = Field(
        default=0.0, ge=0, description="Extra bonus·(1 − d/success_radius) at arrival."
    )
    max_distance: float = Field(default=80.0, gt=0, description="Terminate beyond this distance (m).")
    min_forward_speed: float | None = Field(
        default=None,
        description="Terminate (with `leave_penalty`) when v̂x falls below this (m/s): the edge of the state "
        "region the data covers (a vehicle without reverse never has vx < 0 in its data); None: no check.",
    )
    leave_penalty: float = Field(
        default=20.0, ge=0, description="Penalty of a termination by `min_forward_speed` or `max_distance`."
    )
    velocity_scale: float = Field(default=5.0, gt=0, description="Observation scale of v̂x, v̂y (m/s).")
    yaw_rate_scale: float = Field(default=1.0, gt=0, description="Observation scale of r̂ (rad/s).")
    distance_scale: float = Field(default=10.0, gt=0, description="Observation scale of the goal (m).")
    action_repeat: int = Field(default=5, ge=1, description="Model steps one policy action is held for.")
    max_steps: int = Field(default=300, ge=1, description="Policy steps before an episode is truncated.")
    history: int = Field(
        default=1, ge=1, description="Policy steps of warm-start history the task needs (it observes none)."
    )
    reference_s: float = Field(
        default=0.2,
        gt=0,
        description="Seconds of each warm-start segment after its history (the stage that cuts segments "
        "uses it; the task only needs the history).",
    )
    course: Literal["random", "figure8"] = Field(
        default="random", description="One random goal per episode, or the chained figure-8 waypoints."
    )
    figure8_size: float = Field(
        default=20.0, gt=0, description="Half-width A of the figure-8 (m): it spans ±A in x and ±A/2 in y."
    )
    seed: int = Field(default=0, description="Seed of segment and goal draws.")
    evaluation: bool = Field(
        default=False, description="Env i takes slow segment i mod n and goal i of a fixed list."
    )

    @field_validator("distance", "bearing")
    @classmethod
    def _interval(cls, values: list[float]) -> list[float]:
        if len(values) != 2 or values[0] > values[1]:
            raise ValueError(f"must be [min, max] with min <= max, got {values}")
        return values

    @field_validator("action_range")
    @classmethod
    def _ranges(cls, values: dict[str, list[float]]) -> dict[str, list[float]]:
        for name, bounds in values.items():
            if len(bounds) != 2 or bounds[0] >= bounds[1]:
                raise ValueError(f"action_range '{name}' must be [low, high] with low < high, got {bounds}")
        return values

    @field_validator("pedals")
    @classmethod
    def _two_pedals(cls, values: list[str]) -> list[str]:
        if len(values) not in (0, 2):
            raise ValueError(f"pedals names two action channels (throttle, braking) or none, got {values}")
        return values


def figure8_waypoints(size: float) -> torch.Tensor:
    """The figure-8 course in the start frame: A·(sin t, sin t·cos t), t = kπ/4, k = 1..8. Shape: (8, 2)."""
    t = torch.arange(1, FIGURE8_WAYPOINTS + 1, dtype=torch.float64) * math.pi / 4
    return torch.stack([size * torch.sin(t), size * torch.sin(t) * torch.cos(t)], dim=1)


@reg.tasks.register("planar_goal_reach", params=PlanarGoalReachParams)
class PlanarGoalReach(Task):
    """Drive a planar vehicle to goal points 20–40 m away at any bearing (tracked-vehicle task).

    See the module docstring for the action map, observation, reward, courses and resets.

    Args:
        params: `PlanarGoalReachParams`.
        layout: Channel names; needs the `pose` derived entry, the velocity channels and every action
            channel in `action_range`.
        segments: Warm-start segments; they share one `history`; at least one ends slower than
            `max_start_speed`.
        num_envs: Batch size.
        dt: Seconds per model step.
        device: Where the buffers live.

    Attributes:
        goal: Current goal per env, world frame (m). Shape: (num_envs, 2).
        waypoint: Index of the current waypoint of the course. Shape: (num_envs,).
        distance: Distance to the goal after the last policy step (m). Shape: (num_envs,).

    Raises:
        UsageError: a channel the layout lacks, no slow segment, inconsistent segments.
    """

    params: PlanarGoalReachParams
    raw_squash = "tanh"  # process_action squashes with tanh

    def __init__(
        self,
        params: PlanarGoalReachParams,
        layout: Layout,
        segments: Sequence[Segment],
        num_envs: int,
        dt: float,
        device: torch.device,
    ) -> None:
        super().__init__(params, layout, segments, num_envs, dt, device)
        p = params
        self.n_actions = len(layout.action)
        self.n_obs = 8 + len(layout.action)
        self.action_repeat, self.max_steps = p.action_repeat, p.max_steps
        self.pose_columns = [layout.d(p.pose, name) for name in POSE_OUTPUTS]
        self.velocity_columns = [layout.s(p.vx), layout.s(p.vy), layout.s(p.yaw_rate)]
        self.pedal_columns = [layout.a(name) for name in p.pedals]
        unknown = [name for name in p.action_range if name not in layout.action]
        missing = [name for name in layout.action if name not in p.action_range]
        if unknown or missing:
            raise UsageError(
                f"planar_goal_reach action_range must name exactly the action channels {list(layout.action)}"
                f" (unknown: {unknown}, missing: {missing})"
            )
        dev = self.device
        self.action_low = torch.tensor([p.action_range[n][0] for n in layout.action], device=dev)
        self.action_high = torch.tensor([p.action_range[n][1] for n in layout.action], device=dev)
        self._load_segments(segments)
        self.generator = torch.Generator().manual_seed(p.seed)
        n = num_envs
        self.goal = torch.zeros(n, 2, dtype=torch.float64, device=dev)
        self.start = torch.zeros(n, 3, dtype=torch.float64, device=dev)
        self.waypoint = torch.zeros(n, dtype=torch.long, device=dev)
        self.reached = torch.zeros(n, dtype=torch.long, device=dev)  # waypoints reached this episode
        self.arrived = torch.zeros(n, dtype=torch.bool, device=dev)  # the last waypoint was reached
        self.hit = torch.zeros(n, dtype=torch.bool, device=dev)  # a waypoint was reached in the last step
        self.distance = torch.zeros(n, dtype=torch.float64, device=dev)
        self.previous_distance = torch.zeros(n, dtype=torch.float64, device=dev)
        self.heading_error = torch.zeros(n, dtype=torch.float64, device=dev)
        self.step_count = torch.zeros(n, dtype=torch.long, device=dev)
        self.action = torch.zeros(n, self.n_actions, device=dev)
        self.previous_action = torch.zeros(n, self.n_actions, device=dev)
        self.polar = torch.zeros(n, 2, dtype=torch.float64, device=dev)  # (distance, bearing) of the goal
        self.course = figure8_waypoints(p.figure8_size).to(dev)
        if p.evaluation:  # one fixed goal list: (distance, bearing) per env
            fixed = torch.Generator().manual_seed(p.seed)
            self.fixed_goals = self._draw_polar(n, fixed)

    # ----------------------------------------------------------------------------------------- setup

    def _load_segments(self, segments: Sequence[Segment]) -> None:
        p, layout = self.params, self.layout
        self.h = check_segments(segments, layout, "planar_goal_reach")
        speed = torch.stack([s.z[self.h - 1, self.velocity_columns[:2]].double().norm() for s in segments])
        slow = (speed < p.max_start_speed).nonzero().flatten()
        if len(slow) == 0:
            raise UsageError(
                f"no warm-start segment ends slower than max_start_speed = {p.max_start_speed} m/s (slowest: "
                f"{float(speed.min()):.2f} m/s); draw more references or raise max_start_speed"
            )
        self.slow = [segments[int(k)] for k in slow]
        self.bank = SegmentBank.build(self.slow, layout, "planar_goal_reach", self.device, min_history=1)

    def _draw_polar(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """(distance, bearing) of `n` goals. Shape: (n, 2), float64."""
        p = self.params
        u = torch.rand(n, 2, generator=generator, dtype=torch.float64)
        distance = p.distance[0] + (p.distance[1] - p.distance[0]) * u[:, 0]
        bearing = p.bearing[0] + (p.bearing[1] - p.bearing[0]) * u[:, 1]
        return torch.stack([distance, bearing], dim=1).to(self.device)

    # ------------------------------------------------------------------------------------ contract

    def batteries(self) -> tuple[Battery, ...]:
        """`goals`: one random goal per start; `figure8` and `figure8_paper`: the chained figure-8 course from
        the first start, at the spec's `figure8_size` and at the paper's ±30 m (`PAPER_FIGURE8_HALF_WIDTH`)."""
        course = {"course": "figure8", "max_steps": FIGURE8_WAYPOINTS * max(self.params.max_steps // 2, 1)}
        paper = {**course, "figure8_size": PAPER_FIGURE8_HALF_WIDTH}
        return (
            Battery("goals"),
            Battery("figure8", course, num_envs=1),
            Battery("figure8_paper", paper, num_envs=1),
        )

    def reset(self, env_ids: torch.Tensor, provider: Provider) -> WarmStart:
        """Draw a slow segment and a goal per env in `env_ids` (shape (n,))."""
        ids = env_ids.to(self.device, torch.long)
        p = self.params
        if p.evaluation:
            seg = ids % len(self.slow)
            polar = self.fixed_goals[ids]
        else:
            pick = torch.randint(len(self.slow), (len(ids),), generator=self.generator)
            seg = pick.to(self.device)
            polar = self._draw_polar(len(ids), self.generator)
        start = self.bank.derived[p.pose][seg][:, self.pose_columns]  # (n, 3)
        self.start[ids] = start
        self.waypoint[ids] = 0
        self.reached[ids] = 0
        self.arrived[ids] = False
        self.hit[ids] = False
        self.step_count[ids] = 0
        self.goal[ids] = self._goal_of(start, polar, torch.zeros_like(ids))
        applied = self.bank.a[seg, max(self.h - 2, 0)].float()
        self.action[ids] = applied
        self.previous_action[ids] = applied
        d = torch.hypot(*(self.goal[ids] - start[:, :2]).T)
        self.distance[ids] = d
        self.previous_distance[ids] = d
        self.polar[ids] = polar
        return self.bank.warm_start(seg)

    def _goal_of(self, start: torch.Tensor, polar: torch.Tensor, waypoint: torch.Tensor) -> torch.Tensor:
        """World-frame goals: the random goal, or waypoint `waypoint` of the course, seen from `start`."""
        if self.params.course == "figure8":
            local = self.course[waypoint.clamp_max(FIGURE8_WAYPOINTS - 1)]
        else:
            local = torch.stack(
                [polar[:, 0] * torch.cos(polar[:, 1]), polar[:, 0] * torch.sin(polar[:, 1])], 1
            )
        cos, sin = torch.cos(start[:, 2]), torch.sin(start[:, 2])
        return torch.stack(
            [
                start[:, 0] + cos * local[:, 0] - sin * local[:, 1],
                start[:, 1] + sin * local[:, 0] + cos * local[:, 1],
            ],
            dim=1,
        )

    @classmethod
    def layout_problems(cls, params: BaseModel, layout: Layout) -> list[tuple[str, str]]:
        """The pose entry, the speed and yaw-rate state channels, the action ranges and the pedals."""
        p = params
        assert isinstance(p, PlanarGoalReachParams)
        problems = derived_problems("pose", p.pose, layout, POSE_OUTPUTS)
        for name in ("vx", "vy", "yaw_rate"):
            problems += unknown_names(name, [getattr(p, name)], layout.state, "state channel")
        problems += unknown_names("action_range", p.action_range, layout.action, "action channel")
        problems += missing_names("action_range", layout.action, p.action_range, "action channel")
        return problems + unknown_names("pedals", p.pedals, layout.action, "action channel")

    def observation_layout(self) -> list[tuple[str, int, str]]:
        """The five parts of the observation (see the module docstring)."""
        p, m = self.params, len(self.layout.action)
        return [
            ("velocity", 3, f"vx, vy / {p.velocity_scale} m/s and yaw rate / {p.yaw_rate_scale} rad/s"),
            ("goal", 3, f"goal in the body frame (x, y) and its distance, / {p.distance_scale} m"),
            ("bearing", 2, "sin and cos of the goal's bearing in the body frame"),
            (
                "action",
                m,
                f"the last command ({', '.join(self.layout.action)}) mapped to [-1, 1] over its range",
            ),
        ]

    def action_processing(self) -> dict[str, Any]:
        """Absolute commands spanning [low, high] (no rate limit)."""
        m = len(self.layout.action)
        return {
            "squash": "tanh",
            "mode": "absolute",
            "columns": list(range(m)),
            "mean": finite_or_none((self.action_low + self.action_high) / 2),
            "scale": finite_or_none((self.action_high - self.action_low) / 2),
            "low": finite_or_none(self.action_low),
            "high": finite_or_none(self.action_high),
            "rate_limit": [None] * m,
        }

    def process_action(self, raw: torch.Tensor) -> torch.Tensor:
        """a = low + (high − low)·(tanh(raw) + 1)/2. Shapes: (num_envs, n_actions) → same."""
        unit = (torch.tanh(raw.to(self.action.dtype)) + 1) / 2
        a = self.action_low + (self.action_high - self.action_low) * unit
        self.previous_action.copy_(self.action)
        self.action.copy_(a)
        return a

    def _goal_frame(self, provider: Provider) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Goal in the body frame (x_b, y_b) and the distance, float64. Shapes: (num_envs,)."""
        pose = provider.derived[self.params.pose].to(self.device, torch.float64)[:, self.pose_columns]
        dx, dy = self.goal[:, 0] - pose[:, 0], self.goal[:, 1] - pose[:, 1]
        bx, by = world_to_body(dx, dy, pose[:, 2])
        return bx, by, torch.hypot(dx, dy)

    def _speed(self, provider: Provider) -> torch.Tensor:
        z = provider.z.to(self.device, torch.float64)
        return torch.hypot(z[:, self.velocity_columns[0]], z[:, self.velocity_columns[1]])

    def after_step(self, provider: Provider) -> None:
        """Distance before and after the step; arrival at the current waypoint moves the goal on."""
        p = self.params
        self.step_count += 1
        self.previous_distance.copy_(self.distance)
        bx, by, d = self._goal_frame(provider)
        self.heading_error.copy_(torch.atan2(by, bx))
        last = FIGURE8_WAYPOINTS if p.course == "figure8" else 1
        hit = d < p.success_radius
        if p.stop_speed is not None:  # stop on the course's last goal; pass through the waypoints before it
            hit &= (self._speed(provider) < p.stop_speed) | (self.reached < last - 1)
        hit &= ~self.arrived
        self.hit.copy_(hit)
        self.reached += hit.long()
        self.arrived |= hit & (self.reached >= last)
        self.distance.copy_(d)
        advance = hit & ~self.arrived
        if advance.any():
            self.waypoint += advance.long()
            self.goal.copy_(
                torch.where(advance[:, None], self._goal_of(self.start, self.polar, self.waypoint), self.goal)
            )
            # Progress towards the new waypoint starts from here.
            _, _, d_new = self._goal_frame(provider)
            self.previous_distance.copy_(
                torch.where(advance, d_new + (self.previous_distance - d), self.previous_distance)
            )
            self.distance.copy_(torch.where(advance, d_new, self.distance))

    def reward(self, provider: Provider) -> torch.Tensor:
        """Progress minus penalties, plus the arrival bonus. Shape: (num_envs,)."""
        p = self.params
        z = provider.z.to(self.device, torch.float64)
        r = p.progress_weight * (self.previous_distance - self.distance)
        r = r - p.heading_weight * self.heading_error.abs()
        r = r - p.action_rate_weight * action_rate_l2(self.action, self.previous_action).double()
        if self.pedal_columns:
            throttle, braking = (self.action[:, j].double() for j in self.pedal_columns)
            r = r - p.pedal_weight * throttle * braking
        excess = (z[:, self.velocity_columns[2]].abs() - p.yaw_rate_free).clamp_min(0)
        r = r - p.yaw_rate_weight * excess**2 - p.time_penalty
        centre = (1 - self.distance / p.success_radius).clamp(0, 1)
        r = r + self.hit.double() * (p.arrival_bonus + p.centre_bonus * centre)
        r = r - p.leave_penalty * self._left(provider).double()
        r = r.float()
        return r  # TaskEnv counts a non-finite reward and replaces it by 0

    def _left(self, provider: Provider) -> torch.Tensor:
        """Envs too far from the goal or, with `min_forward_speed`, rolling backwards. Shape: (num_envs,)."""
        p = self.params
        out = self.distance > p.max_distance
        if p.min_forward_speed is not None:
            out |= provider.z[:, self.velocity_columns[0]].to(self.device) < p.min_forward_speed
        return out

    def terminated(self, provider: Provider) -> torch.Tensor:
        """Arrival at the last waypoint, a non-finite state or pose, too far from the goal or backwards."""
        z = provider.z.to(self.device)
        pose = provider.derived[self.params.pose].to(self.device)
        bad = ~torch.isfinite(z).all(dim=1) | ~torch.isfinite(pose).all(dim=1)
        return self.arrived | bad | self._left(provider)

    def truncated(self) -> torch.Tensor:
        return self.step_count >= self.max_steps

    def metrics(self) -> dict[str, torch.Tensor]:
        """ "distance" to the goal (m), "arrived" (1.0 at arrival) and "waypoints" reached. Shapes: (num_envs,)."""
        return {
            "distance": self.distance.float(),
            "arrived": self.arrived.float(),
            "waypoints": self.reached.float(),
        }

    def observe(self, provider: Provider) -> torch.Tensor:
        """The 11-D observation (see the module docstring). Shape: (num_envs, n_obs), float32."""
        p = self.params
        z = provider.z.to(self.device, torch.float64)
        bx, by, d = self._goal_frame(provider)
        theta = torch.atan2(by, bx)
        velocity = z[:, self.velocity_columns]
        parts = [
            velocity[:, 0:1] / p.velocity_scale,
            velocity[:, 1:2] / p.velocity_scale,
            velocity[:, 2:3] / p.yaw_rate_scale,
            torch.stack([bx, by, d], dim=1) / p.distance_scale,
            torch.stack([torch.sin(theta), torch.cos(theta)], dim=1),
            (2 * (self.action.double() - self.action_low) / (self.action_high - self.action_low) - 1),
        ]
        return torch.cat(parts, dim=1).float()

    # ------------------------------------------------------------------------------------ transfer

    def trace(self, provider: Provider) -> dict[str, torch.Tensor]:
        """Distance, arrival, waypoints, the goal, the pose and the speed after each policy step."""
        out = dict(self.metrics())
        pose = provider.derived[self.params.pose].to(self.device, torch.float64)[:, self.pose_columns]
        out.update({"x": pose[:, 0], "y": pose[:, 1], "yaw": pose[:, 2], "speed": self._speed(provider),
                    "goal_x": self.goal[:, 0], "goal_y": self.goal[:, 1]})  # fmt: skip
        return out

    def summarize_episode(self, env: int, trace: dict[str, np.ndarray], status: str) -> dict[str, Any]:
        """Success, closest approach, final distance and speed, time to success, path efficiency, the path;
        the paper's and the stop rule's verdicts (`verdicts`)."""
        p = self.params
        arrived = bool(trace["arrived"][-1] > 0)
        steps = len(trace["distance"]) - 1
        path = np.stack([trace["x"], trace["y"]], axis=1)
        first = int(np.argmax(trace["arrived"] > 0)) if arrived else steps
        driven = float(np.linalg.norm(np.diff(path[: first + 1], axis=0), axis=1).sum())
        goals = np.stack([trace["goal_x"], trace["goal_y"]], axis=1)
        if p.course == "figure8":
            straight = float(
                np.linalg.norm(np.diff(np.concatenate([path[:1], _unique_rows(goals)]), axis=0), axis=1).sum()
            )
        else:
            straight = float(np.linalg.norm(goals[0] - path[0]))
        dt = self.dt * self.action_repeat
        return {
            "status": status,
            "steps": steps,
            "success": arrived,
            "waypoints": int(trace["waypoints"][-1]),
            "closest_approach": float(np.min(trace["distance"])),
            "final_distance": float(trace["distance"][-1]),
            "final_speed": float(trace["speed"][-1]),
            "time_to_success": first * dt if arrived else None,
            "path_efficiency": straight / driven if arrived and driven > 0 else None,
            **self.verdicts(trace),
            "path": path.tolist(),
            "goals": _unique_rows(goals).tolist(),
        }

    def verdicts(self, trace: dict[str, np.ndarray]) -> dict[str, Any]:
        """One episode judged by the paper's rule and by the stop rule, from its trace alone.

        A goal is entered at a policy step when the pose after it lies within `PAPER_SUCCESS_RADIUS` of the
        goal in effect during the step; it is entered slowly when the speed is also below the stop speed
        (the task's `stop_speed`, else `STOP_SPEED`). The course's goals are the ones the episode visited.

        Returns:
            "success_paper": every goal entered, in order (the last at any speed); "success_stop": the same
            with the last goal entered slowly; "time_to_success_paper": seconds to the first entry of the
            last goal (None without one); "waypoints_paper": goals entered in order; "closest_approach_per_goal":
            the closest approach (m) to each visited goal while it was the goal.
        """
        p = self.params
        distance, leg = _leg_distances(trace)
        goals = FIGURE8_WAYPOINTS if p.course == "figure8" else 1
        inside = distance < PAPER_SUCCESS_RADIUS
        inside[0] = False  # row 0 is the reset: a goal is judged after a step
        slow = np.asarray(trace["speed"]) < (p.stop_speed if p.stop_speed is not None else STOP_SPEED)
        visited = int(leg[-1]) + 1
        entered = [bool(inside[leg == j].any()) for j in range(visited)]
        in_order = next((j for j, hit in enumerate(entered) if not hit), visited)
        last = inside & (leg == goals - 1)
        first = int(np.argmax(last)) if last.any() else None
        return {
            "success_paper": in_order >= goals,
            "success_stop": in_order >= goals and bool((last & slow).any()),
            "time_to_success_paper": first * self.dt * self.action_repeat if first is not None else None,
            "waypoints_paper": in_order,
            "closest_approach_per_goal": [float(np.min(distance[leg == j])) for j in range(visited)],
        }

    def summarize_battery(self, battery: str, episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
        """Per regime: goals, successes by the task's rule, the paper's (`successes_paper`, within 0.75 m at
        any speed) and the stop rule (`successes_stop`), within 0.3 m, median closest approach, times to
        success (the task's and the paper's), efficiency, waypoints reached (the task's and the paper's);
        on a course also its extent (`course_x_m`, `course_y_m`: ±half-widths)."""
        out: dict[str, dict[str, float]] = {}
        for regime in dict.fromkeys(e["regime"] for e in episodes):
            rows = [e for e in episodes if e["regime"] == regime]
            times = [r["time_to_success"] for r in rows]
            out[regime] = {
                **_paper_columns(rows),
                "goals": len(rows),
                "successes": sum(r["success"] for r in rows),
                "within_0.3m": sum(r["success"] and r["final_distance"] < 0.3 for r in rows),
                "median_closest_approach": float(np.median([r["closest_approach"] for r in rows])),
                "median_final_distance": float(np.median([r["final_distance"] for r in rows])),
                "median_time_to_success": _median(times),
                "median_path_efficiency": _median([r["path_efficiency"] for r in rows]),
                "waypoints": float(np.mean([r["waypoints"] for r in rows])),
                "waypoints_paper": float(np.mean([r["waypoints_paper"] for r in rows])),
            }
            if self.params.course == "figure8":
                size = self.params.figure8_size
                out[regime].update({"course_x_m": size, "course_y_m": size / 2})
        return out

    @classmethod
    def figures(
        cls, battery: str, episodes: list[dict[str, Any]], summary: dict[str, dict[str, float]], out: Path
    ) -> list[Path]:
        """Every driven path from its start (goals as crosses; success solid, failure dotted)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 7))
        for e in episodes:
            path, goals = np.array(e["path"]), np.array(e["goals"])
            origin = path[0]
            color = "#2a7" if e["success"] else "#c33"
            ax.plot(path[:, 0] - origin[0], path[:, 1] - origin[1], "-" if e["success"] else ":", color=color,
                    linewidth=0.9, alpha=0.8)  # fmt: skip
            ax.plot(goals[:, 0] - origin[0], goals[:, 1] - origin[1], "x", color="k", markersize=5)
            if battery.startswith("figure8"):
                for k, g in enumerate(goals):
                    ax.annotate(str(k + 1), (g[0] - origin[0], g[1] - origin[1]), fontsize=8)
        ok = sum(e["success"] for e in episodes)
        ax.set_title(f"{battery}: {ok}/{len(episodes)} reached (paths from each start, goals ×)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x from the start (m)")
        ax.set_ylabel("y from the start (m)")
        fig.tight_layout()
        path_png = out / f"transfer_{battery}_paths.png"
        fig.savefig(path_png, dpi=100)
        plt.close(fig)
        return [path_png]


def _paper_columns(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Episodes counted by the paper's rule and the stop rule, and the paper's median time to success."""
    return {
        "successes_paper": sum(r["success_paper"] for r in rows),
        "successes_stop": sum(r["success_stop"] for r in rows),
        "median_time_to_success_paper": _median([r["time_to_success_paper"] for r in rows]),
    }


def _leg_distances(trace: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per trace row: the distance (m) to the goal in effect during the step that led to it, and that goal's
    index among the goals the episode visited. Shapes: (rows,).

    The task moves the goal on in the step that reaches a waypoint, so at such a row the trace's distance is
    to the next goal; the distance to the reached one is recomputed there from the pose.
    """
    goals = np.stack([trace["goal_x"], trace["goal_y"]], axis=1)
    changed = np.r_[False, np.any(np.diff(goals, axis=0) != 0, axis=1)]
    leg = np.r_[0, np.cumsum(changed)[:-1]]
    distance = np.array(trace["distance"], dtype=np.float64)
    before = goals[np.maximum(np.arange(len(goals)) - 1, 0)]
    distance[changed] = np.hypot(*(np.stack([trace["x"], trace["y"]], axis=1) - before)[changed].T)
    return distance, leg


def _unique_rows(rows: np.ndarray) -> np.ndarray:
    """Consecutive distinct rows of `rows` (the sequence of goals an episode visited). Shape: (k, 2)."""
    keep = np.ones(len(rows), dtype=bool)
    keep[1:] = np.any(np.diff(rows, axis=0) != 0, axis=1)
    return rows[keep]


def _median(values: list[float | None]) -> float:
    """Median of the values that are set; NaN when none is."""
    present = [v for v in values if v is not None]
    return float(np.median(present)) if present else math.nan
