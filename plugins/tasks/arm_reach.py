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

Goals. A goal is a configuration drawn uniformly within the joint limits shrunk by `goal_margin`,
mapped by the forward kinematics of `model` (`tool_frame` and `tool_offset`). It is kept when
its tool point lies at least `goal_min_distance` from the start's and, with a shield attached, its
clearance κ exceeds `goal_clearance`; otherwise it is drawn again. Training resets draw from one
`torch.Generator` seeded by `seed`. With `evaluation: true` env i always starts from segment
i mod len(segments) and its goal is drawn by a generator seeded by (seed, i) alone: the same env
index gets the same goal in every battery of that seed.

Resets warm-start from the segments like `trajectory_tracking`: the first `h = segment.history`
samples, the derived outputs at sample h − 1, the regime, scene seed and (when every segment has
them) the replay commands. The initial setpoint is the segment's action at sample h − 2, the command
that led into the start state, except where a shield is attached and rejects the way from the start
state's q to it (the recording was heading into an obstacle): then the setpoint starts at q, and the
policy is not trapped behind a held setpoint it cannot leave. `reference_s` and `history` only size
the segments the pipeline cuts (warm-start length max(model context, history·action_repeat) + 1,
then `reference_s` of data).

Transfer batteries: `goals` under the spec's shield, and the same goals (same seed, same envs)
under the other rejection rule, `goals_hold` (the paper's: hold the setpoint) or, when the spec's
fallback already is `hold`, `goals_project`; both share the summary columns.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from abstractor import registry as reg
from abstractor.contracts.env import Layout, Provider, Segment, WarmStart
from abstractor.contracts.kinematics import KinematicTree, point_positions, tree_from_file
from abstractor.contracts.kit import (
    SegmentBank,
    action_rate_l2,
    env_generators,
    exp_kernel,
    finite_or_zero,
    nonfinite_rows,
    per_regime_summary,
    reach_episode_summary,
    reach_paths_figure,
    rejection_sample,
)
from abstractor.contracts.shield import Shield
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

POSITION_OUTPUTS = ("x", "y", "z")
CANDIDATES = 32
"""Goal candidates drawn per env and round of the rejection sampler."""
MAX_ROUNDS = 200


class ArmReachParams(TaskParams):
    """Params of `arm_reach`: the arm's channels and model, then the task's rules (defaults: `specs/arm.yaml`'s)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    q: list[str] = Field(
        min_length=1, description="Joint-angle state channels (rad), in the model's joint order."
    )
    qd: list[str] = Field(min_length=1, description="Joint-speed state channels (rad/s), in the order of q.")
    setpoint: list[str] = Field(
        min_length=1,
        description="Action channels of the joint setpoints (rad), in the order of q; they must be every "
        "action channel of the layout.",
    )
    fk: str = Field(default="ee", description="Derived entry with outputs x, y, z: the tool position (m).")
    model: str = Field(
        description="The arm's URDF or MJCF, as `pinocchio_fk` reads it (package://, python://module:function "
        "or a path): goals are drawn as configurations and placed by its forward kinematics."
    )
    tool_frame: str = Field(description="The model frame (a link or body) carrying the tool centre point.")
    tool_offset: list[float] = Field(
        default_factory=lambda: [0.0, 0.0, 0.0], description="The tool centre point in `tool_frame` (m)."
    )
    max_delta: list[float] = Field(
        description="Largest setpoint change per policy step per joint (rad): Δq = tanh(raw)·max_delta.",
    )
    lower: list[float] | None = Field(
        default=None, description="Lower joint limits (rad); default the model's."
    )
    upper: list[float] | None = Field(
        default=None, description="Upper joint limits (rad); default the model's."
    )
    setpoint_margin: float = Field(
        default=0.15,
        ge=0,
        description="The setpoint stays this far inside the joint limits (rad): room for the PD's overshoot "
        "and sag, and the range the excitation's commands covered.",
    )
    limit_tolerance: float = Field(
        default=1e-3,
        ge=0,
        description="A joint this close to its limit (rad) is a limit hit (the simulator's own end condition).",
    )
    terminate_at_limits: bool = Field(default=True, description="Terminate at a joint-limit hit.")
    terminate_on_collision: bool = Field(
        default=False,
        description="With a shield: terminate when the clearance κ(q) of the state is negative (conservative: "
        "κ includes the shield's padding of the vehicle box).",
    )
    goal_margin: float = Field(
        default=0.25,
        ge=0,
        description="Goal configurations are drawn this far inside the joint limits (rad).",
    )
    goal_clearance: float = Field(
        default=0.05, description="With a shield: a goal configuration needs clearance κ above this (m)."
    )
    goal_min_distance: float = Field(
        default=0.15, ge=0, description="A goal lies at least this far from the start's tool position (m)."
    )
    success_radius: float = Field(
        default=0.05,
        gt=0,
        description="Success (the transfer summaries): the tool within this of the goal (m).",
    )
    bonus_radius: float | None = Field(
        default=None,
        gt=0,
        description="Radius of the success bonus and of the termination at the goal (m); None: success_radius.",
    )
    success_bonus: float = Field(
        default=150.0, ge=0, description="Reward on the step the tool comes within the bonus radius."
    )
    distance_scale: float = Field(default=0.15, gt=0, description="Scale of the exp(−d / s) term (m).")
    action_rate_weight: float = Field(default=0.02, ge=0, description="w_Δa of the ‖Δ tanh(raw)‖² penalty.")
    progress_weight: float = Field(
        default=0.0,
        ge=0,
        description="w_p of the progress term w_p·(d_{t−1} − d_t) (m⁻¹); 0: the paper's reward.",
    )
    shield_penalty: float = Field(
        default=0.5,
        ge=0,
        description="Penalty per shield rejection: half the best step reward, so leaning on the shield costs "
        "more than standing still earns.",
    )
    velocity_scale: float = Field(default=2.0, gt=0, description="Joint-speed observation scale (rad/s).")
    position_scale: float = Field(
        default=2.0, gt=0, description="Goal and tool-position observation scale (m)."
    )
    error_scale: float = Field(default=0.5, gt=0, description="Goal-minus-tool observation scale (m).")
    action_repeat: int = Field(default=1, ge=1, description="Model steps one policy action is held for.")
    max_steps: int = Field(default=200, ge=1, description="Policy steps before an episode is truncated.")
    reference_s: float = Field(
        default=0.2,
        gt=0,
        description="Seconds of each segment after its warm-start history (the pipeline cuts segments with it).",
    )
    history: int = Field(
        default=1, ge=1, description="Policy steps of history the pipeline's warm-start length must cover."
    )
    seed: int = Field(default=0, description="Seed of the segment and goal draws.")
    evaluation: bool = Field(
        default=False,
        description="Env i starts from segment i mod len(segments), its goal a function of (seed, i) only.",
    )

    def tool_tree(self) -> KinematicTree:
        """The forward kinematics of `tool_frame` (joints in the model's order, which is q's)."""
        return _tool_tree(self.model, self.tool_frame)

    def limits(self) -> tuple[list[float], list[float]]:
        """The joint limits (rad): `lower` and `upper`, or the model's where they are not given."""
        c = self.tool_tree().constants
        lower = self.lower if self.lower is not None else [float(v) for v in c.lower]
        upper = self.upper if self.upper is not None else [float(v) for v in c.upper]
        return lower, upper

    @model_validator(mode="after")
    def _consistent(self) -> ArmReachParams:
        n = len(self.q)
        joints = self.tool_tree().constants.joints
        if len(joints) != n:
            raise ValueError(
                f"q names {n} channels but the model {self.model} has {len(joints)} joints {list(joints)}"
            )
        lower, upper = self.limits()
        sizes: dict[str, list[str] | list[float]] = {
            "qd": self.qd, "setpoint": self.setpoint, "max_delta": self.max_delta, "lower": lower, "upper": upper,
        }  # fmt: skip
        wrong = {k: len(v) for k, v in sizes.items() if len(v) != n}
        if wrong:
            raise ValueError(f"{sorted(wrong)} need one entry per joint of q ({n}), got {wrong}")
        if len(self.tool_offset) != 3:
            raise ValueError(f"tool_offset must have 3 entries (x, y, z), got {len(self.tool_offset)}")
        if any(d <= 0 for d in self.max_delta):
            raise ValueError(f"max_delta must be positive, got {self.max_delta}")
        for margin, what in ((self.setpoint_margin, "setpoint_margin"), (self.goal_margin, "goal_margin")):
            if any(lo + margin >= hi - margin for lo, hi in zip(lower, upper, strict=True)):
                raise ValueError(f"{what} {margin} leaves no room inside the joint limits")
        return self


@functools.cache
def _tool_tree(model: str, frame: str) -> KinematicTree:
    """One `KinematicTree` per (model, frame): validation, limits and the task share it."""
    return tree_from_file(model, [frame])


@reg.tasks.register("arm_reach", params=ArmReachParams)
class ArmReach(Task):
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
    raw_squash = "tanh"  # process_action squashes with tanh
    uses_shield = True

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
        self.generator = torch.Generator().manual_seed(p.seed)
        self.goal = torch.zeros(n, 3, device=dev)
        self.goal_q = torch.zeros(n, j, device=dev)
        self.setpoint = torch.zeros(n, j, device=dev)
        self.tanh_action = torch.zeros(n, j, device=dev)
        self.previous_tanh = torch.zeros(n, j, device=dev)
        self.segment = torch.zeros(n, dtype=torch.long, device=dev)
        self.step_count = torch.zeros(n, dtype=torch.long, device=dev)
        self.distance = torch.zeros(n, device=dev)
        self.progress = torch.zeros(n, device=dev)
        self.success = torch.zeros(n, dtype=torch.bool, device=dev)
        self.rejected = torch.zeros(n, dtype=torch.bool, device=dev)
        self.clearance = torch.zeros(n, device=dev)
        self.fresh = torch.ones(n, dtype=torch.bool, device=dev)  # reset since the last clearance update
        self._evaluation_goals: tuple[torch.Tensor, torch.Tensor] | None = None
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
        self.start_position = self.tool_position(self.start_q.cpu()).to(self.device)

    # ------------------------------------------------------------------------------------ goals

    def _draw_goals(
        self, seg: torch.Tensor, generators: Sequence[torch.Generator]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One goal per env starting from segments `seg`, by rejection sampling (see the module docstring).

        Args:
            seg: Segment of each env. Shape: (n,).
            generators: One generator for all rows, or one per row.

        Returns:
            Goal points (m), shape (n, 3), and their configurations (rad), shape (n, joints).

        Raises:
            UsageError: no valid goal after `MAX_ROUNDS` rounds of `CANDIDATES` draws.
        """
        p = self.params
        start = self.start_position[seg].cpu()
        low = self.lower.cpu() + p.goal_margin
        span = self.upper.cpu() - p.goal_margin - low
        j = self.n_joints

        def propose(rows: torch.Tensor, u: torch.Tensor) -> dict[str, torch.Tensor]:
            q = low + u * span
            return {"goal": self.tool_position(q.reshape(-1, j)).reshape(len(rows), -1, 3), "q": q}

        def accept(rows: torch.Tensor, c: dict[str, torch.Tensor]) -> torch.Tensor:
            ok = torch.linalg.vector_norm(c["goal"] - start[rows, None], dim=-1) >= p.goal_min_distance
            if self.shield is not None:
                ok &= self.shield.clearance(c["q"].reshape(-1, j)).reshape(len(rows), -1) > p.goal_clearance
            return ok

        what = "goal (goal_margin, goal_clearance and goal_min_distance leave almost no valid configuration)"
        drawn = rejection_sample(len(seg), propose, accept, generators, j, CANDIDATES, MAX_ROUNDS, what)
        return drawn["goal"].to(self.device), drawn["q"].to(self.device)

    def _evaluation_goal_table(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Goal (and its configuration) of every env in evaluation mode, drawn once, each from a
        generator seeded by (seed, env)."""
        if self._evaluation_goals is None:
            seg = torch.arange(self.num_envs, device=self.device) % len(self.segments)
            self._evaluation_goals = self._draw_goals(seg, env_generators(self.params.seed, self.num_envs))
        return self._evaluation_goals

    # ------------------------------------------------------------------------------------ contract

    def attach_shield(self, shield: Shield) -> None:
        """Use `shield` to filter setpoints, screen goals and observe the clearance."""
        super().attach_shield(shield)
        self._evaluation_goals = None
        params = getattr(shield, "params", None)
        box_min, box_max = getattr(params, "vehicle_box_min", None), getattr(params, "vehicle_box_max", None)
        ground_z = getattr(params, "ground_z", None)
        self._scene = {
            **({"box_min": list(box_min), "box_max": list(box_max)} if box_min and box_max else {}),
            **({"ground_z": float(ground_z)} if ground_z is not None else {}),
        }

    def reset(self, env_ids: torch.Tensor, provider: Provider) -> WarmStart:
        """Draw a segment and a goal per env in `env_ids` (shape (n,)); restart the setpoint.

        Returns:
            The segment's warm start: its `history` samples, the derived outputs at sample history − 1,
            its regime, scene seed and (when every segment has them) its commands.
        """
        ids = env_ids.to(self.device, torch.long)
        if self.params.evaluation:
            seg = ids % len(self.segments)
            goals, configurations = self._evaluation_goal_table()
            self.goal[ids], self.goal_q[ids] = goals[ids], configurations[ids]
        else:
            seg = self.bank.draw(len(ids), self.generator)
            self.goal[ids], self.goal_q[ids] = self._draw_goals(seg, [self.generator])
        h = self.h
        self.segment[ids] = seg
        self.step_count[ids] = 0
        applied = self._clip(self.bank.a[seg, h - 2][:, self.setpoint_columns].float())
        if self.shield is not None:  # a recorded command into an obstacle: start from the state instead
            q = self._clip(self.bank.z[seg, h - 1][:, self.q_columns].float())
            applied, _ = self.shield.filter(q, applied)
        self.setpoint[ids] = applied
        self.tanh_action[ids] = 0.0
        self.previous_tanh[ids] = 0.0
        self.distance[ids] = torch.linalg.vector_norm(self.goal[ids] - self.start_position[seg], dim=1)
        self.progress[ids] = 0.0
        self.success[ids] = False
        self.rejected[ids] = False
        self.fresh[ids] = True
        return self.bank.warm_start(seg)

    @classmethod
    def layout_problems(cls, params: BaseModel, layout: Layout) -> list[tuple[str, str]]:
        """The joint state channels, the setpoints (every action channel) and the FK entry."""
        p = params
        assert isinstance(p, ArmReachParams)
        problems = unknown_names("q", p.q, layout.state, "state channel")
        problems += unknown_names("qd", p.qd, layout.state, "state channel")
        problems += unknown_names("setpoint", p.setpoint, layout.action, "action channel")
        problems += missing_names("setpoint", layout.action, p.setpoint, "action channel")
        return problems + derived_problems("fk", p.fk, layout, POSITION_OUTPUTS)

    def observation_layout(self) -> list[tuple[str, int, str]]:
        """The eight parts of the observation (see the module docstring)."""
        p, j = self.params, self.n_joints
        return [
            ("q", j, "joint angles, (q - mid) / half of the joint limits"),
            ("qd", j, f"joint rates / {p.velocity_scale} rad/s"),
            ("setpoint", j, "the joint setpoint, (q_cmd - mid) / half of the joint limits"),
            ("goal", 3, f"goal position / {p.position_scale} m"),
            ("tool", 3, f"end-effector position (forward kinematics) / {p.position_scale} m"),
            ("goal_error", 3, f"goal minus end-effector position / {p.error_scale} m"),
            (
                "clearance",
                1,
                "the shield's clearance observation, clamped to [-1, 1] / 0.5 (0 without a shield)",
            ),
            ("action", j, "the last tanh(raw action)"),
        ]

    def action_processing(self) -> dict[str, Any]:
        """Incremental setpoints, clipped to the joint limits less the margin; the shield filters after."""
        return {
            "squash": "tanh",
            "mode": "incremental",
            "columns": list(self.setpoint_columns),
            "mean": [0.0] * self.n_joints,
            "scale": finite_or_none(self.max_delta),
            "low": finite_or_none(self.setpoint_low),
            "high": finite_or_none(self.setpoint_high),
            "rate_limit": [None] * self.n_joints,
        }

    def process_action(self, raw: torch.Tensor) -> torch.Tensor:
        """Accumulate tanh(raw)·max_delta into the setpoint, clip it, filter it through the shield.

        Args:
            raw: Policy outputs. Shape: (num_envs, joints).

        Returns:
            The setpoint in the layout's action order (rad). Shape: (num_envs, n_action).
        """
        action = torch.tanh(raw.to(self.device, torch.float32))
        proposed = self._clip(self.setpoint + action * self.max_delta)
        if self.shield is not None:
            proposed, rejected = self.shield.filter(self.setpoint, proposed)
            self.rejected.copy_(rejected)
        else:
            self.rejected.zero_()
        self.previous_tanh.copy_(self.tanh_action)
        self.tanh_action.copy_(action)
        self.setpoint.copy_(proposed)
        out = torch.empty_like(proposed)
        out[:, self.setpoint_columns] = proposed
        return out

    def after_step(self, provider: Provider) -> None:
        """Count the step; cache the distance to the goal, its decrease, the success flags and κ(q)."""
        self.step_count += 1
        distance = torch.linalg.vector_norm(self.goal - self._tool(provider), dim=1)
        self.progress.copy_(self.distance - distance)
        self.distance.copy_(distance)
        self.success.copy_(self.distance < self.bonus_radius)
        self._update_clearance(provider, all_envs=True)

    def reward(self, provider: Provider) -> torch.Tensor:
        """Distance exp, action-rate penalty, success bonus, shield penalty, progress. Shape: (num_envs,)."""
        p = self.params
        r = exp_kernel(self.distance, p.distance_scale) + p.progress_weight * self.progress
        r = r - p.action_rate_weight * action_rate_l2(self.tanh_action, self.previous_tanh)
        r = r + p.success_bonus * self.success.float() - p.shield_penalty * self.rejected.float()
        return r  # TaskEnv counts a non-finite reward and replaces it by 0

    def terminated(self, provider: Provider) -> torch.Tensor:
        """Success, a non-finite state or tool position, a joint-limit hit, a predicted collision."""
        p = self.params
        z = provider.z.to(self.device, torch.float32)
        done = self.success | nonfinite_rows(z, self._tool(provider))
        if p.terminate_at_limits:
            done |= self._at_limit(z[:, self.q_columns])
        if self.shield is not None and p.terminate_on_collision:
            done |= self.clearance < 0
        return done

    def truncated(self) -> torch.Tensor:
        """`max_steps` policy steps have passed. Shape: (num_envs,)."""
        return self.step_count >= self.max_steps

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
        tool = self._tool(provider)
        self._update_clearance(provider, all_envs=False)
        kappa = (
            (self.clearance.clamp(-1.0, 1.0) / 0.5)
            if self.shield is not None
            else torch.zeros_like(self.distance)
        )
        parts = [
            (q - self.mid) / self.half,
            qd / p.velocity_scale,
            (self.setpoint - self.mid) / self.half,
            self.goal / p.position_scale,
            tool / p.position_scale,
            (self.goal - tool) / p.error_scale,
            kappa[:, None],
            self.tanh_action,
        ]
        obs = torch.cat(parts, dim=1)
        return finite_or_zero(obs)

    # ------------------------------------------------------------------------------------ transfer

    def batteries(self) -> tuple[Battery, ...]:
        """`goals` under the spec's shield, and the same goals under the other rejection rule.

        With a shield whose params have a `fallback` (`fk_box_clearance`), the second battery swaps it:
        `goals_hold` (the paper's rule: hold the setpoint) when the spec's fallback is not `hold`, else
        `goals_project`, so both rules are always measured. Without such a shield: `goals` only.
        """
        own = getattr(self.shield.params, "fallback", None) if self.shield is not None else None
        if own is None:
            return (Battery("goals"),)
        other = "project" if own == "hold" else "hold"
        return (Battery("goals"), Battery(f"goals_{other}", shield_overrides={"fallback": other}))

    def trace(self, provider: Provider) -> dict[str, torch.Tensor]:
        """Distance, goal and tool xyz, the rejected and joint-limit flags, and "contacts" where the
        provider has the raw signal `arm.contacts`. Shapes: (num_envs,)."""
        tool = self._tool(provider)
        q = provider.z.to(self.device, torch.float32)[:, self.q_columns]
        out = {
            "distance": torch.linalg.vector_norm(self.goal - tool, dim=1),
            **{f"goal_{a}": self.goal[:, k] for k, a in enumerate(POSITION_OUTPUTS)},
            **{f"ee_{a}": tool[:, k] for k, a in enumerate(POSITION_OUTPUTS)},
            "rejected": self.rejected.float(),
            "limit": self._at_limit(q).float(),
        }
        contacts = provider.signal("arm.contacts")
        if contacts is not None:
            out["contacts"] = contacts.to(self.device, torch.float32)
        return out

    def summarize_episode(self, env: int, trace: dict[str, np.ndarray], status: str) -> dict[str, Any]:
        """Success, distances, time to success, contacts, limit violations, rejections, the tool path.

        A contact (limit) counts when a step reports `arm.contacts` > 0 (a joint at its limit) or the
        simulator ended the episode for one ("ended: contact: …", "ended: joint limit: …").
        """
        distance = trace["distance"]
        ended = status.startswith("ended:")
        contact_steps = int((trace["contacts"][1:] > 0).sum()) if "contacts" in trace else 0
        if ended and "contact" in status:
            contact_steps = max(contact_steps, 1)
        limit_steps = int((trace["limit"][1:] > 0).sum())
        if ended and "limit" in status:
            limit_steps = max(limit_steps, 1)
        path = np.stack([trace[f"ee_{a}"] for a in POSITION_OUTPUTS], axis=1)
        goal = [trace[f"goal_{a}"][0] for a in POSITION_OUTPUTS]
        reach = reach_episode_summary(
            distance, self.params.success_radius, self.dt * self.action_repeat, path, goal
        )
        reach["success"] = reach.pop(
            "reached"
        )  # success: any step within the radius (the episode ends there)
        reach["time_to_success_s"] = reach.pop("time_to_reach_s")
        return {
            "status": status,
            **reach,
            "contact_steps": contact_steps,
            "limit_violations": limit_steps,
            "rejections": int(trace["rejected"][1:].sum()),
            **({"scene": self._scene} if self._scene else {}),
        }

    def summarize_battery(self, battery: str, episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
        """Per regime: goals, successes and rate, medians of final / closest distance and time to success,
        total contact steps (``contacts``), limit violations and shield rejections."""
        medians = ("final_distance", "closest_distance", "time_to_success_s")
        sums = ("contact_steps", "limit_violations", "rejections")
        out = per_regime_summary(episodes, medians=medians, sums=sums)
        for row in out.values():
            row["contacts"] = row.pop("contact_steps")
        return out

    @classmethod
    def figures(
        cls, battery: str, episodes: list[dict[str, Any]], summary: dict[str, dict[str, float]], out: Path
    ) -> list[Path]:
        """Tool paths with their goals, side view (x–z) and top view (x–y); success green, failure red.

        The shield's obstacle box (grey) and ground (grey line), when the episodes carry them (`scene`),
        are drawn for orientation.
        """
        import matplotlib.pyplot as plt

        scene: dict[str, Any] = next((e["scene"] for e in episodes if e.get("scene")), {})

        def obstacles(axes: Sequence[Any]) -> None:
            if "box_min" in scene and "box_max" in scene:
                (x0, y0, z0), (x1, y1, z1) = scene["box_min"], scene["box_max"]
                for ax, (lo, hi) in zip(axes, (((x0, z0), (x1, z1)), ((x0, y0), (x1, y1))), strict=True):
                    ax.add_patch(plt.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], color="0.85", zorder=0))
            if scene.get("ground_z") is not None:
                axes[0].axhline(scene["ground_z"], color="0.5", linewidth=1.0, zorder=0)

        views = [(0, 2, "side", "x (m),z (m)"), (0, 1, "top", "x (m),y (m)")]
        path_png = Path(out) / f"{battery}_reach_paths.png"
        title = f"{battery}: tool paths to goals (x)"
        return [reach_paths_figure(path_png, title, episodes, summary, views, obstacles, size=(11, 4.8))]

    # ------------------------------------------------------------------------------------- helpers

    def tool_position(self, q: torch.Tensor) -> torch.Tensor:
        """The tool centre point by the model's forward kinematics (m). q: (n, joints) → (n, 3), q's dtype."""
        return point_positions(self.kinematics(q), self._tool_offset)[:, 0]

    def _tool(self, provider: Provider) -> torch.Tensor:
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
