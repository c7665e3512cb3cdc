"""The params of the `arm_reach` task and the pure functions of them: `ArmReachParams` (the arm's
channels and model, then the task's rules; defaults: `specs/arm.yaml`'s) with the one `KinematicTree` per
(model, tool frame) they share, what they ask of a layout (`channel_problems`), the observation's parts
and their assembly (`observation_parts`, `observation`) and the setpoint processing an export re-applies
(`setpoint_processing`); `plugins.tasks.arm_reach` says what each param does.
"""

from __future__ import annotations

import functools
from typing import Any

import torch
from pydantic import ConfigDict, Field, model_validator

from abstractor.contracts.env import Layout
from abstractor.contracts.goal_reach import GoalReachParams
from abstractor.contracts.kinematics import KinematicTree, tree_from_file
from abstractor.contracts.kit import finite_or_zero
from abstractor.contracts.task import (
    derived_problems,
    finite_or_none,
    missing_names,
    unknown_names,
)

POSITION_OUTPUTS = ("x", "y", "z")


class ArmReachParams(GoalReachParams):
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


def channel_problems(p: ArmReachParams, layout: Layout) -> list[tuple[str, str]]:
    """The joint state channels, the setpoints (every action channel) and the FK entry
    (`ArmReach.layout_problems`)."""
    problems = unknown_names("q", p.q, layout.state, "state channel")
    problems += unknown_names("qd", p.qd, layout.state, "state channel")
    problems += unknown_names("setpoint", p.setpoint, layout.action, "action channel")
    problems += missing_names("setpoint", layout.action, p.setpoint, "action channel")
    return problems + derived_problems("fk", p.fk, layout, POSITION_OUTPUTS)


def observation_parts(p: ArmReachParams) -> list[tuple[str, int, str]]:
    """The eight parts of the observation (`ArmReach.observation_layout`)."""
    j = len(p.q)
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


def observation(
    p: ArmReachParams,
    mid: torch.Tensor,
    half: torch.Tensor,
    q: torch.Tensor,
    qd: torch.Tensor,
    setpoint: torch.Tensor,
    goal: torch.Tensor,
    tool: torch.Tensor,
    kappa: torch.Tensor,
    tanh_action: torch.Tensor,
) -> torch.Tensor:
    """The observation, its parts in `observation_parts` order (`ArmReach.observe`).

    Args:
        p: The params (the observation scales).
        mid: Middle of the joint limits (rad). Shape: (joints,).
        half: Half the joint range (rad). Shape: (joints,).
        q: Joint angles (rad). Shape: (n, joints).
        qd: Joint speeds (rad/s). Shape: (n, joints).
        setpoint: The joint setpoint (rad). Shape: (n, joints).
        goal: The goal point (m). Shape: (n, 3).
        tool: The tool position (m). Shape: (n, 3).
        kappa: The observed clearance, zeros without a shield. Shape: (n,).
        tanh_action: The last tanh(raw action). Shape: (n, joints).

    Returns:
        The observation, non-finite entries zeroed. Shape: (n, 4·joints + 10), float32.
    """
    parts = [
        (q - mid) / half,
        qd / p.velocity_scale,
        (setpoint - mid) / half,
        goal / p.position_scale,
        tool / p.position_scale,
        (goal - tool) / p.error_scale,
        kappa[:, None],
        tanh_action,
    ]
    obs = torch.cat(parts, dim=1)
    return finite_or_zero(obs)


def setpoint_processing(
    columns: list[int], max_delta: torch.Tensor, low: torch.Tensor, high: torch.Tensor
) -> dict[str, Any]:
    """Incremental setpoints, clipped to the joint limits less the margin; the shield filters after
    (`ArmReach.action_processing`).

    Args:
        columns: The setpoint action columns, in `q` order.
        max_delta: Largest setpoint change per policy step (rad). Shape: (joints,).
        low: Lowest setpoint, the lower joint limits plus the margin (rad). Shape: (joints,).
        high: Highest setpoint (rad). Shape: (joints,).
    """
    n_joints = len(columns)
    return {
        "squash": "tanh",
        "mode": "incremental",
        "columns": list(columns),
        "mean": [0.0] * n_joints,
        "scale": finite_or_none(max_delta),
        "low": finite_or_none(low),
        "high": finite_or_none(high),
        "rate_limit": [None] * n_joints,
    }
