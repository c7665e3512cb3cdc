"""The task kit: the pieces every task repeats, written once.

- `SegmentBank`: a task's warm-start segments, checked against the layout and stacked into tensors
  once; `warm_start(seg)` is the `WarmStart` a `reset` returns, `draw` picks segments at random.
- `env_generators` and `seed_of`: one generator per env seeded by (battery seed, env), so an
  evaluation goal depends on the env index only.
- `rejection_sample`: draw per-env values (goals and what they were drawn from) from candidates a
  task proposes, keeping the first acceptable one per env.
- Terms in the style of mjlab's reward functions: `action_rate_l2`, `exp_kernel`, `nonfinite_rows`,
  `finite_or_zero`.
- Goal-reach summaries and figures: `reach_episode_summary`, `per_regime_summary`, `reach_paths_figure`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor.contracts.env import Layout, Segment, WarmStart, check_segments
from abstractor.errors import UsageError


@dataclass
class SegmentBank:
    """Warm-start segments as tensors on one device (float64 states and actions).

    Attributes:
        history: The samples of warm-start history every segment shares.
        z: States, the first `length` samples of each segment. Shape: (S, length, n_state).
        a: Actions. Shape: (S, length, n_action).
        derived: Each derived entry's outputs at sample history − 1. Shapes: (S, n_outputs).
        regime: Index into the layout's regimes. Shape: (S,).
        seed: Scene seed. Shape: (S,), int64.
        commands: Each segment's replay commands, or empty when any segment has none.
    """

    history: int
    z: torch.Tensor
    a: torch.Tensor
    derived: dict[str, torch.Tensor]
    regime: torch.Tensor
    seed: torch.Tensor
    commands: list[Any]

    @classmethod
    def build(
        cls,
        segments: Sequence[Segment],
        layout: Layout,
        task: str,
        device: torch.device,
        min_history: int = 2,
        length: int | None = None,
    ) -> SegmentBank:
        """Check `segments` (`check_segments`) and stack their first `length` samples (default: the history).

        Raises:
            UsageError: what `check_segments` raises, or a segment shorter than `length`.
        """
        h = check_segments(segments, layout, task, min_history=min_history)
        n = h if length is None else length
        short = [k for k, s in enumerate(segments) if len(s.z) < n]
        if short:
            raise UsageError(f"{task}: segments {short[:5]} are shorter than the {n} samples it needs")
        commands = [s.commands for s in segments]
        return cls(
            history=h,
            z=torch.stack([torch.as_tensor(s.z[:n]) for s in segments]).double().to(device),
            a=torch.stack([torch.as_tensor(s.a[:n]) for s in segments]).double().to(device),
            derived={
                name: torch.stack([torch.as_tensor(s.derived[name][h - 1]) for s in segments])
                .double()
                .to(device)
                for name in layout.derived
            },
            regime=torch.tensor([layout.regimes.index(s.regime) for s in segments], device=device),
            seed=torch.tensor([s.seed for s in segments], dtype=torch.long, device=device),
            commands=[c for c in commands if c is not None] if all(c is not None for c in commands) else [],
        )

    def __len__(self) -> int:
        return len(self.seed)

    def start_state(self) -> torch.Tensor:
        """Each segment's state at its last history sample. Shape: (S, n_state)."""
        return self.z[:, self.history - 1]

    def draw(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """`n` segment indices drawn uniformly with `generator` (CPU), on the bank's device. Shape: (n,)."""
        return torch.randint(len(self), (n,), generator=generator).to(self.seed.device)

    def warm_start(self, seg: torch.Tensor) -> WarmStart:
        """The warm start of segments `seg` (shape (n,)): their history, derived outputs, regime, seed, commands."""
        h = self.history
        return WarmStart(
            z=self.z[seg, :h],
            a=self.a[seg, :h],
            regime=self.regime[seg],
            derived={name: values[seg] for name, values in self.derived.items()},
            seed=self.seed[seg],
            commands=[self.commands[k] for k in seg.tolist()] if self.commands else [],
        )


def seed_of(seed: int, env: int) -> int:
    """A 63-bit seed for env `env` of battery seed `seed` (numpy's SeedSequence of the pair)."""
    return int(
        np.random.SeedSequence([seed & 0xFFFFFFFF, env]).generate_state(2, np.uint64)[0] >> np.uint64(1)
    )


def env_generators(seed: int, n: int) -> list[torch.Generator]:
    """One CPU generator per env, env i seeded by `seed_of(seed, i)`."""
    return [torch.Generator().manual_seed(seed_of(seed, i)) for i in range(n)]


def rejection_sample(
    n: int,
    propose: Callable[[torch.Tensor, torch.Tensor], dict[str, torch.Tensor]],
    accept: Callable[[torch.Tensor, dict[str, torch.Tensor]], torch.Tensor],
    generators: Sequence[torch.Generator],
    dim: int,
    candidates: int = 16,
    rounds: int = 64,
    what: str = "a value",
) -> dict[str, torch.Tensor]:
    """Per env, the first acceptable candidate: rounds of `candidates` uniform draws until every env has one.

    Args:
        n: Envs to draw for.
        propose: (rows, u) → candidates: `rows` the envs still drawing (shape (m,)), `u` uniform [0, 1)
            numbers (shape (m, candidates, dim)); returns named tensors of shape (m, candidates, …).
        accept: (rows, candidates) → which candidates are acceptable. Shape: (m, candidates), bool.
        generators: One generator shared by all envs, or one per env (the draws of env i use only
            generator i, so they do not depend on the other envs).
        dim: Uniform numbers per candidate.
        candidates: Candidates per env and round.
        rounds: Rounds before giving up.
        what: What is drawn, for the error message.

    Returns:
        Each named tensor of `propose` at the chosen candidate. Shapes: (n, …), on CPU.

    Raises:
        UsageError: some env found no acceptable candidate in `rounds` rounds.
    """
    todo = torch.ones(n, dtype=torch.bool)
    out: dict[str, torch.Tensor] = {}
    for _ in range(rounds):
        rows = todo.nonzero().flatten()
        if len(generators) == 1:
            u = torch.rand(len(rows), candidates, dim, generator=generators[0])
        else:
            u = torch.stack([torch.rand(candidates, dim, generator=generators[int(r)]) for r in rows])
        proposals = propose(rows, u)
        ok = accept(rows, proposals).cpu()
        found = ok.any(dim=1)
        first = ok.float().argmax(dim=1)
        for name, values in proposals.items():
            values = values.cpu()
            if name not in out:
                out[name] = torch.zeros((n, *values.shape[2:]), dtype=values.dtype)
            out[name][rows[found]] = values[found, first[found]]
        todo[rows[found]] = False
        if not todo.any():
            return out
    raise UsageError(f"found no {what} for {int(todo.sum())} of {n} envs in {rounds} rounds of {candidates}")


# ------------------------------------------------------------------------------------------- terms


def action_rate_l2(action: torch.Tensor, previous: torch.Tensor) -> torch.Tensor:
    """‖a_t − a_{t−1}‖². Shapes: (n, m) → (n,)."""
    return ((action - previous) ** 2).sum(dim=1)


def exp_kernel(distance: torch.Tensor, scale: float) -> torch.Tensor:
    """exp(−d / scale): 1 at the goal, flat far away. Shape kept."""
    return torch.exp(-distance / scale)


def nonfinite_rows(*tensors: torch.Tensor) -> torch.Tensor:
    """Rows where any of the (n, …) tensors holds a NaN or an infinity. Shape: (n,), bool."""
    bad = torch.zeros(tensors[0].shape[0], dtype=torch.bool, device=tensors[0].device)
    for t in tensors:
        bad |= ~torch.isfinite(t.reshape(t.shape[0], -1)).all(dim=1)
    return bad


def finite_or_zero(x: torch.Tensor) -> torch.Tensor:
    """`x` with every non-finite entry replaced by 0 (an observation the policy can always read)."""
    return torch.where(torch.isfinite(x), x, torch.zeros_like(x))


# ----------------------------------------------------------------------- goal-reach summaries, figures


def reach_episode_summary(
    distance: np.ndarray, radius: float, step_s: float, path: np.ndarray, goal: Sequence[float]
) -> dict[str, Any]:
    """What every goal-reach episode reports, from its distance trace (entry 0: the start).

    Returns:
        ``steps``, ``reached`` (any step within `radius`), ``final_distance``, ``closest_distance``,
        ``time_to_reach_s`` (None if never reached; `step_s` seconds per policy step), ``path``
        (a list of points) and ``goal``.
    """
    steps = len(distance) - 1
    within = np.flatnonzero(distance[1:] < radius)
    return {
        "steps": steps,
        "reached": bool(len(within)),
        "final_distance": float(distance[-1]),
        "closest_distance": float(distance[1:].min() if steps else distance[0]),
        "time_to_reach_s": float((within[0] + 1) * step_s) if len(within) else None,
        "path": np.asarray(path).tolist(),
        "goal": [float(v) for v in goal],
    }


def per_regime_summary(
    episodes: Sequence[Mapping[str, Any]],
    medians: Sequence[str] = (),
    sums: Sequence[str] = (),
    counts: Sequence[str] = (),
) -> dict[str, dict[str, float]]:
    """Per regime, in the order regimes first appear: ``goals``, ``successes``, ``success_rate``, then the
    median of each key of `medians` (None values left out; NaN when none is left) as ``median_<key>``,
    the sum of each key of `sums` and the number of true values of each key of `counts`."""
    out: dict[str, dict[str, float]] = {}
    for regime in dict.fromkeys(e["regime"] for e in episodes):
        rows = [e for e in episodes if e["regime"] == regime]
        successes = sum(bool(r["success"]) for r in rows)
        summary: dict[str, float] = {
            "goals": len(rows),
            "successes": successes,
            "success_rate": successes / len(rows),
        }
        for key in counts:
            summary[key] = sum(bool(r[key]) for r in rows)
        for key in medians:
            values = [r[key] for r in rows if r[key] is not None]
            summary[f"median_{key}"] = float(np.median(values)) if values else math.nan
        for key in sums:
            summary[key] = sum(r[key] for r in rows)
        out[regime] = summary
    return out


def reach_paths_figure(
    path_png: Path,
    title: str,
    episodes: Sequence[Mapping[str, Any]],
    summary: Mapping[str, Mapping[str, float]],
    views: Sequence[tuple[int, int, str, str]],
    decorate: Callable[[Sequence[Any]], None] | None = None,
    size: tuple[float, float] | None = None,
) -> Path:
    """Paths with their start (dot) and goal (x), success green, failure red, one panel per view.

    Args:
        path_png: The file written.
        title: Panel title prefix; each panel adds its view name and the successes per regime.
        episodes: Episodes with ``path`` (points), ``goal`` and ``success``.
        summary: Per regime ``successes`` and ``goals``.
        views: (i, j, view name, axis names "x (m),z (m)") per panel: coordinates i and j of each point.
        decorate: Called with the axes before the paths are drawn (obstacles, workspace).
        size: Figure size (inches); default 5.5 × 5.5 per panel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(views), figsize=size or (5.5 * len(views), 5.5), squeeze=False)
    panels = list(axes[0])
    if decorate is not None:
        decorate(panels)
    rate = ", ".join(f"{r}: {int(s['successes'])}/{int(s['goals'])}" for r, s in summary.items())
    for ax, (i, j, view, labels) in zip(panels, views, strict=True):
        for e in episodes:
            goal = np.asarray(e["goal"])
            path = np.asarray(e["path"]).reshape(-1, len(goal))
            color = "tab:green" if e["success"] else "tab:red"
            ax.plot(path[:, i], path[:, j], color=color, linewidth=0.8, alpha=0.6)
            ax.plot(path[:1, i], path[:1, j], "o", color="0.4", markersize=2.5)
            ax.plot(goal[i], goal[j], "x", color=color, markersize=5)
        xlabel, ylabel = labels.split(",")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{title} ({view}); {rate}" if view else f"{title}; {rate}")
    fig.tight_layout()
    fig.savefig(path_png, dpi=100)
    plt.close(fig)
    return path_png
