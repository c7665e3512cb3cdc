"""The `trajectory_tracking` task: follow a recorded planar reference (the NRD paper's HMMWV task).

Each env tracks one reference `Segment`: it warm-starts from the segment's recorded history and then
follows the segment's pose (x, y, yaw of a derived entry) and state, one reference sample every
`action_repeat` model steps. Everything is looked up on named channels, so any planar robot with a
pose-like derived entry can use it.

Time. A segment has `h = segment.history` warm-start samples; sample h − 1 is the state the env
starts in. After t policy steps the reference is sample r_t = h − 1 + t·action_repeat, so a segment
of `length` samples after its history gives ⌊length / action_repeat⌋ policy steps before the
reference is exhausted (truncation). The provider's pose is warm-started at the segment's pose at
sample h − 1, so the reference and the tracked pose share the segment's frame.

Action. a = clamp(mean + scale·tanh(raw), range); rate-limited channels then move at most
`rate_limits[name]` per policy step from the previous action, and the range is applied again.

Reward (r ≤ 1, equal to 1 − penalties on a perfect track)::

    r = exp(−[w_p (e_p / s_p)² + w_ψ (e_ψ / s_ψ)² + w_v · mean_j (Δv_j / σ_j)²])
        − w_Δa ‖a_t − a_{t−1}‖² − w_τβ · τ·β

with e_p the position error (m), e_ψ the wrapped yaw error (rad), Δv_j the reference-minus-current
value of each tracked channel and σ_j its std over the segments, τ·β the product of the two pedal
channels (throttle · braking).

Observation (float32, in this order)::

    [ last `history` states, (z − μ_z) / σ_z              history × n_state
      last `history` applied actions, (a − mean) / scale  history × n_action
      state error to the reference, (z_ref − z) / σ_z     n_state
      body-frame pose error (e_x, e_y) / 10 m, e_ψ / π    3
      `preview` future reference poses in the body frame  preview × 3   ((x, y) / 20 m, ψ / π)
      last action, (a − mean) / scale ]                   n_action

The state and action histories are sampled at the policy rate (one entry per policy step, the
newest last); at a reset they are filled from the segment at the same rate, going back from sample
h − 1 (samples before the segment's start repeat its first sample). HMMWV (15 states, 3 actions,
history 10, preview 10): 150 + 30 + 15 + 3 + 30 + 3 = 231.

Resets. At construction env i is assigned the (i mod R)-th regime present in the segments (in the
layout's regime order), so the regimes stay balanced; each reset draws a uniformly random segment of
that regime with a `torch.Generator` seeded from `seed`. With `evaluation: true` env i always takes
segment i mod len(segments) instead: the transfer stage creates one env per reference and reads the
metrics of each env's first episode (its first done step); an auto-reset simply restarts the same
reference, which a caller that stops at the first done never sees.

Transfer. Each episode is judged by this task's rules and by the paper's: "completed" counts the
episodes that ran to the end under this task's `max_position_error` (default 20 m, the authors' code;
the battery's "termination_radius_m"), "completed_paper" those that also never came farther than
`PAPER_MAX_POSITION_ERROR` (1 m, the paper's text) from the reference, i.e. that the paper's rule
would not have terminated. "max_position_error" is each episode's largest position error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator

from abstractor import registry as reg
from abstractor.contracts.env import Layout, Provider, Segment, WarmStart, check_segments
from abstractor.contracts.kit import action_rate_l2
from abstractor.contracts.task import (
    Task,
    TaskParams,
    derived_problems,
    finite_or_none,
    missing_names,
    unknown_names,
)
from abstractor.errors import UsageError

POSE_OUTPUTS = ("x", "y", "yaw")

PAPER_MAX_POSITION_ERROR = 1.0
"""The paper's termination radius in m (Sec. "RL Tracking and Terrain-Conditioned Policy Transfer":
"episodes terminate when the position error exceeds 1 m or the roll/pitch bounds are exceeded"; the
authors' code, and this task's default `max_position_error`, use 20 m). Transfer reports
`completed_paper` by it beside `completed` by the task's own radius."""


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
        for name, bounds in values.items():
            if len(bounds) != 2 or bounds[0] > bounds[1]:
                raise ValueError(f"action_range '{name}' must be [low, high] with low <= high, got {bounds}")
        return values

    @field_validator("pedals")
    @classmethod
    def _two_pedals(cls, values: list[str]) -> list[str]:
        if len(values) not in (0, 2):
            raise ValueError(f"pedals names two action channels (throttle, braking) or none, got {values}")
        return values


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


