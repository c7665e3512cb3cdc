"""`planar_goal_reach` judged by the paper's definitions beside its own (issue 18).

Every episode carries the task's own verdict (`success`), the paper's (`success_paper`: within 0.75 m at
any speed) and the stop rule's (`success_stop`: within 0.75 m below the stop speed); the transfer runs the
figure-8 at the spec's size and at the paper's ±30 m (`figure8_paper`). Traces are fed as data where the
arithmetic is the point, and driven on the kinematic vehicle where the course is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from abstractor.spec import load_spec
from plugins.tasks.planar_goal_reach import PlanarGoalReach
from plugins.tasks.planar_goal_reach_params import FIGURE8_WAYPOINTS, figure8_waypoints
from plugins.tasks.planar_goal_reach_report import PAPER_FIGURE8_HALF_WIDTH, PAPER_SUCCESS_RADIUS, STOP_SPEED
from tests.conftest import ROOT
from tests.plugins.test_planar_goal_reach import PARAMS, drive, make_task
from tests.plugins.test_trajectory_tracking import DT

STEP_S = DT * PARAMS["action_repeat"]  # seconds per policy step
GOAL = 10.0  # the goal of the hand-made traces: (10, 0)


def straight_trace(x: list[float], speed: list[float], arrived_at: int | None = None) -> dict[str, Any]:
    """A trace along the x axis towards the goal (10, 0), the task's own arrival from row `arrived_at` on."""
    n = len(x)
    arrived = np.zeros(n)
    if arrived_at is not None:
        arrived[arrived_at:] = 1.0
    xs = np.array(x, dtype=np.float64)
    return {"distance": np.abs(GOAL - xs), "arrived": arrived, "waypoints": arrived.copy(), "x": xs,
            "y": np.zeros(n), "yaw": np.zeros(n), "speed": np.array(speed, dtype=np.float64),
            "goal_x": np.full(n, GOAL), "goal_y": np.zeros(n)}  # fmt: skip


# Through the goal at 4 m/s (0.5 m at row 2); stopping 0.7 m short at 0.5 m/s (row 3); 0.76 m short.
PASS_THROUGH = straight_trace([0.0, 5.0, 9.5, 12.0, 16.0], [0.0, 4.0, 4.0, 4.0, 4.0])
STOP_AT_EDGE = straight_trace([0.0, 5.0, 9.0, 9.3], [0.0, 4.0, 2.0, 0.5], arrived_at=3)
NEAR_MISS = straight_trace([0.0, 5.0, 9.2, 9.24], [0.0, 4.0, 1.0, 0.2])


def test_the_rules_are_the_paper_and_the_spec() -> None:
    assert PAPER_SUCCESS_RADIUS == 0.75 and PAPER_FIGURE8_HALF_WIDTH == 30.0
    # STOP_SPEED is the default profile's arrival rule: a change of one must show in the other.
    default = load_spec(ROOT / "specs" / "tracked_vehicle.yaml").model_dump()["task"]["params"]
    assert default["stop_speed"] == STOP_SPEED == 1.0


def test_episodes_judged_by_three_rules_and_counted_per_regime() -> None:
    task = make_task(num_envs=3, evaluation=True, stop_speed=1.0)
    episodes = [
        {"regime": "flat", **task.summarize_episode(i, trace, "completed")}
        for i, trace in enumerate([PASS_THROUGH, STOP_AT_EDGE, NEAR_MISS])
    ]
    verdicts = [(e["success"], e["success_paper"], e["success_stop"]) for e in episodes]
    assert verdicts == [(False, True, False), (True, True, True), (False, False, False)]
    assert episodes[0]["time_to_success_paper"] == pytest.approx(2 * STEP_S)  # the first entry, not the last
    assert episodes[1]["time_to_success_paper"] == pytest.approx(3 * STEP_S)
    assert episodes[2]["time_to_success_paper"] is None
    assert episodes[2]["closest_approach"] == pytest.approx(0.76)
    assert [e["waypoints_paper"] for e in episodes] == [1, 1, 0]
    assert episodes[0]["closest_approach_per_goal"] == [pytest.approx(0.5)]
    row = task.summarize_battery("goals", episodes)["flat"]
    assert (row["goals"], row["successes"], row["successes_paper"], row["successes_stop"]) == (3, 1, 2, 1)
    assert row["median_time_to_success_paper"] == pytest.approx(2.5 * STEP_S)
    assert row["median_time_to_success"] == pytest.approx(3 * STEP_S)  # the task's own column is unchanged
    assert "course_x_m" not in row  # a random course has no extent


