"""The transfer summaries of `trajectory_tracking`: `episode_summary` and `battery_summary` are what
`TrajectoryTracking.summarize_episode` and `summarize_battery` return (its figures are
`plugins.tasks.tracking_figures`'). Each episode is judged by the task's rules and by the paper's:
"completed" counts the episodes that ran to the end under the task's `max_position_error` (default
20 m, the authors' code; the battery's "termination_radius_m"), "completed_paper" those that also never
came farther than `PAPER_MAX_POSITION_ERROR` (1 m, the paper's text) from the reference, i.e. that the
paper's rule would not have terminated. "max_position_error" is each episode's largest position error.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from abstractor.contracts.env import Segment
from plugins.tasks.trajectory_tracking_params import TrajectoryTrackingParams

PAPER_MAX_POSITION_ERROR = 1.0
"""The paper's termination radius in m (Sec. "RL Tracking and Terrain-Conditioned Policy Transfer":
"episodes terminate when the position error exceeds 1 m or the roll/pitch bounds are exceeded"; the
authors' code, and this task's default `max_position_error`, use 20 m). Transfer reports
`completed_paper` by it beside `completed` by the task's own radius."""


def episode_summary(
    p: TrajectoryTrackingParams,
    segment: Segment,
    pose_columns: list[int],
    action_repeat: int,
    trace: dict[str, np.ndarray],
    status: str,
) -> dict[str, Any]:
    """The episode's errors by this task's rule and by the paper's; the driven path and the reference.

    Row 0 of the trace (the reset) carries no error; the path is the pose before each policy step.

    Args:
        p: The task's params.
        segment: The reference the episode tracked.
        pose_columns: Columns of x, y, yaw in the `pose` derived entry.
        action_repeat: Model steps per policy step.
        trace: The episode's trace (`Task.summarize_episode`).
        status: How the episode ended (`Task.summarize_episode`).

    Returns:
        "status", "steps" (policy steps), "xy_rmse", "mean_error", "final_error" (m) and "yaw_rmse"
        (rad) of the per-step errors; "max_position_error" (the largest position error to the
        reference over the episode, m; NaN without a step); "completed_paper" (the episode
        completed and its position error never exceeded `PAPER_MAX_POSITION_ERROR`, so the paper's
        1 m termination would not have ended it either; roll and pitch are this task's own rule);
        "path" and "reference" ((x, y) lists).
    """
    errors, yaw = trace["position_error"][1:], trace["yaw_error"][1:]
    e = errors if len(errors) else np.array([math.nan])
    y = yaw if len(yaw) else np.array([math.nan])
    largest = float(e.max())
    x_key, y_key = f"{p.pose}.x", f"{p.pose}.y"
    path = np.stack([trace[x_key][:-1], trace[y_key][:-1]], axis=1) if len(errors) else np.zeros((0, 2))
    columns = pose_columns[:2]
    reference = segment.derived[p.pose][segment.history - 1 :: action_repeat][:, columns]
    return {
        "status": status, "steps": len(errors), "xy_rmse": float(np.sqrt(np.mean(e**2))),
        "mean_error": float(e.mean()), "final_error": float(e[-1]),
        "yaw_rmse": float(np.sqrt(np.mean(y**2))), "max_position_error": largest,
        "completed_paper": status == "completed" and largest <= PAPER_MAX_POSITION_ERROR,
        "path": path.tolist(), "reference": reference.tolist(),
    }  # fmt: skip


def battery_summary(
    p: TrajectoryTrackingParams, episodes: list[dict[str, Any]]
) -> dict[str, dict[str, float]]:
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
            "termination_radius_m": p.max_position_error,
            "median_xy_rmse": float(median),
            "mean_xy_rmse": float(rmse.mean()),
            "iqr_low": float(q1),
            "iqr_high": float(q3),
            "median_yaw_rmse": float(np.median([r["yaw_rmse"] for r in rows])),
            "median_final_error": float(np.median([r["final_error"] for r in rows])),
        }
    return out
