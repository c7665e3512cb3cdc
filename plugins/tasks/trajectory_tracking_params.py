"""The params of the `trajectory_tracking` task and the pure functions of them the task computes with:
`TrajectoryTrackingParams` (defaults: the NRD paper's HMMWV tracking task), what they ask of a layout
(`channel_problems`), the observation they give (`observation_size`, `observation_parts`), the
per-channel action map (`action_map`), the reward's terms (`pose_tracking_exp`, `normalized_mse`,
`throttle_brake_product`) and the planar frame helpers `POSE_OUTPUTS`, `wrap_to_pi` and `world_to_body`
that `planar_goal_reach` shares; `plugins.tasks.trajectory_tracking` says what each term means.
"""

from __future__ import annotations

import math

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
from abstractor.errors import UsageError

POSE_OUTPUTS = ("x", "y", "yaw")


def _positive(values: dict[str, float], what: str) -> dict[str, float]:
    bad = {k: v for k, v in values.items() if not v > 0}
    if bad:
        raise ValueError(f"{what} must be > 0, got {bad}")
    return values


class TrajectoryTrackingParams(TaskParams):
    """Params of `trajectory_tracking` (defaults: the NRD paper's HMMWV tracking task)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    pose: str = Field(
        default="pose", description="Derived entry with outputs x, y (m) and yaw (rad) to track."
    )
    tracked: list[str] = Field(
        default_factory=lambda: ["vx", "vy", "wz"],
        min_length=1,
        description="State channels whose normalized error enters the reward's velocity term.",
    )
    roll: str | None = Field(
        default="roll", description="Roll state channel (rad) for termination; None: none."
    )
    pitch: str | None = Field(
        default="pitch", description="Pitch state channel (rad) for termination; None: none."
    )
    history: int = Field(default=10, ge=1, description="Past states and past actions in the observation.")
    preview: int = Field(default=10, ge=0, description="Future reference poses in the observation.")
    preview_stride: int = Field(
        default=1, ge=1, description="Policy steps between consecutive preview poses."
    )
    action_repeat: int = Field(default=5, ge=1, description="Model steps one policy action is held for.")
    max_steps: int = Field(default=180, ge=1, description="Policy steps before an episode is truncated.")
    reference_s: float = Field(
        default=11.0,
        gt=0,
        description="Length of a reference after its warm-start history, in seconds; the stage that cuts "
        "the segments uses it, the task tracks the segments it is given.",
    )
    action_scale: dict[str, float] = Field(
        default_factory=lambda: {"steering": 1.0, "throttle": 0.7, "braking": 0.5},
        description="Per action channel: a = mean + scale·tanh(raw). Every action channel needs one.",
    )
    action_range: dict[str, list[float]] = Field(
        default_factory=lambda: {"steering": [-1.0, 1.0], "throttle": [0.0, 1.0], "braking": [0.0, 1.0]},
        description="Per action channel: [low, high] the action is clamped to; unlisted channels are unbounded.",
    )
    action_mean: dict[str, float] | None = Field(
        default=None,
        description="Per action channel: the centre of the action map; None (or an unlisted channel): the "
        "mean of the segments' recorded actions.",
    )
    rate_limits: dict[str, float] = Field(
        default_factory=lambda: {"steering": 0.10},
        description="Per action channel: largest change per policy step; unlisted channels are free.",
    )
    position_weight: float = Field(default=2.0, ge=0, description="w_p of the position term in the exp.")
    position_scale: float = Field(default=2.0, gt=0, description="s_p: position error scale in m.")
    yaw_weight: float = Field(default=1.6, ge=0, description="w_ψ of the yaw term in the exp.")
    yaw_scale: float = Field(default=0.35, gt=0, description="s_ψ: yaw error scale in rad.")
    velocity_weight: float = Field(
        default=0.2, ge=0, description="w_v of the tracked-channel term in the exp."
    )
    action_rate_weight: float = Field(default=0.2, ge=0, description="w_Δa of the ‖a_t − a_{t−1}‖² penalty.")
    pedal_weight: float = Field(default=0.05, ge=0, description="w_τβ of the pedal-overlap penalty τ·β.")
    pedals: list[str] = Field(
        default_factory=lambda: ["throttle", "braking"],
        description="The two action channels whose product is penalized (throttle, braking); [] for none.",
    )
    max_position_error: float = Field(
        default=20.0,
        gt=0,
        description="Terminate beyond this position error in m (authors' code: 20 m; paper: 1 m, "
        "PAPER_MAX_POSITION_ERROR, by which transfer also counts `completed_paper`).",
    )
    max_roll: float = Field(default=0.6, gt=0, description="Terminate when |roll| exceeds this, in rad.")
    max_pitch: float = Field(default=0.4, gt=0, description="Terminate when |pitch| exceeds this, in rad.")
    pose_error_scale: float = Field(default=10.0, gt=0, description="Body-frame position error scale in m.")
    preview_scale: float = Field(default=20.0, gt=0, description="Preview position scale in m.")
    min_std: float = Field(
        default=1e-3, gt=0, description="Floor of the segments' channel stds used for normalization."
    )
    seed: int = Field(default=0, description="Seed of the generator that draws the segments at resets.")
    evaluation: bool = Field(
        default=False,
        description="Env i always tracks segment i mod len(segments) (no random draws); see the module doc.",
    )

    @field_validator("action_scale")
    @classmethod
    def _positive_scales(cls, values: dict[str, float]) -> dict[str, float]:
        return _positive(values, "action scales")

    @field_validator("rate_limits")
    @classmethod
    def _positive_rates(cls, values: dict[str, float]) -> dict[str, float]:
        return _positive(values, "rate limits")

    @field_validator("action_range")
    @classmethod
    def _ordered_ranges(cls, values: dict[str, list[float]]) -> dict[str, list[float]]:
        return ordered_ranges("action_range", values, strict=False)

    @field_validator("pedals")
    @classmethod
    def _two_pedals(cls, values: list[str]) -> list[str]:
        return two_pedals(values)


def observation_size(p: TrajectoryTrackingParams, n_state: int, n_action: int) -> int:
    """Width of the observation: history·(n_state + n_action) + n_state + 3 + 3·preview + n_action."""
    return p.history * (n_state + n_action) + n_state + 3 + 3 * p.preview + n_action


def wrap_to_pi(angle: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [−π, π]. Shape: like `angle`."""
    return torch.atan2(torch.sin(angle), torch.cos(angle))


