"""The transfer of the `planar_goal_reach` task: its batteries (`transfer_batteries`), what one episode and
one battery show (`episode_summary`, `episode_verdicts`, `battery_summary`) and the paths figure
(`paths_figure`), which `PlanarGoalReach.batteries`, `summarize_episode`, `verdicts`, `summarize_battery`
and `figures` return. Beside the task's own `success` (its arrival rule: `success_radius`, `stop_speed`)
every episode is judged by two fixed rules on its recorded trace, whatever the task's params:
`success_paper` (the paper's: within 0.75 m at any speed, `PAPER_SUCCESS_RADIUS`; the paper's episode
ends at that first entry) and `success_stop` (within 0.75 m below `STOP_SPEED`, or below the task's
`stop_speed` when it has one), so a policy trained with either rule is scored by both. On a course,
the waypoints before the last are passed through at any speed under every rule.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from abstractor.contracts.task import Battery
from plugins.tasks.planar_goal_reach_params import FIGURE8_WAYPOINTS, PlanarGoalReachParams

PAPER_SUCCESS_RADIUS = 0.75
"""The paper's success tolerance (m): a goal is reached at the first entry within it, at any speed (NRD paper
Sec. 5.4.1, reward term b·1[d < 0.75] and Table tab:tracked-arm-ppo "Success tolerance 0.75 m"; Sec. 5.5:
"100/100 goals within 0.75 m", the policy "stops on entering the goal region")."""

STOP_SPEED = 1.0
"""Speed (m/s) below which an entry within `PAPER_SUCCESS_RADIUS` counts as a stop for `success_stop` when the
task has no `stop_speed` of its own: the default profile's `task.params.stop_speed` in specs/tracked_vehicle.yaml."""

PAPER_FIGURE8_HALF_WIDTH = 30.0
"""Half-width A (m) of the `figure8_paper` battery: the paper's figure-8 route "spanning ±30 m" (App. G, Chrono
Policy Evaluation for Tracked Vehicle and Robot Arm); y spans ±A/2 on the lemniscate."""


