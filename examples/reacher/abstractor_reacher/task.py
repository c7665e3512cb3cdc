"""Task `reacher_reach`: bring the reacher's fingertip to a goal point and hold it there, by torque.

Action. The policy's raw outputs (one per joint) become motor controls u = `max_ctrl`·tanh(raw)
(gymnasium's action, torque = 200 N·m × u), held for `action_repeat` model steps. `max_ctrl`
matches the excitation's largest doublet, so the policy stays within the torques the NRD saw.

Observation (float32, 4·n + 6 = 14-D for n = 2 joints, in this order)::

    [ cos q, sin q                     2n    q: the state channels `q`
      q̇ / velocity_scale               n     the state channels `qd`
      goal / position_scale            2
      tip / position_scale             2     tip: the derived entry `fk` (x, y)
      (goal − tip) / error_scale       2
      last action tanh(raw) ]          n

Reward, per policy step, with d the fingertip's distance to the goal after the step and d₋ before::

    r = exp(−d / distance_scale) + progress_weight·(d₋ − d) − ctrl_weight·‖tanh(raw)‖²
        − action_rate_weight·‖tanh(raw_t) − tanh(raw_{t−1})‖²

There is no terminal bonus and reaching does not end the episode: the exp term pays for every step
spent at the goal, so the policy has to brake and hold the tip there. Terminations: a non-finite
state or tip, or a joint faster than `max_speed` (outside the data the NRD was trained on; the
exp term is positive, so ending early costs the rest of the episode). Truncation: `max_steps`.

Goals are uniform over the annulus `goal_radius` (m) around the base (inside the 0.21 m reach), at
least `goal_min_distance` from the start's fingertip. Training resets draw a segment and a goal from
one `torch.Generator` seeded by `seed`; with `evaluation: true` env i starts from segment
i mod len(segments) and its goal comes from a generator seeded by (seed, i) alone, so every battery
of a seed has the same goals.

Transfer batteries: ``goals`` (one episode per evaluation start) and ``hold`` (the same starts and
goals for twice `max_steps`: does the tip stay on the goal?). A goal is a success when the episode
ends with the tip within `success_radius`; "reached" counts any step within it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import ConfigDict, Field, model_validator

from abstractor import registry as reg
from abstractor.contracts.env import Layout, Provider, Segment
from abstractor.contracts.goal_reach import GoalReachParams, GoalReachTask, optional_signal
from abstractor.contracts.kinematics import tree_from_file
from abstractor.contracts.kit import (
    SegmentBank,
    action_rate_l2,
    exp_kernel,
    finite_or_zero,
    nonfinite_rows,
    per_regime_summary,
    reach_paths_figure,
    rejection_sample,
)
from abstractor.errors import UsageError
from abstractor_reacher.model import JOINTS, LINK0, LINK1, TIP_BODY

MODEL = "python://abstractor_reacher.model:reacher_xml"
"""The backend's edited MJCF as a `pinocchio_fk` model reference (the spec's `tip` entry reads it too)."""

OUTPUTS = ("x", "y")
"""The `fk` entry's outputs the task reads: the fingertip in the plane of motion."""
CANDIDATES = 16
"""Goal candidates drawn per env and round of the rejection sampler."""
MAX_ROUNDS = 100


