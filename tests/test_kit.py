"""The task kit (`abstractor.contracts.kit`, `abstractor.contracts.goal_reach`): the segment bank, per-env
seeding, rejection sampling, terms, the goal-reach task skeleton."""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import pytest
import torch

from abstractor.contracts.env import Layout, Segment
from abstractor.contracts.goal_reach import GoalReachParams, GoalReachTask
from abstractor.contracts.kit import (
    SegmentBank,
    action_rate_l2,
    env_generators,
    finite_or_zero,
    nonfinite_rows,
    per_regime_summary,
    reach_episode_summary,
    rejection_sample,
    seed_of,
)
from abstractor.errors import UsageError

LAYOUT = Layout(("q", "qd"), ("u",), {"tip": ("x", "y")}, ("a", "b"))


def _segments(n: int = 5, history: int = 3, length: int = 4, replay: bool = True) -> list[Segment]:
    g = torch.Generator().manual_seed(0)
    total = history + length
    return [
        Segment(
            regime=("a", "b")[k % 2],
            seed=100 + k,
            history=history,
            z=torch.randn(total, 2, generator=g, dtype=torch.float64),
            a=torch.randn(total, 1, generator=g, dtype=torch.float64),
            derived={"tip": torch.randn(total, 2, generator=g, dtype=torch.float64)},
            commands=torch.full((history - 1, 1), float(k)) if replay else None,
            source=f"segment {k}",
        )
        for k in range(n)
    ]


def test_segment_bank_warm_starts_are_the_segments() -> None:
    segments = _segments()
    bank = SegmentBank.build(segments, LAYOUT, "toy", torch.device("cpu"))
    assert len(bank) == 5 and bank.history == 3 and bank.z.shape == (5, 3, 2)
    seg = torch.tensor([4, 0, 4])
    warm = bank.warm_start(seg)
    for row, k in enumerate(seg.tolist()):
        torch.testing.assert_close(warm.z[row], segments[k].z[:3])
        torch.testing.assert_close(warm.a[row], segments[k].a[:3])
        torch.testing.assert_close(warm.derived["tip"][row], segments[k].derived["tip"][2])
        assert int(warm.regime[row]) == k % 2 and int(warm.seed[row]) == 100 + k
        torch.testing.assert_close(warm.commands[row], segments[k].commands)
    torch.testing.assert_close(bank.start_state(), torch.stack([s.z[2] for s in segments]))
    longer = SegmentBank.build(segments, LAYOUT, "toy", torch.device("cpu"), length=7)
    assert longer.z.shape == (5, 7, 2)
    with pytest.raises(UsageError, match="shorter than the 8 samples"):
        SegmentBank.build(segments, LAYOUT, "toy", torch.device("cpu"), length=8)
    mixed = _segments(replay=False)[:2] + segments[2:]
    assert SegmentBank.build(mixed, LAYOUT, "toy", torch.device("cpu")).warm_start(seg).commands == []
    draws = [SegmentBank.draw(bank, 100, torch.Generator().manual_seed(1)) for _ in range(2)]
    torch.testing.assert_close(draws[0], draws[1])
    assert set(draws[0].tolist()) == set(range(5))


def test_per_env_rejection_sampling_depends_on_the_env_only() -> None:
    """With one generator per env, env i's draw is the same whatever the other envs draw."""

    def propose(rows: torch.Tensor, u: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"goal": u * 2 - 1, "norm": u.norm(dim=-1)}

    def accept(rows: torch.Tensor, c: dict[str, torch.Tensor]) -> torch.Tensor:
        return c["goal"].norm(dim=-1) > 0.9  # most candidates fail: several rounds

    ten = rejection_sample(10, propose, accept, env_generators(7, 10), 3, candidates=2)
    three = rejection_sample(3, propose, accept, env_generators(7, 3), 3, candidates=2)
    torch.testing.assert_close(ten["goal"][:3], three["goal"])
    assert (ten["goal"].norm(dim=-1) > 0.9).all() and ten["norm"].shape == (10,)
    assert seed_of(7, 2) != seed_of(7, 3) and seed_of(7, 2) == seed_of(7, 2)
    with pytest.raises(UsageError, match="found no goal for 4 of 4 envs in 3 rounds"):
        rejection_sample(4, propose, lambda r, c: torch.zeros(len(r), 2, dtype=torch.bool),
                         [torch.Generator()], 3, candidates=2, rounds=3, what="goal")  # fmt: skip