def transfer_batteries(max_steps: int) -> tuple[Battery, ...]:
    """`goals`: one random goal per start; `figure8` and `figure8_paper`: the chained figure-8 course from
    the first start, at the spec's `figure8_size` and at the paper's ±30 m (`PAPER_FIGURE8_HALF_WIDTH`).

    Args:
        max_steps: The task's `max_steps`; a course gets half of it per waypoint.
    """
    course = {"course": "figure8", "max_steps": FIGURE8_WAYPOINTS * max(max_steps // 2, 1)}
    paper = {**course, "figure8_size": PAPER_FIGURE8_HALF_WIDTH}
    return (
        Battery("goals"),
        Battery("figure8", course, num_envs=1),
        Battery("figure8_paper", paper, num_envs=1),
    )


def episode_summary(
    p: PlanarGoalReachParams, dt: float, action_repeat: int, trace: dict[str, np.ndarray], status: str
) -> dict[str, Any]:
    """Success, closest approach, final distance and speed, time to success, path efficiency, the path;
    the paper's and the stop rule's verdicts (`episode_verdicts`).

    Args:
        p: The task's params.
        dt: Seconds per model step.
        action_repeat: Model steps per policy step.
        trace: The episode's trace (`PlanarGoalReach.trace`).
        status: How the episode ended (`Task.summarize_episode`).
    """
    arrived = bool(trace["arrived"][-1] > 0)
    steps = len(trace["distance"]) - 1
    path = np.stack([trace["x"], trace["y"]], axis=1)
    first = int(np.argmax(trace["arrived"] > 0)) if arrived else steps
    driven = float(np.linalg.norm(np.diff(path[: first + 1], axis=0), axis=1).sum())
    goals = np.stack([trace["goal_x"], trace["goal_y"]], axis=1)
    if p.course == "figure8":
        straight = float(
            np.linalg.norm(np.diff(np.concatenate([path[:1], _unique_rows(goals)]), axis=0), axis=1).sum()
        )
    else:
        straight = float(np.linalg.norm(goals[0] - path[0]))
    step_s = dt * action_repeat
    return {
        "status": status,
        "steps": steps,
        "success": arrived,
        "waypoints": int(trace["waypoints"][-1]),
        "closest_approach": float(np.min(trace["distance"])),
        "final_distance": float(trace["distance"][-1]),
        "final_speed": float(trace["speed"][-1]),
        "time_to_success": first * step_s if arrived else None,
        "path_efficiency": straight / driven if arrived and driven > 0 else None,
        **episode_verdicts(p, dt, action_repeat, trace),
        "path": path.tolist(),
        "goals": _unique_rows(goals).tolist(),
    }


def episode_verdicts(
    p: PlanarGoalReachParams, dt: float, action_repeat: int, trace: dict[str, np.ndarray]
) -> dict[str, Any]:
    """One episode judged by the paper's rule and by the stop rule, from its trace alone.

    A goal is entered at a policy step when the pose after it lies within `PAPER_SUCCESS_RADIUS` of the
    goal in effect during the step; it is entered slowly when the speed is also below the stop speed
    (the task's `stop_speed`, else `STOP_SPEED`). The course's goals are the ones the episode visited.

    Args:
        p: The task's params.
        dt: Seconds per model step.
        action_repeat: Model steps per policy step.
        trace: The episode's trace (`PlanarGoalReach.trace`).

    Returns:
        "success_paper": every goal entered, in order (the last at any speed); "success_stop": the same
        with the last goal entered slowly; "time_to_success_paper": seconds to the first entry of the
        last goal (None without one); "waypoints_paper": goals entered in order; "closest_approach_per_goal":
        the closest approach (m) to each visited goal while it was the goal.
    """
    distance, leg = _leg_distances(trace)
    goals = FIGURE8_WAYPOINTS if p.course == "figure8" else 1
    inside = distance < PAPER_SUCCESS_RADIUS
    inside[0] = False  # row 0 is the reset: a goal is judged after a step
    slow = np.asarray(trace["speed"]) < (p.stop_speed if p.stop_speed is not None else STOP_SPEED)
    visited = int(leg[-1]) + 1
    entered = [bool(inside[leg == j].any()) for j in range(visited)]
    in_order = next((j for j, hit in enumerate(entered) if not hit), visited)
    last = inside & (leg == goals - 1)
    first = int(np.argmax(last)) if last.any() else None
    return {
        "success_paper": in_order >= goals,
        "success_stop": in_order >= goals and bool((last & slow).any()),
        "time_to_success_paper": first * dt * action_repeat if first is not None else None,
        "waypoints_paper": in_order,
        "closest_approach_per_goal": [float(np.min(distance[leg == j])) for j in range(visited)],
    }


def battery_summary(p: PlanarGoalReachParams, episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per regime: goals, successes by the task's rule, the paper's (`successes_paper`, within 0.75 m at
    any speed) and the stop rule (`successes_stop`), within 0.3 m, median closest approach, times to
    success (the task's and the paper's), efficiency, waypoints reached (the task's and the paper's);
    on a course also its extent (`course_x_m`, `course_y_m`: ±half-widths)."""
    out: dict[str, dict[str, float]] = {}
    for regime in dict.fromkeys(e["regime"] for e in episodes):
        rows = [e for e in episodes if e["regime"] == regime]
        times = [r["time_to_success"] for r in rows]
        out[regime] = {
            **_paper_columns(rows),
            "goals": len(rows),
            "successes": sum(r["success"] for r in rows),
            "within_0.3m": sum(r["success"] and r["final_distance"] < 0.3 for r in rows),
            "median_closest_approach": float(np.median([r["closest_approach"] for r in rows])),
            "median_final_distance": float(np.median([r["final_distance"] for r in rows])),
            "median_time_to_success": _median(times),
            "median_path_efficiency": _median([r["path_efficiency"] for r in rows]),
            "waypoints": float(np.mean([r["waypoints"] for r in rows])),
            "waypoints_paper": float(np.mean([r["waypoints_paper"] for r in rows])),
        }
        if p.course == "figure8":
            size = p.figure8_size
            out[regime].update({"course_x_m": size, "course_y_m": size / 2})
    return out


def paths_figure(battery: str, episodes: list[dict[str, Any]], out: Path) -> list[Path]:
    """Every driven path from its start (goals as crosses; success solid, failure dotted)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    for e in episodes:
        path, goals = np.array(e["path"]), np.array(e["goals"])
        origin = path[0]
        color = "#2a7" if e["success"] else "#c33"
        ax.plot(path[:, 0] - origin[0], path[:, 1] - origin[1], "-" if e["success"] else ":", color=color,
                linewidth=0.9, alpha=0.8)  # fmt: skip
        ax.plot(goals[:, 0] - origin[0], goals[:, 1] - origin[1], "x", color="k", markersize=5)
        if battery.startswith("figure8"):
            for k, g in enumerate(goals):
                ax.annotate(str(k + 1), (g[0] - origin[0], g[1] - origin[1]), fontsize=8)
    ok = sum(e["success"] for e in episodes)
    ax.set_title(f"{battery}: {ok}/{len(episodes)} reached (paths from each start, goals ×)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x from the start (m)")
    ax.set_ylabel("y from the start (m)")
    fig.tight_layout()
    path_png = out / f"transfer_{battery}_paths.png"
    fig.savefig(path_png, dpi=100)
    plt.close(fig)
    return [path_png]


def _paper_columns(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Episodes counted by the paper's rule and the stop rule, and the paper's median time to success."""
    return {
        "successes_paper": sum(r["success_paper"] for r in rows),
        "successes_stop": sum(r["success_stop"] for r in rows),
        "median_time_to_success_paper": _median([r["time_to_success_paper"] for r in rows]),
    }


def _leg_distances(trace: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per trace row: the distance (m) to the goal in effect during the step that led to it, and that goal's
    index among the goals the episode visited. Shapes: (rows,).

    The task moves the goal on in the step that reaches a waypoint, so at such a row the trace's distance is
    to the next goal; the distance to the reached one is recomputed there from the pose.
    """
    goals = np.stack([trace["goal_x"], trace["goal_y"]], axis=1)
    changed = np.r_[False, np.any(np.diff(goals, axis=0) != 0, axis=1)]
    leg = np.r_[0, np.cumsum(changed)[:-1]]
    distance = np.array(trace["distance"], dtype=np.float64)
    before = goals[np.maximum(np.arange(len(goals)) - 1, 0)]
    distance[changed] = np.hypot(*(np.stack([trace["x"], trace["y"]], axis=1) - before)[changed].T)
    return distance, leg


def _unique_rows(rows: np.ndarray) -> np.ndarray:
    """Consecutive distinct rows of `rows` (the sequence of goals an episode visited). Shape: (k, 2)."""
    keep = np.ones(len(rows), dtype=bool)
    keep[1:] = np.any(np.diff(rows, axis=0) != 0, axis=1)
    return rows[keep]


def _median(values: list[float | None]) -> float:
    """Median of the values that are set; NaN when none is."""
    present = [v for v in values if v is not None]
    return float(np.median(present)) if present else math.nan