class ReacherReachParams(GoalReachParams):
    """Params of `reacher_reach` (defaults: `examples/reacher/specs/reacher.yaml`)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    q: list[str] = Field(
        default_factory=lambda: list(JOINTS), min_length=1, description="Joint-angle state channels (rad)."
    )
    qd: list[str] = Field(
        default_factory=lambda: [f"{joint}_rate" for joint in JOINTS],
        min_length=1,
        description="Joint-speed state channels (rad/s), in the order of q.",
    )
    ctrl: list[str] = Field(
        default_factory=lambda: [f"{joint}_ctrl" for joint in JOINTS],
        min_length=1,
        description="Action channels of the motor controls, in the order of q; every action channel.",
    )
    fk: str = Field(default="tip", description="Derived entry with outputs x, y: the fingertip (m).")
    limit_signal: str | None = Field(
        default="reacher.limit",
        description="Backend signal counted as joint-limit steps in transfer (None: not counted).",
    )
    max_ctrl: float = Field(default=0.3, gt=0, le=1, description="u = max_ctrl·tanh(raw).")
    goal_radius: tuple[float, float] = Field(
        default=(0.05, 0.19), description="Goals are uniform over this annulus around the base (m)."
    )
    goal_min_distance: float = Field(
        default=0.05, ge=0, description="A goal lies at least this far from the start's fingertip (m)."
    )
    success_radius: float = Field(
        default=0.015, gt=0, description="Success: the episode ends with the tip this close to the goal (m)."
    )
    distance_scale: float = Field(default=0.05, gt=0, description="Scale of the exp(−d / s) term (m).")
    progress_weight: float = Field(default=20.0, ge=0, description="Weight of the progress d₋ − d (m⁻¹).")
    ctrl_weight: float = Field(default=0.05, ge=0, description="Weight of ‖tanh(raw)‖².")
    action_rate_weight: float = Field(default=0.02, ge=0, description="Weight of ‖Δ tanh(raw)‖².")
    max_speed: float = Field(
        default=20.0, gt=0, description="A joint faster than this (rad/s) terminates the episode."
    )
    velocity_scale: float = Field(default=10.0, gt=0, description="Joint-speed observation scale (rad/s).")
    position_scale: float = Field(default=0.2, gt=0, description="Goal and tip observation scale (m).")
    error_scale: float = Field(default=0.1, gt=0, description="Goal-minus-tip observation scale (m).")
    action_repeat: int = Field(default=1, ge=1, description="Model steps one policy action is held for.")
    max_steps: int = Field(default=75, ge=1, description="Policy steps before an episode is truncated.")
    reference_s: float = Field(
        default=0.1, gt=0, description="Seconds of each segment after its warm-start history."
    )
    history: int = Field(
        default=1, ge=1, description="Policy steps of history the pipeline's warm-start length must cover."
    )

    @model_validator(mode="after")
    def _consistent(self) -> ReacherReachParams:
        n = len(self.q)
        if len(self.qd) != n or len(self.ctrl) != n:
            raise ValueError(f"qd and ctrl need one entry per joint of q ({n})")
        low, high = self.goal_radius
        if not 0 <= low < high <= LINK0 + LINK1:
            raise ValueError(
                f"goal_radius must be ordered within the reach {LINK0 + LINK1} m, got {low, high}"
            )
        return self


@reg.tasks.register("reacher_reach", params=ReacherReachParams)
class ReacherReach(GoalReachTask):
    """Reach a goal point with the reacher's fingertip and hold it there, with motor torques.

    See the module docstring for the action map, observation, reward, terminations, goals and batteries.

    Args:
        params: `ReacherReachParams`.
        layout: Needs the `q` and `qd` state channels, the `ctrl` action channels (all of them) and
            the `fk` derived entry (x, y).
        segments: Warm starts sharing one history of ≥ 2 samples.
        num_envs: Batch size.
        dt: Seconds per model step.
        device: Where the buffers live.

    Raises:
        UsageError: no segments, a channel the layout lacks, inconsistent segments.
    """

    params: ReacherReachParams
    point_name = "tip"

    def __init__(
        self,
        params: ReacherReachParams,
        layout: Layout,
        segments: Sequence[Segment],
        num_envs: int,
        dt: float,
        device: torch.device,
    ) -> None:
        super().__init__(params, layout, segments, num_envs, dt, device)
        p = params
        self.n_joints = len(p.q)
        self.n_actions = self.n_joints
        self.n_obs = 4 * self.n_joints + 6
        self.action_repeat, self.max_steps = p.action_repeat, p.max_steps
        self.kinematics = tree_from_file(MODEL, [TIP_BODY], joints=JOINTS)
        self.q_columns = [layout.s(name) for name in p.q]
        self.qd_columns = [layout.s(name) for name in p.qd]
        self.ctrl_columns = [layout.a(name) for name in p.ctrl]
        if sorted(self.ctrl_columns) != list(range(len(layout.action))):
            raise UsageError(
                f"reacher_reach drives every action channel through ctrl {p.ctrl}; the layout's actions "
                f"are {list(layout.action)}"
            )
        self.tip_columns = [layout.d(p.fk, name) for name in OUTPUTS]
        self.bank = SegmentBank.build(segments, layout, "reacher_reach", self.device)
        start_q = self.bank.start_state()[:, self.q_columns].cpu()
        #: The fingertip at each segment's start state, by FK (m). Shape: (S, 2).
        self.start_point = self.kinematics(start_q).translation[:, 0, :2].float().to(self.device)
        self.init_goals(2, OUTPUTS)

    def draw_goals(self, seg: torch.Tensor, generators: Sequence[torch.Generator]) -> dict[str, torch.Tensor]:
        """One goal per env starting from segments `seg` (shape (n,)), by rejection sampling; (n, 2)."""
        p = self.params
        start = self.start_point[seg].cpu()
        low, high = p.goal_radius

        def propose(rows: torch.Tensor, u: torch.Tensor) -> dict[str, torch.Tensor]:
            radius = torch.sqrt(low**2 + u[..., 0] * (high**2 - low**2))  # uniform over the annulus
            angle = (2 * u[..., 1] - 1) * math.pi
            return {"goal": torch.stack([radius * torch.cos(angle), radius * torch.sin(angle)], dim=-1)}

        def accept(rows: torch.Tensor, c: dict[str, torch.Tensor]) -> torch.Tensor:
            return torch.linalg.vector_norm(c["goal"] - start[rows, None], dim=-1) >= p.goal_min_distance

        drawn = rejection_sample(len(seg), propose, accept, generators, 2, CANDIDATES, MAX_ROUNDS, "goal")
        return {"goal": drawn["goal"].to(self.device)}

    def process_action(self, raw: torch.Tensor) -> torch.Tensor:
        """u = max_ctrl·tanh(raw), in the layout's action order. (num_envs, joints) → (num_envs, n_action)."""
        action = self.squash(raw)
        out = torch.empty_like(action)
        out[:, self.ctrl_columns] = self.params.max_ctrl * action
        return out

    def reward(self, provider: Provider) -> torch.Tensor:
        """Distance exp, progress, control and action-rate penalties. Shape: (num_envs,)."""
        p = self.params
        r = exp_kernel(self.distance, p.distance_scale) + p.progress_weight * self.progress
        r = r - p.ctrl_weight * (self.action**2).sum(dim=1)
        r = r - p.action_rate_weight * action_rate_l2(self.action, self.previous)
        return r  # TaskEnv counts a non-finite reward and replaces it by 0

    def terminated(self, provider: Provider) -> torch.Tensor:
        """A non-finite state or tip, or a joint faster than `max_speed`."""
        z = provider.z.to(self.device, torch.float32)
        return nonfinite_rows(z, self.point(provider)) | (
            z[:, self.qd_columns].abs() > self.params.max_speed
        ).any(dim=1)

    def observe(self, provider: Provider) -> torch.Tensor:
        """The observation (see the module docstring). Shape: (num_envs, 4·joints + 6), float32."""
        p = self.params
        z = provider.z.to(self.device, torch.float32)
        q, qd = z[:, self.q_columns], z[:, self.qd_columns]
        tip = self.point(provider)
        parts = [
            torch.cos(q),
            torch.sin(q),
            qd / p.velocity_scale,
            self.goal / p.position_scale,
            tip / p.position_scale,
            (self.goal - tip) / p.error_scale,
            self.action,
        ]
        return finite_or_zero(torch.cat(parts, dim=1))

    # ------------------------------------------------------------------------------------ transfer

    def trace(self, provider: Provider) -> dict[str, torch.Tensor]:
        """Distance, goal and tip (x, y), the joint speed norm and, in the simulator, the limit flag."""
        z = provider.z.to(self.device, torch.float32)
        out = {**super().trace(provider), "speed": torch.linalg.vector_norm(z[:, self.qd_columns], dim=1)}
        limit = optional_signal(provider, self.params.limit_signal)
        if limit is not None:
            out["limit"] = limit.to(self.device, torch.float32)
        return out

    def summarize_episode(self, env: int, trace: dict[str, np.ndarray], status: str) -> dict[str, Any]:
        """Success (ending within `success_radius`), reached, distances, time to reach, final speed,
        joint-limit steps, the tip path and the goal."""
        return {
            **super().summarize_episode(env, trace, status),
            "final_speed": float(trace["speed"][-1]),
            "limit_steps": int((trace["limit"][1:] > 0).sum()) if "limit" in trace else 0,
        }

    def summarize_battery(self, battery: str, episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
        """Per regime: goals, successes and rate, reached, medians of final / closest distance, time to
        reach and final speed, and the joint-limit steps."""
        medians = ("final_distance", "closest_distance", "time_to_reach_s", "final_speed")
        return per_regime_summary(episodes, medians=medians, sums=("limit_steps",), counts=("reached",))

    @classmethod
    def figures(
        cls, battery: str, episodes: list[dict[str, Any]], summary: dict[str, dict[str, float]], out: Path
    ) -> list[Path]:
        """Fingertip paths in the plane with their goals (x); success green, failure red; the reach circle."""
        import matplotlib.pyplot as plt

        def workspace(axes: Sequence[Any]) -> None:
            axes[0].add_patch(plt.Circle((0, 0), LINK0 + LINK1, fill=False, color="0.6", linestyle="--"))
            axes[0].plot(0, 0, "s", color="0.3", markersize=5)
            axes[0].set_xlim(-0.25, 0.25)
            axes[0].set_ylim(-0.25, 0.25)

        path_png = Path(out) / f"{battery}_reacher_paths.png"
        title = f"{battery}: fingertip paths to goals (x)"
        return [
            reach_paths_figure(path_png, title, episodes, summary, [(0, 1, "", "x (m),y (m)")], workspace)
        ]

    # ------------------------------------------------------------------------------------- helpers

    def point(self, provider: Provider) -> torch.Tensor:
        """The fingertip (m). Shape: (num_envs, 2), float32."""
        return provider.derived[self.params.fk].to(self.device, torch.float32)[:, self.tip_columns]
