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

Transfer. Each episode is judged by this task's rules and by the paper's (the 1 m radius), as
`plugins.tasks.trajectory_tracking_report` says.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.env import Layout, Provider, Segment, WarmStart, check_segments
from abstractor.contracts.kit import action_rate_l2
from abstractor.contracts.task import Task, finite_or_none
from abstractor.errors import UsageError
from plugins.tasks.trajectory_tracking_params import (
    POSE_OUTPUTS,
    TrajectoryTrackingParams,
    action_map,
    channel_problems,
    normalized_mse,
    observation_parts,
    observation_size,
    pose_tracking_exp,
    throttle_brake_product,
    world_to_body,
    wrap_to_pi,
)
from plugins.tasks.trajectory_tracking_report import battery_summary, episode_summary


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
        self.action_mean, self.action_scale, self.action_low, self.action_high, self.rate_limit = action_map(
            p, layout, self.recorded_action_mean, self.device
        )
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
        assert isinstance(params, TrajectoryTrackingParams)
        return channel_problems(params, layout)

    def observation_layout(self) -> list[tuple[str, int, str]]:
        """The six parts of the observation (see the module docstring)."""
        return observation_parts(self.params, self.layout)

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
        """The episode's errors by this task's rule and the paper's, its path (see `episode_summary`)."""
        segment = self.segments[env % len(self.segments)]
        return episode_summary(self.params, segment, self.pose_columns, self.action_repeat, trace, status)

    def summarize_battery(self, battery: str, episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
        """Per regime: completion by this task's rule and the paper's, errors (see `battery_summary`)."""
        return battery_summary(self.params, episodes)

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
