"""The params of the `planar_goal_reach` task and the course they name: `PlanarGoalReachParams`
(defaults: the NRD paper's tracked-vehicle goal task), what they ask of a layout (`channel_problems`),
the observation's parts (`observation_parts`) and the figure-8 course of `course: figure8`
(`FIGURE8_WAYPOINTS`, `figure8_waypoints`); `plugins.tasks.planar_goal_reach` says what each param does.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from pydantic import ConfigDict, Field, field_validator

from abstractor.contracts.env import Layout
from abstractor.contracts.task import (
    TaskParams,
    derived_problems,
    missing_names,
    ordered_ranges,
    two_pedals,
    unknown_names,
)
from plugins.tasks.trajectory_tracking_params import POSE_OUTPUTS

FIGURE8_WAYPOINTS = 8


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
        return ordered_ranges("action_range", values, strict=True)

    @field_validator("pedals")
    @classmethod
    def _two_pedals(cls, values: list[str]) -> list[str]:
        return two_pedals(values)


def figure8_waypoints(size: float) -> torch.Tensor:
    """The figure-8 course in the start frame: A·(sin t, sin t·cos t), t = kπ/4, k = 1..8. Shape: (8, 2)."""
    t = torch.arange(1, FIGURE8_WAYPOINTS + 1, dtype=torch.float64) * math.pi / 4
    return torch.stack([size * torch.sin(t), size * torch.sin(t) * torch.cos(t)], dim=1)


def channel_problems(p: PlanarGoalReachParams, layout: Layout) -> list[tuple[str, str]]:
    """The pose entry, the speed and yaw-rate state channels, the action ranges and the pedals
    (`PlanarGoalReach.layout_problems`)."""
    problems = derived_problems("pose", p.pose, layout, POSE_OUTPUTS)
    for name in ("vx", "vy", "yaw_rate"):
        problems += unknown_names(name, [getattr(p, name)], layout.state, "state channel")
    problems += unknown_names("action_range", p.action_range, layout.action, "action channel")
    problems += missing_names("action_range", layout.action, p.action_range, "action channel")
    return problems + unknown_names("pedals", p.pedals, layout.action, "action channel")


def observation_parts(p: PlanarGoalReachParams, layout: Layout) -> list[tuple[str, int, str]]:
    """The five parts of the observation (`PlanarGoalReach.observation_layout`)."""
    m = len(layout.action)
    return [
        ("velocity", 3, f"vx, vy / {p.velocity_scale} m/s and yaw rate / {p.yaw_rate_scale} rad/s"),
        ("goal", 3, f"goal in the body frame (x, y) and its distance, / {p.distance_scale} m"),
        ("bearing", 2, "sin and cos of the goal's bearing in the body frame"),
        (
            "action",
            m,
            f"the last command ({', '.join(layout.action)}) mapped to [-1, 1] over its range",
        ),
    ]