def test_terms_and_summaries() -> None:
    a, b = torch.tensor([[1.0, 2.0], [0.0, 0.0]]), torch.tensor([[0.0, 0.0], [0.0, 1.0]])
    torch.testing.assert_close(action_rate_l2(a, b), torch.tensor([5.0, 1.0]))
    x = torch.tensor([[1.0, float("nan")], [1.0, 2.0], [float("inf"), 0.0]])
    assert nonfinite_rows(x, torch.zeros(3, 1)).tolist() == [True, False, True]
    assert torch.isfinite(finite_or_zero(x)).all() and finite_or_zero(x)[1].tolist() == [1.0, 2.0]
    import numpy as np

    s = reach_episode_summary(np.array([1.0, 0.5, 0.01, 0.2]), 0.05, 0.1, np.zeros((4, 2)), [1, 2])
    assert s["reached"] and s["time_to_reach_s"] == pytest.approx(0.2) and s["closest_distance"] == 0.01
    episodes = [
        {"regime": "a", "success": True, "t": 1.0, "n": 2},
        {"regime": "a", "success": False, "t": None, "n": 1},
    ]
    summary = per_regime_summary(episodes, medians=("t",), sums=("n",))
    assert summary == {"a": {"goals": 2, "successes": 1, "success_rate": 0.5, "median_t": 1.0, "n": 3}}


class _ToyGoalParams(GoalReachParams):
    success_radius: float = 0.1
    max_steps: int = 4


class _ToyReach(GoalReachTask):
    """The `tip` entry brought to goals uniform in [-1, 1]²; the raw action is the whole story."""

    point_name = "tip"

    def __init__(self, params: _ToyGoalParams, segments: list[Segment], num_envs: int) -> None:
        super().__init__(params, LAYOUT, segments, num_envs, 0.1, torch.device("cpu"))
        self.n_actions, self.n_obs, self.action_repeat, self.max_steps = 1, 2, 2, params.max_steps
        self.bank = SegmentBank.build(segments, LAYOUT, "toy", self.device)
        self.start_point = torch.stack([s.derived["tip"][s.history - 1] for s in segments]).float()
        self.init_goals(2, ("x", "y"))

    def point(self, provider: Any) -> torch.Tensor:
        return provider.derived["tip"].float()

    def draw_goals(self, seg: torch.Tensor, generators: Sequence[torch.Generator]) -> dict[str, torch.Tensor]:
        if len(generators) == 1:
            return {"goal": torch.rand(len(seg), 2, generator=generators[0]) * 2 - 1}
        return {"goal": torch.stack([torch.rand(2, generator=g) * 2 - 1 for g in generators])}

    def process_action(self, raw: torch.Tensor) -> torch.Tensor:
        return self.squash(raw)

    def observe(self, provider: Any) -> torch.Tensor:
        return self.goal - self.point(provider)

    def reward(self, provider: Any) -> torch.Tensor:
        return -self.distance

    def terminated(self, provider: Any) -> torch.Tensor:
        return torch.zeros(self.num_envs, dtype=torch.bool)


def test_goal_reach_task_keeps_goals_distances_and_actions() -> None:
    segments = _segments()
    evaluation = [_ToyReach(_ToyGoalParams(evaluation=True, seed=7), segments, n) for n in (3, 6)]
    for task in evaluation:
        warm = task.reset(torch.arange(task.num_envs), SimpleNamespace())
        assert warm.z.shape == (task.num_envs, 3, 2)
        torch.testing.assert_close(task.segment, torch.arange(task.num_envs) % 5)
    # Env i's evaluation goal is a function of (seed, i): the same in a batch of 3 and of 6.
    torch.testing.assert_close(evaluation[1].goal[:3], evaluation[0].goal, rtol=0, atol=0)
    task = evaluation[0]
    torch.testing.assert_close(task.distance, (task.goal - task.start_point[task.segment]).norm(dim=1))
    task.process_action(torch.full((3, 1), 0.5))
    task.process_action(torch.full((3, 1), 2.0))
    torch.testing.assert_close(task.previous, torch.full((3, 1), math.tanh(0.5)))
    torch.testing.assert_close(task.action, torch.full((3, 1), math.tanh(2.0)))
    before = task.distance.clone()
    at_goal = SimpleNamespace(derived={"tip": task.goal.clone()})
    task.after_step(at_goal)
    torch.testing.assert_close(task.progress, before)
    assert task.metrics()["success"].tolist() == [1.0, 1.0, 1.0] and int(task.step_count[0]) == 1
    for _ in range(3):
        task.after_step(at_goal)
    assert task.truncated().all()
    task.reset(torch.tensor([1]), SimpleNamespace())  # zeroes only env 1
    assert (
        task.step_count.tolist() == [4, 0, 4] and task.action[1].item() == 0.0 and task.action[0].item() > 0
    )
    assert [b.name for b in task.batteries()] == ["goals", "hold"]
    assert task.batteries()[1].overrides == {"max_steps": 8}
    trace = {k: v.numpy()[None].repeat(3, axis=0)[:, 0] for k, v in task.trace(at_goal).items()}
    summary = task.summarize_episode(0, trace, "completed")
    assert summary["success"] and summary["reached"] and summary["time_to_reach_s"] == pytest.approx(0.2)
    # Training goals come from one generator seeded by `seed`: the same seed, the same draws.
    first, second = (_ToyReach(_ToyGoalParams(seed=3), segments, 4) for _ in range(2))
    for t in (first, second):
        t.reset(torch.arange(4), SimpleNamespace())
    torch.testing.assert_close(first.goal, second.goal, rtol=0, atol=0)
    torch.testing.assert_close(first.segment, second.segment, rtol=0, atol=0)