def test_the_stop_speed_is_the_tasks_and_the_radius_the_papers() -> None:
    strict, paper_rule = make_task(num_envs=1, stop_speed=0.3), make_task(num_envs=1, stop_speed=None)
    # Stopping at 0.5 m/s is a stop below the default 1 m/s but not below a task's own 0.3 m/s.
    assert not strict.verdicts(STOP_AT_EDGE)["success_stop"]
    assert paper_rule.verdicts(STOP_AT_EDGE)["success_stop"]
    # The paper's 0.75 m holds whatever the task's own success radius is.
    tight = make_task(num_envs=1, success_radius=0.3)
    assert tight.verdicts(STOP_AT_EDGE)["success_paper"] and not tight.verdicts(NEAR_MISS)["success_paper"]


def test_every_transfer_runs_both_figure8_batteries() -> None:
    task = make_task(num_envs=1, figure8_size=20.0)
    batteries = {b.name: b for b in task.batteries()}
    assert list(batteries) == ["goals", "figure8", "figure8_paper"]
    ours, paper = batteries["figure8"], batteries["figure8_paper"]
    assert ours.num_envs == paper.num_envs == 1 and ours.regimes == paper.regimes
    assert "figure8_size" not in ours.overrides  # the spec's size
    assert paper.overrides == {**ours.overrides, "figure8_size": PAPER_FIGURE8_HALF_WIDTH}
    course = figure8_waypoints(paper.overrides["figure8_size"]).numpy()
    assert np.abs(course).max(axis=0) == pytest.approx([30.0, 15.0])  # ±30 m in x, ±15 m in y
    assert np.allclose(course[[3, 7]], 0.0, atol=1e-12)  # waypoints 4 and 8 return through the start


def test_the_paper_figure8_is_driven_and_scored(tmp_path: Path) -> None:
    battery = next(b for b in make_task(num_envs=1).batteries() if b.name == "figure8_paper")
    # As the transfer builds it: the evaluation params with the battery's overrides merged over them.
    task = make_task(num_envs=1, evaluation=True, stop_speed=1.0, **{**battery.overrides, "max_steps": 4000})
    trace = drive(task)
    episode = {"regime": "flat", **task.summarize_episode(0, trace, "terminated")}
    assert episode["success"] and episode["waypoints"] == FIGURE8_WAYPOINTS
    # Each waypoint was entered while it was the goal: the distance at the step that reached it is recomputed
    # to that waypoint (the task's own trace has moved on to the next one there).
    per_goal = episode["closest_approach_per_goal"]
    assert len(per_goal) == FIGURE8_WAYPOINTS and max(per_goal) < PAPER_SUCCESS_RADIUS, per_goal
    assert episode["success_paper"] and episode["waypoints_paper"] == FIGURE8_WAYPOINTS
    assert episode["time_to_success_paper"] == pytest.approx(episode["time_to_success"])
    assert np.abs(np.array(episode["goals"])).max(axis=0) == pytest.approx([30.0, 15.0])
    row = task.summarize_battery("figure8_paper", [episode])["flat"]
    assert row["waypoints"] == row["waypoints_paper"] == FIGURE8_WAYPOINTS
    assert (row["course_x_m"], row["course_y_m"]) == (30.0, 15.0)
    (png,) = PlanarGoalReach.figures("figure8_paper", [episode], {"flat": row}, tmp_path)
    assert png.name == "transfer_figure8_paper_paths.png" and png.stat().st_size > 0