def _stack(values: Sequence[torch.Tensor], length: int) -> torch.Tensor:
    """Stack per-segment arrays (T_i, k) to (S, length, k) in float64, padding with each last row."""
    rows = [torch.cat([v, v[-1:].expand(length - len(v), -1)]) if len(v) < length else v for v in values]
    return torch.stack(rows).double()


@reg.tasks.register("trajectory_tracking", params=TrajectoryTrackingParams)
class TrajectoryTracking(Task):
    """Track a recorded planar reference (pose + state) warm-started from its history (HMMWV task).

    See the module docstring for the time base, action map, reward, observation and resets.

    Args:
        params: `TrajectoryTrackingParams`.
        layout: Channel names; needs the `pose` derived entry (x, y, yaw), the tracked, roll and pitch
            state channels and every action channel in `action_scale`.
        segments: References; they share one `history`, each has ≥ `action_repeat` samples after it
            and the derived entries of the layout.
        num_envs: Batch size.
        dt: Seconds per model step.
        device: Where the buffers live.

    Attributes:
        segment: Segment index each env tracks. Shape: (num_envs,).
        step_count: Policy steps since each env's reset. Shape: (num_envs,).
        action: The last processed action. Shape: (num_envs, n_action).

    Raises:
        UsageError: no segments, a channel or regime the layout lacks, inconsistent segments.
    """

    params: TrajectoryTrackingParams
    raw_squash = "tanh"  # process_action squashes with tanh

    def __init__(
        self,
        params: TrajectoryTrackingParams,
        layout: Layout,
        segments: Sequence[Segment],
        num_envs: int,
        dt: float,
        device: torch.device,
    ) -> None:
        super().__init__(params, layout, segments, num_envs, dt, device)
        p = params
        self.n_actions = len(layout.action)
        self.n_obs = observation_size(p, len(layout.state), len(layout.action))
        self.action_repeat, self.max_steps = p.action_repeat, p.max_steps
        self._columns(layout)
        self._load_segments(segments)
        self._action_map(layout)
        self._assign_regimes()
        n, m, h = len(layout.state), len(layout.action), p.history
        dev = self.device
        self.segment = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self.step_count = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self.state_history = torch.zeros(num_envs, h, n, device=dev)
        self.action_history = torch.zeros(num_envs, h, m, device=dev)
        self.action = torch.zeros(num_envs, m, device=dev)
        self.previous_action = torch.zeros(num_envs, m, device=dev)
        # Errors of the last policy step (after_step), for reward, terminated and metrics.
        self.position_error = torch.zeros(num_envs, dtype=torch.float64, device=dev)
        self.yaw_error = torch.zeros(num_envs, dtype=torch.float64, device=dev)
        self.velocity_error = torch.zeros(num_envs, dtype=torch.float64, device=dev)
        self.generator = torch.Generator().manual_seed(p.seed)

    # ----------------------------------------------------------------------------------------- setup

    def _columns(self, layout: Layout) -> None:
        p = self.params
        self.pose_columns = [layout.d(p.pose, name) for name in POSE_OUTPUTS]
        self.tracked_columns = torch.tensor([layout.s(name) for name in p.tracked], device=self.device)
        self.roll_column = None if p.roll is None else layout.s(p.roll)
        self.pitch_column = None if p.pitch is None else layout.s(p.pitch)
        self.pedal_columns = [layout.a(name) for name in p.pedals]

    def _load_segments(self, segments: Sequence[Segment]) -> None:
        p, layout = self.params, self.layout
        self.h = check_segments(segments, layout, "trajectory_tracking")
        for k, s in enumerate(segments):
            if s.length < p.action_repeat:
                raise UsageError(
                    f"segment {k} ({s.source}) has {s.length} samples after its history, fewer than one "
                    f"policy step of {p.action_repeat}; lengthen the references (reference_s)"
                )
        dev = self.device
        total = max(s.z.shape[0] for s in segments)
        self.ref_z = _stack([s.z for s in segments], total).to(dev)  # (S, T, n)
        self.ref_a = _stack([s.a for s in segments], total).to(dev)  # (S, T, m)
        self.ref_derived = {
            name: _stack([s.derived[name] for s in segments], total).to(dev) for name in layout.derived
        }
        self.ref_pose = self.ref_derived[p.pose][..., self.pose_columns]  # (S, T, 3)
        self.last_sample = torch.tensor([s.z.shape[0] - 1 for s in segments], device=dev)
        self.reference_steps = torch.tensor([s.length // p.action_repeat for s in segments], device=dev)
        self.segment_regime = torch.tensor([layout.regimes.index(s.regime) for s in segments], device=dev)
        self.segment_seed = torch.tensor([s.seed for s in segments], dtype=torch.long, device=dev)
        commands = [s.commands for s in segments]
        self.commands = [c for c in commands if c is not None] if all(c is not None for c in commands) else []
        z = torch.cat([s.z for s in segments]).double()
        self.state_mean = z.mean(dim=0).float().to(dev)
        self.state_std = z.std(dim=0).clamp_min(p.min_std).float().to(dev)
        self.tracked_std = self.state_std.double()[self.tracked_columns]
        self.recorded_action_mean = torch.cat([s.a for s in segments]).double().mean(dim=0)

    def _action_map(self, layout: Layout) -> None:
        p = self.params
        for field, names in (("action_range", p.action_range), ("rate_limits", p.rate_limits),
                             ("action_mean", p.action_mean or {}), ("action_scale", p.action_scale)):  # fmt: skip
            unknown = [name for name in names if name not in layout.action]
            if unknown:
                raise UsageError(f"trajectory_tracking {field} names unknown action channels {unknown} "
                                 f"(known: {', '.join(layout.action)})")  # fmt: skip
        missing = [name for name in layout.action if name not in p.action_scale]
        if missing:
            raise UsageError(
                f"trajectory_tracking action_scale needs every action channel; missing {missing}"
            )
        inf = math.inf
        mean = self.recorded_action_mean.tolist()
        given = p.action_mean or {}

        def row(values: list[float]) -> torch.Tensor:
            return torch.tensor(values, dtype=torch.float32, device=self.device)

        self.action_mean = row([given.get(name, mean[j]) for j, name in enumerate(layout.action)])
        self.action_scale = row([p.action_scale[name] for name in layout.action])
        self.action_low = row([p.action_range.get(name, [-inf, inf])[0] for name in layout.action])
        self.action_high = row([p.action_range.get(name, [-inf, inf])[1] for name in layout.action])
        self.rate_limit = row([p.rate_limits.get(name, inf) for name in layout.action])

    def _assign_regimes(self) -> None:
        present = sorted(set(self.segment_regime.tolist()))
        members = [(self.segment_regime == r).nonzero().flatten().cpu() for r in present]
        self.regime_count = torch.tensor([len(m) for m in members])
        self.regime_table = torch.zeros(len(present), int(self.regime_count.max()), dtype=torch.long)
        for slot, m in enumerate(members):
            self.regime_table[slot, : len(m)] = m
        self.env_slot = torch.arange(self.num_envs) % len(present)
        #: Regime index (into layout.regimes) of each env's references. Shape: (num_envs,).
        self.env_regime = torch.tensor(present)[self.env_slot].to(self.device)

    # ------------------------------------------------------------------------------------ contract

    def reset(self, env_ids: torch.Tensor, provider: Provider) -> WarmStart:
        """Draw a segment per env in `env_ids` (shape (n,)) and restart its buffers from the history.

        Returns:
            The segment's warm start: its first `history` samples, the derived outputs at sample
            history − 1, its regime, scene seed and (when every segment has them) its commands.
        """
        ids = env_ids.to(self.device, torch.long)
        if self.params.evaluation:
            seg = ids % len(self.segments)
        else:
            slot = self.env_slot[ids.cpu()]
            count = self.regime_count[slot]
            pick = (torch.rand(len(ids), generator=self.generator) * count).long().clamp_max(count - 1)
            seg = self.regime_table[slot, pick].to(self.device)
        self.segment[ids] = seg
        self.step_count[ids] = 0
        h, stride = self.h, self.action_repeat
        samples = (
            h - 1 - stride * torch.arange(self.params.history - 1, -1, -1, device=self.device)
        ).clamp_min(0)
        self.state_history[ids] = self.ref_z[seg[:, None], samples].float()
        self.action_history[ids] = self.ref_a[seg[:, None], (samples - 1).clamp_min(0)].float()
        applied = self.ref_a[seg, max(h - 2, 0)].float()  # the action that led into sample h − 1
        self.action[ids] = applied
        self.previous_action[ids] = applied
        self.position_error[ids] = 0.0
        self.yaw_error[ids] = 0.0
        self.velocity_error[ids] = 0.0
        return WarmStart(
            z=self.ref_z[seg, :h],
            a=self.ref_a[seg, :h],
            regime=self.segment_regime[seg],
            derived={name: values[seg, h - 1] for name, values in self.ref_derived.items()},
            seed=self.segment_seed[seg],
            commands=[self.commands[k] for k in seg.tolist()] if self.commands else [],
        )

    @classmethod
    def layout_problems(cls, params: BaseModel, layout: Layout) -> list[tuple[str, str]]:
        """The pose entry, the tracked/roll/pitch state channels and every per-action-channel param."""
        p = params
        assert isinstance(p, TrajectoryTrackingParams)
        state, action = layout.state, layout.action
        problems = derived_problems("pose", p.pose, layout, POSE_OUTPUTS)
        problems += unknown_names("tracked", p.tracked, state, "state channel")
        for name in ("roll", "pitch"):
            value = getattr(p, name)
            problems += unknown_names(name, [value] if value is not None else [], state, "state channel")
        for name in ("action_scale", "action_range", "rate_limits", "action_mean", "pedals"):
            problems += unknown_names(name, getattr(p, name) or [], action, "action channel")
        return problems + missing_names("action_scale", action, p.action_scale, "action channel")

    def observation_layout(self) -> list[tuple[str, int, str]]:
        """The six parts of the observation (see the module docstring)."""
        p, n, m = self.params, len(self.layout.state), len(self.layout.action)
        return [
            ("state_history", p.history * n, f"the last {p.history} policy steps' states, oldest first, "
             f"channels {', '.join(self.layout.state)}; (z - state mean) / state std"),
            ("action_history", p.history * m, f"the last {p.history} applied commands, oldest first, channels "
             f"{', '.join(self.layout.action)}; (a - action mean) / action scale"),
            ("state_error", n, "reference state minus state, / state std"),
            ("pose_error", 3, f"body-frame position error (x, y) / {p.pose_error_scale} m, yaw error / pi"),
            ("preview", 3 * p.preview, f"the next {p.preview} reference poses (every {p.preview_stride} policy "
             f"steps) in the body frame, (x, y) / {p.preview_scale} m, yaw / pi"),
            ("action", m, "the last command, (a - action mean) / action scale"),
        ]  # fmt: skip

    def action_processing(self) -> dict[str, Any]:
        """Absolute commands around the action mean, clamped to the range and rate-limited."""
        return {
            "squash": "tanh",
            "mode": "absolute",
            "columns": list(range(len(self.layout.action))),
            "mean": finite_or_none(self.action_mean),
            "scale": finite_or_none(self.action_scale),
            "low": finite_or_none(self.action_low),
            "high": finite_or_none(self.action_high),
            "rate_limit": finite_or_none(self.rate_limit),
        }

    def process_action(self, raw: torch.Tensor) -> torch.Tensor:
        """a = clamp(mean + scale·tanh(raw), range), rate-limited. Shapes: (num_envs, n_actions) → same."""
        a = self.action_mean + self.action_scale * torch.tanh(raw.to(self.action.dtype))
        a = torch.clamp(a, self.action_low, self.action_high)
        a = torch.clamp(a, self.action - self.rate_limit, self.action + self.rate_limit)
        a = torch.clamp(a, self.action_low, self.action_high)
        self.previous_action.copy_(self.action)
        self.action.copy_(a)
        return a

    def after_step(self, provider: Provider) -> None:
        """Advance the reference by one policy step, push the state and action, cache the errors."""
        self.step_count += 1
        self.state_history[:, :-1] = self.state_history[:, 1:].clone()
        self.state_history[:, -1] = provider.z.to(self.device, self.state_history.dtype)
        self.action_history[:, :-1] = self.action_history[:, 1:].clone()
        self.action_history[:, -1] = self.action
        _, _, yaw_error, distance, state_error = self._errors(provider)
        self.position_error.copy_(distance)
        self.yaw_error.copy_(yaw_error)
        self.velocity_error.copy_(normalized_mse(state_error[:, self.tracked_columns], self.tracked_std))

    def reward(self, provider: Provider) -> torch.Tensor:
        """Tracking exp minus the action-rate and pedal-overlap penalties. Shape: (num_envs,), ≤ 1."""
        p = self.params
        r = pose_tracking_exp(self.position_error, self.yaw_error, self.velocity_error, p).float()
        r = r - p.action_rate_weight * action_rate_l2(self.action, self.previous_action)
        if self.pedal_columns:
            throttle, braking = (self.action[:, j] for j in self.pedal_columns)
            r = r - p.pedal_weight * throttle_brake_product(throttle, braking)
        return r  # TaskEnv counts a non-finite reward and replaces it by 0

    def terminated(self, provider: Provider) -> torch.Tensor:
        """Position error too large, |roll| or |pitch| too large, or a non-finite state or pose."""
        p = self.params
        z = provider.z.to(self.device)
        pose = provider.derived[p.pose].to(self.device)
        done = ~torch.isfinite(z).all(dim=1) | ~torch.isfinite(pose).all(dim=1)
        done |= self.position_error > p.max_position_error
        if self.roll_column is not None:
            done |= z[:, self.roll_column].abs() > p.max_roll
        if self.pitch_column is not None:
            done |= z[:, self.pitch_column].abs() > p.max_pitch
        return done

    def truncated(self) -> torch.Tensor:
        """The reference is exhausted or `max_steps` policy steps have passed. Shape: (num_envs,)."""
        return self._reference_done() | (self.step_count >= self.max_steps)

    def metrics(self) -> dict[str, torch.Tensor]:
        """Per-env quantities after the last policy step (read them before the env's auto-reset).

        Returns:
            "position_error" (m), "yaw_error" (|e_ψ|, rad) and "reference_done" (1.0 where the
            reference is exhausted, else 0.0). Shapes: (num_envs,), float32.
        """
        return {
            "position_error": self.position_error.float(),
            "yaw_error": self.yaw_error.abs().float(),
            "reference_done": self._reference_done().float(),
        }

    def observe(self, provider: Provider) -> torch.Tensor:
        """The observation (see the module docstring). Shape: (num_envs, n_obs), float32."""
        p = self.params
        ex, ey, yaw_error, _, state_error = self._errors(provider)
        pose = provider.derived[p.pose].to(self.device, torch.float64)[:, self.pose_columns]
        parts = [
            ((self.state_history - self.state_mean) / self.state_std).flatten(1),
            ((self.action_history - self.action_mean) / self.action_scale).flatten(1),
            state_error.float() / self.state_std,
            torch.stack(
                [ex / p.pose_error_scale, ey / p.pose_error_scale, yaw_error / math.pi], dim=1
            ).float(),
            self._preview(pose).flatten(1),
            (self.action - self.action_mean) / self.action_scale,
        ]
        return torch.cat(parts, dim=1)

    # ------------------------------------------------------------------------------------ transfer

    def summarize_episode(self, env: int, trace: dict[str, np.ndarray], status: str) -> dict[str, Any]:
        """The episode's errors by this task's rule and by the paper's; the driven path and the reference.

        Row 0 of the trace (the reset) carries no error; the path is the pose before each policy step.

        Returns:
            "status", "steps" (policy steps), "xy_rmse", "mean_error", "final_error" (m) and "yaw_rmse"
            (rad) of the per-step errors; "max_position_error" (the largest position error to the
            reference over the episode, m; NaN without a step); "completed_paper" (the episode
            completed and its position error never exceeded `PAPER_MAX_POSITION_ERROR`, so the paper's
            1 m termination would not have ended it either; roll and pitch are this task's own rule);
            "path" and "reference" ((x, y) lists).
        """
        p = self.params
        errors, yaw = trace["position_error"][1:], trace["yaw_error"][1:]
        e = errors if len(errors) else np.array([math.nan])
        y = yaw if len(yaw) else np.array([math.nan])
        largest = float(e.max())
        x_key, y_key = f"{p.pose}.x", f"{p.pose}.y"
        path = np.stack([trace[x_key][:-1], trace[y_key][:-1]], axis=1) if len(errors) else np.zeros((0, 2))
        segment = self.segments[env % len(self.segments)]
        columns = self.pose_columns[:2]
        reference = segment.derived[p.pose][segment.history - 1 :: self.action_repeat][:, columns]
        return {
            "status": status, "steps": len(errors), "xy_rmse": float(np.sqrt(np.mean(e**2))),
            "mean_error": float(e.mean()), "final_error": float(e[-1]),
            "yaw_rmse": float(np.sqrt(np.mean(y**2))), "max_position_error": largest,
            "completed_paper": status == "completed" and largest <= PAPER_MAX_POSITION_ERROR,
            "path": path.tolist(), "reference": reference.tolist(),
        }  # fmt: skip

    def summarize_battery(self, battery: str, episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
        """Per regime: completion by this task's rule and by the paper's, and the error statistics.

        Columns: "references"; "completed" (episodes that ran to the end under this task's rules, i.e.
        never beyond "termination_radius_m", this task's `max_position_error`, nor its roll/pitch
        bounds); "completed_paper" (those that also stayed within the paper's 1 m,
        `PAPER_MAX_POSITION_ERROR`); "termination_radius_m"; "median_xy_rmse", "mean_xy_rmse",
        "iqr_low", "iqr_high" (quartiles of the XY RMSE), "median_yaw_rmse", "median_final_error".
        """
        out: dict[str, dict[str, float]] = {}
        for regime in dict.fromkeys(e["regime"] for e in episodes):
            rows = [e for e in episodes if e["regime"] == regime]
            rmse = np.array([r["xy_rmse"] for r in rows])
            q1, median, q3 = np.percentile(rmse, [25, 50, 75])
            out[regime] = {
                "references": len(rows),
                "completed": sum(r["status"] == "completed" for r in rows),
                "completed_paper": sum(bool(r["completed_paper"]) for r in rows),
                "termination_radius_m": self.params.max_position_error,
                "median_xy_rmse": float(median),
                "mean_xy_rmse": float(rmse.mean()),
                "iqr_low": float(q1),
                "iqr_high": float(q3),
                "median_yaw_rmse": float(np.median([r["yaw_rmse"] for r in rows])),
                "median_final_error": float(np.median([r["final_error"] for r in rows])),
            }
        return out

    @classmethod
    def figures(
        cls, battery: str, episodes: list[dict[str, Any]], summary: dict[str, dict[str, float]], out: Path
    ) -> list[Path]:
        """Reference vs driven XY paths per regime and the median XY RMSE bars (with `transfer.csv`)."""
        from plugins.tasks.tracking_figures import transfer_figures

        return transfer_figures({"references": episodes, "summary": summary}, out)

    # ------------------------------------------------------------------------------------- helpers

    def _reference_done(self) -> torch.Tensor:
        return self.step_count >= self.reference_steps[self.segment]

    def _reference_sample(self, steps_ahead: torch.Tensor) -> torch.Tensor:
        """Segment sample of the reference `steps_ahead` policy steps from now. (num_envs, k) → same."""
        sample = self.h - 1 + (self.step_count[:, None] + steps_ahead) * self.action_repeat
        return torch.minimum(sample, self.last_sample[self.segment][:, None])

    def _errors(
        self, provider: Provider
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reference minus current, at the current reference sample, in float64.

        Returns:
            Body-frame position error e_x, e_y (m), wrapped yaw error (rad), position error (m), each
            of shape (num_envs,), and the state error z_ref − z, shape (num_envs, n_state).
        """
        sample = self._reference_sample(torch.zeros(1, dtype=torch.long, device=self.device))[:, 0]
        ref_pose = self.ref_pose[self.segment, sample]  # (N, 3)
        pose = provider.derived[self.params.pose].to(self.device, torch.float64)[:, self.pose_columns]
        dx, dy = ref_pose[:, 0] - pose[:, 0], ref_pose[:, 1] - pose[:, 1]
        ex, ey = world_to_body(dx, dy, pose[:, 2])
        yaw_error = wrap_to_pi(ref_pose[:, 2] - pose[:, 2])
        state_error = self.ref_z[self.segment, sample] - provider.z.to(self.device, torch.float64)
        return ex, ey, yaw_error, torch.hypot(dx, dy), state_error

    def _preview(self, pose: torch.Tensor) -> torch.Tensor:
        """The next `preview` reference poses relative to `pose` (N, 3), scaled. Shape: (N, preview, 3)."""
        p = self.params
        ahead = p.preview_stride * torch.arange(1, p.preview + 1, device=self.device)
        ref = self.ref_pose[self.segment[:, None], self._reference_sample(ahead[None, :])]  # (N, P, 3)
        dx, dy = ref[..., 0] - pose[:, None, 0], ref[..., 1] - pose[:, None, 1]
        bx, by = world_to_body(dx, dy, pose[:, None, 2])
        dyaw = wrap_to_pi(ref[..., 2] - pose[:, None, 2])
        return torch.stack([bx / p.preview_scale, by / p.preview_scale, dyaw / math.pi], dim=-1).float()