def world_to_body(dx: torch.Tensor, dy: torch.Tensor, yaw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotate a world-frame offset into the frame of heading `yaw`: R(−ψ)·(dx, dy). Shapes: broadcast."""
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    return cos * dx + sin * dy, -sin * dx + cos * dy


def pose_tracking_exp(
    position_error: torch.Tensor,
    yaw_error: torch.Tensor,
    velocity_error: torch.Tensor,
    p: TrajectoryTrackingParams,
) -> torch.Tensor:
    """exp(−[w_p (e_p/s_p)² + w_ψ (e_ψ/s_ψ)² + w_v·v]), in (0, 1].

    Args:
        position_error: e_p in m. Shape: (n,).
        yaw_error: e_ψ in rad. Shape: (n,).
        velocity_error: v = mean_j (Δv_j / σ_j)². Shape: (n,).
        p: The weights and scales.
    """
    exponent = (
        p.position_weight * (position_error / p.position_scale) ** 2
        + p.yaw_weight * (yaw_error / p.yaw_scale) ** 2
        + p.velocity_weight * velocity_error
    )
    return torch.exp(-exponent)


def normalized_mse(delta: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """mean_j (Δ_j / σ_j)². delta: (n, k), std: (k,). Shape: (n,)."""
    return ((delta / std) ** 2).mean(dim=1)


def throttle_brake_product(throttle: torch.Tensor, braking: torch.Tensor) -> torch.Tensor:
    """τ·β, positive when both pedals are pressed. Shapes: (n,) → (n,)."""
    return throttle * braking


def channel_problems(p: TrajectoryTrackingParams, layout: Layout) -> list[tuple[str, str]]:
    """The pose entry, the tracked/roll/pitch state channels and every per-action-channel param
    (`TrajectoryTracking.layout_problems`)."""
    state, action = layout.state, layout.action
    problems = derived_problems("pose", p.pose, layout, POSE_OUTPUTS)
    problems += unknown_names("tracked", p.tracked, state, "state channel")
    for name in ("roll", "pitch"):
        value = getattr(p, name)
        problems += unknown_names(name, [value] if value is not None else [], state, "state channel")
    for name in ("action_scale", "action_range", "rate_limits", "action_mean", "pedals"):
        problems += unknown_names(name, getattr(p, name) or [], action, "action channel")
    return problems + missing_names("action_scale", action, p.action_scale, "action channel")


def observation_parts(p: TrajectoryTrackingParams, layout: Layout) -> list[tuple[str, int, str]]:
    """The six parts of the observation (`TrajectoryTracking.observation_layout`)."""
    n, m = len(layout.state), len(layout.action)
    return [
        ("state_history", p.history * n, f"the last {p.history} policy steps' states, oldest first, "
         f"channels {', '.join(layout.state)}; (z - state mean) / state std"),
        ("action_history", p.history * m, f"the last {p.history} applied commands, oldest first, channels "
         f"{', '.join(layout.action)}; (a - action mean) / action scale"),
        ("state_error", n, "reference state minus state, / state std"),
        ("pose_error", 3, f"body-frame position error (x, y) / {p.pose_error_scale} m, yaw error / pi"),
        ("preview", 3 * p.preview, f"the next {p.preview} reference poses (every {p.preview_stride} policy "
         f"steps) in the body frame, (x, y) / {p.preview_scale} m, yaw / pi"),
        ("action", m, "the last command, (a - action mean) / action scale"),
    ]  # fmt: skip


def action_map(
    p: TrajectoryTrackingParams, layout: Layout, recorded_mean: torch.Tensor, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The per-channel rows of the action map a = clamp(mean + scale·tanh(raw), range), rate-limited.

    Args:
        p: The params.
        layout: The channel names; every action channel needs an `action_scale`.
        recorded_mean: The mean of the segments' recorded actions, the mean of the channels
            `action_mean` does not list. Shape: (n_action,).
        device: Where the rows live.

    Returns:
        The mean, scale, low, high and rate limit of each action channel (±inf: unbounded). Shapes:
        (n_action,), float32.

    Raises:
        UsageError: a per-channel param names an unknown action channel, or `action_scale` misses one.
    """
    for field, names in (("action_range", p.action_range), ("rate_limits", p.rate_limits),
                         ("action_mean", p.action_mean or {}), ("action_scale", p.action_scale)):  # fmt: skip
        unknown = [name for name in names if name not in layout.action]
        if unknown:
            raise UsageError(f"trajectory_tracking {field} names unknown action channels {unknown} "
                             f"(known: {', '.join(layout.action)})")  # fmt: skip
    missing = [name for name in layout.action if name not in p.action_scale]
    if missing:
        raise UsageError(f"trajectory_tracking action_scale needs every action channel; missing {missing}")
    inf = math.inf
    mean = recorded_mean.tolist()
    given = p.action_mean or {}

    def row(values: list[float]) -> torch.Tensor:
        return torch.tensor(values, dtype=torch.float32, device=device)

    return (
        row([given.get(name, mean[j]) for j, name in enumerate(layout.action)]),
        row([p.action_scale[name] for name in layout.action]),
        row([p.action_range.get(name, [-inf, inf])[0] for name in layout.action]),
        row([p.action_range.get(name, [-inf, inf])[1] for name in layout.action]),
        row([p.rate_limits.get(name, inf) for name in layout.action]),
    )
