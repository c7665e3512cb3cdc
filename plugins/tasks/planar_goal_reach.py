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

Transfer verdicts. Beside its own `success`, every episode is judged by the paper's rule and by a
stop rule, as `plugins.tasks.planar_goal_reach_report` says.

Resets. Each reset draws a uniformly random segment among the slow ones and a goal from a
`torch.Generator` seeded by `seed`. With `evaluation: true` env i takes slow segment i mod n and the
i-th goal of a list drawn once from `seed`, so a battery is the same for every policy.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.env import Layout, Provider, Segment, WarmStart, check_segments
from abstractor.contracts.kit import SegmentBank, action_rate_l2
from abstractor.contracts.task import Battery, Task, finite_or_none
from abstractor.errors import UsageError
from plugins.tasks.planar_goal_reach_params import (
    FIGURE8_WAYPOINTS,
    PlanarGoalReachParams,
    channel_problems,
    figure8_waypoints,
    observation_parts,
)
from plugins.tasks.planar_goal_reach_report import (
    battery_summary,
    episode_summary,
    episode_verdicts,
    paths_figure,
    transfer_batteries,
)
from plugins.tasks.trajectory_tracking_params import POSE_OUTPUTS, world_to_body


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
        """`goals`, `figure8` and `figure8_paper` (see `transfer_batteries`)."""
        return transfer_batteries(self.params.max_steps)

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
        assert isinstance(params, PlanarGoalReachParams)
        return channel_problems(params, layout)

    def observation_layout(self) -> list[tuple[str, int, str]]:
        """The five parts of the observation (see the module docstring)."""
        return observation_parts(self.params, self.layout)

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
        """Success, distances, time to success, path efficiency, the path, verdicts (`episode_summary`)."""
        return episode_summary(self.params, self.dt, self.action_repeat, trace, status)

    def verdicts(self, trace: dict[str, np.ndarray]) -> dict[str, Any]:
        """The episode judged by the paper's rule and by the stop rule (`episode_verdicts`)."""
        return episode_verdicts(self.params, self.dt, self.action_repeat, trace)

    def summarize_battery(self, battery: str, episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
        """Per regime: goals, successes by the task's, the paper's and the stop rule (`battery_summary`)."""
        return battery_summary(self.params, episodes)

    @classmethod
    def figures(
        cls, battery: str, episodes: list[dict[str, Any]], summary: dict[str, dict[str, float]], out: Path
    ) -> list[Path]:
        """Every driven path from its start (goals as crosses; success solid, failure dotted)."""
        return paths_figure(battery, episodes, out)
