"""The `arm_reach` task: bring an arm's tool to a goal point (the NRD paper's arm task).

The policy moves an absolute joint setpoint, which is the model's action: each policy step it emits
raw (4,), and Δq = tanh(raw)·`max_delta` is added to the setpoint, which is clipped to the joint
limits shrunk by `setpoint_margin`. With a shield attached (`uses_shield`), the shield checks the
joint-space path from the current setpoint to the proposal and, where it fails, holds the setpoint;
each such rejection is penalized. The tool position is the derived entry `fk` (x, y, z, e.g.
`pinocchio_fk`), in the arm-base frame.

Observation (float32, 26-D for a 4-joint arm, in this order)::

    [ (q − mid) / half                joints      q: the state channels `q`, mid/half of the limits
      q̇ / velocity_scale              joints      the state channels `qd`
      (q_cmd − mid) / half            joints      the setpoint
      goal / position_scale           3
      p_ee / position_scale           3
      (goal − p_ee) / error_scale     3
      κ̂                               1           shield.observation(q), 0 without a shield
      last action                     joints ]    tanh(raw), in [−1, 1]

Reward::

    r = exp(−d / distance_scale) − w_Δa ‖tanh(raw_t) − tanh(raw_{t−1})‖² + bonus · 1[d < r_b]
        − shield_penalty · rejected + w_p · (d_{t−1} − d)

with d = ‖goal − p_ee‖ after the step and d_{t−1} before it, and r_b = `bonus_radius` (default the
`success_radius`; a smaller one makes the policy settle closer than the success criterion, leaving
room for the model's error). The last term (`progress_weight`, 0 in the paper) is a progress
shaping: the exp term is flat far from the goal (e^−13 at 2 m), so without it only goals that random
motion brings within a few decimetres teach anything. The shield penalty (0.5, the paper gives no
number) is half the best step of the exp term.

The episode terminates on reaching the goal (d < r_b), on a non-finite state or tool position,
when a joint comes within `limit_tolerance` of its limit (`terminate_at_limits`, as the simulator
ends it) and, optionally, with a shield, when κ(q) < 0 (`terminate_on_collision`, off by default:
κ counts the shield's 0.2 m padding of the vehicle box, so in the simulator it ended episodes that
touched nothing); it truncates after `max_steps`.

Goals. A goal is a configuration within the joint limits placed by the arm's forward kinematics,
far enough from the start and, with a shield, clear enough (`plugins.tasks.arm_reach_goals`). Training
resets draw from one `torch.Generator` seeded by `seed`. With `evaluation: true` env i always starts
from segment i mod len(segments) and its goal is drawn by a generator seeded by (seed, i) alone: the
same env index gets the same goal in every battery of that seed.

Resets warm-start from the segments like `trajectory_tracking`: the first `h = segment.history`
samples, the derived outputs at sample h − 1, the regime, scene seed and (when every segment has
them) the replay commands. The initial setpoint is the segment's action at sample h − 2, the command
that led into the start state, except where a shield is attached and rejects the way from the start
state's q to it (the recording was heading into an obstacle): then the setpoint starts at q, and the
policy is not trapped behind a held setpoint it cannot leave. `reference_s` and `history` only size
the segments the pipeline cuts (warm-start length max(model context, history·action_repeat) + 1,
then `reference_s` of data).

Transfer batteries: `goals` under the spec's shield and under the other rejection rule, as
`plugins.tasks.arm_reach_report` says.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.env import Layout, Provider, Segment, WarmStart
from abstractor.contracts.goal_reach import GoalReachTask
from abstractor.contracts.kinematics import point_positions
from abstractor.contracts.kit import SegmentBank, action_rate_l2, exp_kernel, nonfinite_rows
from abstractor.contracts.shield import Shield
from abstractor.contracts.task import Battery
from abstractor.errors import UsageError
from plugins.tasks import arm_reach_report as report
from plugins.tasks.arm_reach_goals import draw_goals
from plugins.tasks.arm_reach_params import (
    POSITION_OUTPUTS,
    ArmReachParams,
    channel_problems,
    observation,
    observation_parts,
    setpoint_processing,
)


@reg.tasks.register("arm_reach", params=ArmReachParams)
class ArmReach(GoalReachTask):
    """Reach a goal point with an arm's tool by moving an absolute joint setpoint (the paper's arm task).

    See the module docstring for the action map, observation, reward, terminations, goals and resets.

    Args:
        params: `ArmReachParams`.
        layout: Channel names; needs the `q`, `qd` state channels, the `setpoint` action channels (all
            of them) and the `fk` derived entry (x, y, z).
        segments: Warm starts; they share one `history` of ≥ 2 samples.
        num_envs: Batch size.
        dt: Seconds per model step.
        device: Where the buffers live.

    Attributes:
        goal: Goal point per env (m, arm-base frame). Shape: (num_envs, 3).
        goal_q: The configuration each goal was drawn as (rad). Shape: (num_envs, joints).
        setpoint: The current joint setpoint in `q` order (rad). Shape: (num_envs, joints).
        segment: Segment index each env started from. Shape: (num_envs,).
        distance: ‖goal − p_ee‖ after the last step (m). Shape: (num_envs,).
        rejected: The shield rejected the last proposal. Shape: (num_envs,).

    Raises:
        UsageError: no segments, a channel the layout lacks, inconsistent segments.
    """

    params: ArmReachParams
    uses_shield = True
    point_name = "tool"

    def __init__(
        self,
        params: ArmReachParams,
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
        self.n_obs = 4 * self.n_joints + 10
        self.action_repeat, self.max_steps = p.action_repeat, p.max_steps
        self.kinematics = p.tool_tree()
        self._tool_offset = torch.tensor([p.tool_offset], dtype=torch.float64)
        self._columns(layout)
        self._load_segments(segments)
        dev, n, j = self.device, num_envs, self.n_joints

        def row(values: Sequence[float]) -> torch.Tensor:
            return torch.tensor(list(values), dtype=torch.float32, device=dev)

        self.lower, self.upper = (row(v) for v in p.limits())
        self.mid, self.half = (self.upper + self.lower) / 2, (self.upper - self.lower) / 2
        self.setpoint_low, self.setpoint_high = self.lower + p.setpoint_margin, self.upper - p.setpoint_margin
        self.max_delta = row(p.max_delta)
        self.bonus_radius = p.success_radius if p.bonus_radius is None else p.bonus_radius
        self.init_goals(3, POSITION_OUTPUTS)
        self.goal_q = torch.zeros(n, j, device=dev)
        self.setpoint = torch.zeros(n, j, device=dev)
        self.success = torch.zeros(n, dtype=torch.bool, device=dev)
        self.rejected = torch.zeros(n, dtype=torch.bool, device=dev)
        self.clearance = torch.zeros(n, device=dev)
        self.fresh = torch.ones(n, dtype=torch.bool, device=dev)  # reset since the last clearance update
        #: The attached shield's obstacle box and ground, for the figures (empty without a shield).
        self._scene: dict[str, Any] = {}

    def _columns(self, layout: Layout) -> None:
        p = self.params
        self.q_columns = [layout.s(name) for name in p.q]
        self.qd_columns = [layout.s(name) for name in p.qd]
        self.setpoint_columns = [layout.a(name) for name in p.setpoint]
        if sorted(self.setpoint_columns) != list(range(len(layout.action))):
            raise UsageError(
                f"arm_reach drives every action channel through setpoint {p.setpoint}; the layout's actions "
                f"are {list(layout.action)}"
            )
        self.position_columns = [layout.d(p.fk, name) for name in POSITION_OUTPUTS]

    def _load_segments(self, segments: Sequence[Segment]) -> None:
        self.bank = SegmentBank.build(segments, self.layout, "arm_reach", self.device)
        self.h = self.bank.history
        #: Joint angles at each segment's start state (rad). Shape: (S, joints).
        self.start_q = self.bank.start_state()[:, self.q_columns].float()
        #: Tool position at each segment's start state, by the arm's FK (m). Shape: (S, 3).
        self.start_point = self.start_position = self.tool_position(self.start_q.cpu()).to(self.device)

    # ------------------------------------------------------------------------------------ goals

    def draw_goals(self, seg: torch.Tensor, generators: Sequence[torch.Generator]) -> dict[str, torch.Tensor]:
        """One goal per env starting from segments `seg` (shape (n,)) and its configuration ``q``."""
        p, start, fk = self.params, self.start_position[seg], self.tool_position
        goal, q = draw_goals(p, start, self.lower, self.upper, fk, self.shield, generators, self.device)
        return {"goal": goal, "q": q}

    # ------------------------------------------------------------------------------------ contract

    def attach_shield(self, shield: Shield) -> None:
        """Use `shield` to filter setpoints, screen goals and observe the clearance."""
        super().attach_shield(shield)
        self._evaluation_goals = None
        self._scene = report.shield_scene(shield)

    def reset(self, env_ids: torch.Tensor, provider: Provider) -> WarmStart:
        """Draw a segment and a goal per env in `env_ids` (shape (n,)); restart the setpoint.

        Returns:
            The segment's warm start: its `history` samples, the derived outputs at sample history − 1,
            its regime, scene seed and (when every segment has them) its commands.
        """
        ids = env_ids.to(self.device, torch.long)
        seg, drawn = self.reset_goals(ids)
        self.goal_q[ids] = drawn["q"]
        h = self.h
        applied = self._clip(self.bank.a[seg, h - 2][:, self.setpoint_columns].float())
        if self.shield is not None:  # a recorded command into an obstacle: start from the state instead
            q = self._clip(self.bank.z[seg, h - 1][:, self.q_columns].float())
            applied, _ = self.shield.filter(q, applied)
        self.setpoint[ids] = applied
        self.success[ids] = False
        self.rejected[ids] = False
        self.fresh[ids] = True
        return self.bank.warm_start(seg)

    @classmethod
    def layout_problems(cls, params: BaseModel, layout: Layout) -> list[tuple[str, str]]:
        """The joint state channels, the setpoints (every action channel) and the FK entry."""
        assert isinstance(params, ArmReachParams)
        return channel_problems(params, layout)

    def observation_layout(self) -> list[tuple[str, int, str]]:
        """The eight parts of the observation (see the module docstring)."""
        return observation_parts(self.params)

    def action_processing(self) -> dict[str, Any]:
        """Incremental setpoints, clipped to the joint limits less the margin; the shield filters after."""
        return setpoint_processing(
            self.setpoint_columns, self.max_delta, self.setpoint_low, self.setpoint_high
        )

    def process_action(self, raw: torch.Tensor) -> torch.Tensor:
        """Accumulate tanh(raw)·max_delta into the setpoint, clip it, filter it through the shield.

        Args:
            raw: Policy outputs. Shape: (num_envs, joints).

        Returns:
            The setpoint in the layout's action order (rad). Shape: (num_envs, n_action).
        """
        action = self.squash(raw)
        proposed = self._clip(self.setpoint + action * self.max_delta)
        if self.shield is not None:
            proposed, rejected = self.shield.filter(self.setpoint, proposed)
            self.rejected.copy_(rejected)
        else:
            self.rejected.zero_()
        self.setpoint.copy_(proposed)
        out = torch.empty_like(proposed)
        out[:, self.setpoint_columns] = proposed
        return out

    def after_step(self, provider: Provider) -> None:
        """Count the step; cache the distance to the goal, its decrease, the success flags and κ(q)."""
        super().after_step(provider)
        self.success.copy_(self.distance < self.bonus_radius)
        self._update_clearance(provider, all_envs=True)

    def reward(self, provider: Provider) -> torch.Tensor:
        """Distance exp, action-rate penalty, success bonus, shield penalty, progress. Shape: (num_envs,)."""
        p = self.params
        r = exp_kernel(self.distance, p.distance_scale) + p.progress_weight * self.progress
        r = r - p.action_rate_weight * action_rate_l2(self.action, self.previous)
        r = r + p.success_bonus * self.success.float() - p.shield_penalty * self.rejected.float()
        return r  # TaskEnv counts a non-finite reward and replaces it by 0

    def terminated(self, provider: Provider) -> torch.Tensor:
        """Success, a non-finite state or tool position, a joint-limit hit, a predicted collision."""
        p = self.params
        z = provider.z.to(self.device, torch.float32)
        done = self.success | nonfinite_rows(z, self.point(provider))
        if p.terminate_at_limits:
            done |= self._at_limit(z[:, self.q_columns])
        if self.shield is not None and p.terminate_on_collision:
            done |= self.clearance < 0
        return done

    def metrics(self) -> dict[str, torch.Tensor]:
        """ "distance" (m), "success", "rejected" (0/1) and "clearance" (κ of q, m). Shapes: (num_envs,)."""
        return {
            "distance": self.distance.clone(),
            "success": self.success.float(),
            "rejected": self.rejected.float(),
            "clearance": self.clearance.clone(),
        }

    def observe(self, provider: Provider) -> torch.Tensor:
        """The observation (see the module docstring). Shape: (num_envs, 4·joints + 10), float32."""
        p = self.params
        z = provider.z.to(self.device, torch.float32)
        q, qd = z[:, self.q_columns], z[:, self.qd_columns]
        tool = self.point(provider)
        self._update_clearance(provider, all_envs=False)
        kappa = (
            (self.clearance.clamp(-1.0, 1.0) / 0.5)
            if self.shield is not None
            else torch.zeros_like(self.distance)
        )
        return observation(p, self.mid, self.half, q, qd, self.setpoint, self.goal, tool, kappa, self.action)

    # ------------------------------------------------------------------------------------ transfer

    def batteries(self) -> tuple[Battery, ...]:
        """`goals` under the spec's shield, and the same goals under the other rule (`transfer_batteries`)."""
        return report.transfer_batteries(self.shield)

    def trace(self, provider: Provider) -> dict[str, torch.Tensor]:
        """Distance, goal and tool xyz, rejected and joint-limit flags, "contacts" (`episode_trace`)."""
        tool = self.point(provider)
        q = provider.z.to(self.device, torch.float32)[:, self.q_columns]
        limit = self._at_limit(q)
        return report.episode_trace(
            self.goal, tool, self.rejected, limit, provider.signal("arm.contacts"), self.device
        )

    def summarize_episode(self, env: int, trace: dict[str, np.ndarray], status: str) -> dict[str, Any]:
        """Success, distances, time to success, contacts, limits, rejections, the path (`episode_summary`)."""
        return report.episode_summary(self.params, self.dt, self.action_repeat, self._scene, trace, status)

    def summarize_battery(self, battery: str, episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
        """Per regime: successes, median distances and times, contacts, limits, rejections (`battery_summary`)."""
        return report.battery_summary(episodes)

    @classmethod
    def figures(
        cls, battery: str, episodes: list[dict[str, Any]], summary: dict[str, dict[str, float]], out: Path
    ) -> list[Path]:
        """Tool paths with their goals, side and top view, and the shield's scene (`paths_figure`)."""
        return report.paths_figure(battery, episodes, summary, out)

    # ------------------------------------------------------------------------------------- helpers

    def tool_position(self, q: torch.Tensor) -> torch.Tensor:
        """The tool centre point by the model's forward kinematics (m). q: (n, joints) → (n, 3), q's dtype."""
        return point_positions(self.kinematics(q), self._tool_offset)[:, 0]

    def point(self, provider: Provider) -> torch.Tensor:
        """The tool position (m). Shape: (num_envs, 3), float32."""
        return provider.derived[self.params.fk].to(self.device, torch.float32)[:, self.position_columns]

    def _clip(self, setpoint: torch.Tensor) -> torch.Tensor:
        """Clipped to the joint limits shrunk by `setpoint_margin`. Shape: (n, joints) → same."""
        return torch.minimum(torch.maximum(setpoint, self.setpoint_low), self.setpoint_high)

    def _at_limit(self, q: torch.Tensor) -> torch.Tensor:
        """Any joint within `limit_tolerance` of its limit. (num_envs, joints) → (num_envs,)."""
        tol = self.params.limit_tolerance
        return ((q <= self.lower + tol) | (q >= self.upper - tol)).any(dim=1)

    def _update_clearance(self, provider: Provider, all_envs: bool) -> None:
        """κ(q) of every env, or of the envs reset since the last update. No-op without a shield."""
        if self.shield is None:
            return
        ids = None if all_envs else self.fresh.nonzero().flatten()
        if ids is not None and len(ids) == 0:
            return
        q = provider.z.to(self.device, torch.float32)[:, self.q_columns]
        if ids is None:
            self.clearance.copy_(self.shield.clearance(q))
        else:
            self.clearance[ids] = self.shield.clearance(q[ids])
        self.fresh.zero_()
