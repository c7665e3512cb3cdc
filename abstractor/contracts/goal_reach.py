"""`GoalReachTask`: the skeleton of a task that brings one point of the robot (a fingertip, a tool, a
body) to a goal and holds it there, written once.

It keeps, per env, the goal, the segment the episode started from, the policy step count, the point's
distance to the goal and its decrease over the last step, and the policy's squashed action and the one
before it (`squash`: tanh of the raw action); draws training goals from one generator
seeded by `seed` and, with `evaluation: true`, env i's goal from a generator seeded by (seed, i)
alone, for every battery alike; counts steps, truncates at `max_steps`, reports ``distance`` and
``success`` (within `success_radius`) as metrics, and offers the ``goals`` and ``hold`` (twice
`max_steps`) batteries with their traces and episode summaries. A subclass says where the point is
(`point`), where it starts in each segment (`start_point`) and how goals are drawn (`draw_goals`),
and adds its action map, observation, reward and terminations.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from pydantic import Field

from abstractor.contracts.env import Provider, WarmStart
from abstractor.contracts.kit import SegmentBank, env_generators, reach_episode_summary
from abstractor.contracts.task import Battery, Task, TaskParams
from abstractor.errors import UsageError


class GoalReachParams(TaskParams):
    """What `GoalReachTask` reads besides the subclass's own params: the seed and the evaluation mode,
    with `success_radius` and `max_steps`, which each task declares with its own defaults."""

    seed: int = Field(default=0, description="Seed of the segment and goal draws.")
    evaluation: bool = Field(
        default=False,
        description="Env i starts from segment i mod len(segments), its goal a function of (seed, i) only.",
    )


class GoalReachTask(Task):
    """A point brought to a goal (see the module docstring). A subclass calls `Task.__init__`, builds its
    `bank` and `start_point`, then `init_goals(dim, axes)` before the first reset.

    Attributes:
        bank: The warm-start segments (`SegmentBank`).
        start_point: The point at each segment's start state. Shape: (segments, dim).
        goal: Each env's goal. Shape: (num_envs, dim).
        segment, step_count: Each env's segment and policy steps so far. Shape: (num_envs,).
        distance, progress: The point's distance to the goal after the last step, and its decrease over
            that step. Shape: (num_envs,).
        action, previous: tanh of the policy's last raw action, and of the one before it; zero after a
            reset. Shape: (num_envs, n_actions).
        axes: Names of the point's coordinates in traces (``goal_<axis>``, ``<point_name>_<axis>``).
        point_name: The point's name in traces.
    """

    bank: SegmentBank
    start_point: torch.Tensor
    point_name: str = "point"
    raw_squash = "tanh"

    def init_goals(self, dim: int, axes: Sequence[str]) -> None:
        """Allocate the per-env buffers (the actions `n_actions` wide) and the generator (seeded by the
        params' `seed`)."""
        n, dev = self.num_envs, self.device
        self.action = torch.zeros(n, self.n_actions, device=dev)
        self.previous = torch.zeros(n, self.n_actions, device=dev)
        self.axes = tuple(axes)
        self.generator = torch.Generator().manual_seed(self.params.seed)  # type: ignore[attr-defined]
        self.goal = torch.zeros(n, dim, device=dev)
        self.segment = torch.zeros(n, dtype=torch.long, device=dev)
        self.step_count = torch.zeros(n, dtype=torch.long, device=dev)
        self.distance = torch.zeros(n, device=dev)
        self.progress = torch.zeros(n, device=dev)
        self._evaluation_goals: dict[str, torch.Tensor] | None = None

    @abc.abstractmethod
    def point(self, provider: Provider) -> torch.Tensor:
        """The point that reaches, now. Shape: (num_envs, dim), float32 on the task's device."""

    @abc.abstractmethod
    def draw_goals(self, seg: torch.Tensor, generators: Sequence[torch.Generator]) -> dict[str, torch.Tensor]:
        """Goals for envs starting from segments `seg` (shape (n,)): ``goal`` (n, dim), and whatever else
        the task draws with it (each (n, ...)); one generator for all, or one per env."""

    def evaluation_goals(self) -> dict[str, torch.Tensor]:
        """`draw_goals` for every env in evaluation mode, drawn once, env i's from (seed, i) alone."""
        if self._evaluation_goals is None:
            seg = torch.arange(self.num_envs, device=self.device) % len(self.segments)
            seed = self.params.seed  # type: ignore[attr-defined]
            self._evaluation_goals = self.draw_goals(seg, env_generators(seed, self.num_envs))
        return self._evaluation_goals

    def reset_goals(self, env_ids: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Pick each env's segment and goal and zero its counters; the segments and everything drawn."""
        ids = env_ids.to(self.device, torch.long)
        if self.params.evaluation:  # type: ignore[attr-defined]
            seg = ids % len(self.segments)
            drawn = {name: values[ids] for name, values in self.evaluation_goals().items()}
        else:
            seg = self.bank.draw(len(ids), self.generator)
            drawn = self.draw_goals(seg, [self.generator])
        self.goal[ids] = drawn["goal"].to(self.goal)
        self.segment[ids] = seg
        self.step_count[ids] = 0
        self.action[ids] = 0.0
        self.previous[ids] = 0.0
        self.distance[ids] = torch.linalg.vector_norm(self.goal[ids] - self.start_point[seg], dim=1)
        self.progress[ids] = 0.0
        return seg, drawn

    def reset(self, env_ids: torch.Tensor, provider: Provider) -> WarmStart:
        """Draw a segment and a goal per env in `env_ids` (shape (n,)); the segment's warm start."""
        seg, _ = self.reset_goals(env_ids)
        return self.bank.warm_start(seg)

    def squash(self, raw: torch.Tensor) -> torch.Tensor:
        """tanh(raw) as the new `action`, the old one kept as `previous`. Shape: (num_envs, n_actions)."""
        action = torch.tanh(raw.to(self.device, torch.float32))
        self.previous.copy_(self.action)
        self.action.copy_(action)
        return action

    def after_step(self, provider: Provider) -> None:
        """Count the step; the point's distance to the goal and its decrease."""
        self.step_count += 1
        distance = torch.linalg.vector_norm(self.goal - self.point(provider), dim=1)
        self.progress.copy_(self.distance - distance)
        self.distance.copy_(distance)

    def truncated(self) -> torch.Tensor:
        """`max_steps` policy steps have passed. Shape: (num_envs,)."""
        return self.step_count >= self.max_steps

    def metrics(self) -> dict[str, torch.Tensor]:
        """ "distance" (m) and "success" (0/1, within success_radius). Shapes: (num_envs,)."""
        radius = self.params.success_radius  # type: ignore[attr-defined]
        return {"distance": self.distance.clone(), "success": (self.distance < radius).float()}

    def batteries(self) -> tuple[Battery, ...]:
        """``goals``, and ``hold``: the same starts and goals for twice `max_steps`."""
        return (Battery("goals"), Battery("hold", overrides={"max_steps": 2 * self.max_steps}))

    def trace(self, provider: Provider) -> dict[str, torch.Tensor]:
        """Distance, goal and point, one entry per axis: ``goal_<axis>``, ``<point_name>_<axis>``."""
        point = self.point(provider)
        return {
            "distance": torch.linalg.vector_norm(self.goal - point, dim=1),
            **{f"goal_{a}": self.goal[:, k] for k, a in enumerate(self.axes)},
            **{f"{self.point_name}_{a}": point[:, k] for k, a in enumerate(self.axes)},
        }

    def summarize_episode(self, env: int, trace: dict[str, np.ndarray], status: str) -> dict[str, Any]:
        """Status, success (completed, ending within `success_radius`) and `reach_episode_summary`."""
        distance, radius = trace["distance"], self.params.success_radius  # type: ignore[attr-defined]
        path = np.stack([trace[f"{self.point_name}_{a}"] for a in self.axes], axis=1)
        goal = [trace[f"goal_{a}"][0] for a in self.axes]
        return {
            "status": status,
            "success": bool(status == "completed" and distance[-1] < radius),
            **reach_episode_summary(distance, radius, self.dt * self.action_repeat, path, goal),
        }


def optional_signal(provider: Provider, name: str | None) -> torch.Tensor | None:
    """The provider's signal `name`, or None when there is none (no name, an NRD, or a backend without it)."""
    if name is None:
        return None
    try:
        return provider.signal(name)
    except UsageError:
        return None
