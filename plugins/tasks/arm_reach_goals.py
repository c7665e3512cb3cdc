"""The goals of the `arm_reach` task: `draw_goals` draws one goal per env by rejection sampling (a
configuration within the joint limits shrunk by `goal_margin`, placed by the arm's forward kinematics,
kept when its tool point lies at least `goal_min_distance` from the start's and, with a shield, its
clearance exceeds `goal_clearance`; `CANDIDATES` per env and round, at most `MAX_ROUNDS` rounds).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from abstractor.contracts.kit import rejection_sample
from abstractor.contracts.shield import Shield
from plugins.tasks.arm_reach_params import ArmReachParams

CANDIDATES = 32
"""Goal candidates drawn per env and round of the rejection sampler."""
MAX_ROUNDS = 200


def draw_goals(
    p: ArmReachParams,
    start: torch.Tensor,
    lower: torch.Tensor,
    upper: torch.Tensor,
    tool_position: Callable[[torch.Tensor], torch.Tensor],
    shield: Shield | None,
    generators: Sequence[torch.Generator],
    device: torch.device,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One goal per env, by rejection sampling (see the module docstring).

    Args:
        p: The task's params.
        start: The tool position each env starts from (m). Shape: (n, 3).
        lower: Lower joint limits (rad). Shape: (joints,).
        upper: Upper joint limits (rad). Shape: (joints,).
        tool_position: The tool position of configurations (`ArmReach.tool_position`).
        shield: The attached shield, which screens the goals' clearance, or None.
        generators: One generator for all rows, or one per row.
        device: Where the goals go.

    Returns:
        Goal points (m), shape (n, 3), and their configurations (rad), shape (n, joints).

    Raises:
        UsageError: no valid goal after `MAX_ROUNDS` rounds of `CANDIDATES` draws.
    """
    start = start.cpu()
    low = lower.cpu() + p.goal_margin
    span = upper.cpu() - p.goal_margin - low
    j = len(p.q)

    def propose(rows: torch.Tensor, u: torch.Tensor) -> dict[str, torch.Tensor]:
        q = low + u * span
        return {"goal": tool_position(q.reshape(-1, j)).reshape(len(rows), -1, 3), "q": q}

    def accept(rows: torch.Tensor, c: dict[str, torch.Tensor]) -> torch.Tensor:
        ok = torch.linalg.vector_norm(c["goal"] - start[rows, None], dim=-1) >= p.goal_min_distance
        if shield is not None:
            ok &= shield.clearance(c["q"].reshape(-1, j)).reshape(len(rows), -1) > p.goal_clearance
        return ok

    what = "goal (goal_margin, goal_clearance and goal_min_distance leave almost no valid configuration)"
    drawn = rejection_sample(len(start), propose, accept, generators, j, CANDIDATES, MAX_ROUNDS, what)
    return drawn["goal"].to(device), drawn["q"].to(device)
