"""Task contract: observation map, reward, termination, reset distribution and action processing.

A task is written once on named channels (`Layout`) and serves both dynamics providers: during
learning the provider is the frozen NRD, in transfer the simulator. It never sees which one it has.

Every task's params include `evaluation: bool` and `seed: int`: the transfer stage builds its
batteries with `evaluation: true` (each env's episode a deterministic function of its index and the
seed) and `seed: <transfer.seed>`.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from abstractor.errors import did_you_mean

if TYPE_CHECKING:
    from abstractor.contracts.env import Layout, Provider, Segment, WarmStart
    from abstractor.contracts.shield import Shield


@dataclass(frozen=True)
class Battery:
    """One evaluation battery of the transfer stage.

    Attributes:
        name: Names the battery in `transfer.json` and the report.
        overrides: Task params merged over the evaluation params for this battery.
        num_envs: Envs (one episode each); None: one per evaluation start (the stage records
            `transfer.references_per_regime` starts per regime).
        regimes: Regimes whose starts it uses; None: the transfer section's.
        shield_overrides: Shield params merged over the spec's shield params for this battery (e.g.
            `{"fallback": "hold"}`: the same policy under another rejection rule), validated by the
            shield plugin's params model; {}: the spec's shield. Needs a shield section.
    """

    name: str
    overrides: dict[str, Any] = field(default_factory=dict)
    num_envs: int | None = None
    regimes: tuple[str, ...] | None = None
    shield_overrides: dict[str, Any] = field(default_factory=dict)


class TaskParams(BaseModel):
    """The params every task has, which the pipeline reads: a task plugin's params model derives from it.

    A task redeclares a field to give it its own default or description.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    action_repeat: int = Field(default=5, ge=1, description="Model steps one policy action is held for.")
    history: int = Field(
        default=10,
        ge=1,
        description="Policy steps of history the task keeps; warm starts cover history × action_repeat samples.",
    )
    reference_s: float = Field(
        default=11.0, gt=0, description="Seconds of each reference segment after its warm-start history."
    )
    seed: int = Field(default=0, description="Seed of the task's generator (resets, goals).")
    evaluation: bool = Field(
        default=False,
        description="Env i starts from segment i mod the number of segments (transfer sets it).",
    )


def unknown_names(param: str, names: Iterable[str], known: Sequence[str], what: str) -> list[tuple[str, str]]:
    """(param, sentence) for each of `names` that is not one of `known` (for `Task.layout_problems`)."""
    return [
        (
            param,
            f"'{name}' names no {what} of this spec{did_you_mean(name, known)} (known: {', '.join(known)})",
        )
        for name in names
        if name not in known
    ]


def missing_names(param: str, names: Iterable[str], given: Iterable[str], what: str) -> list[tuple[str, str]]:
    """(param, sentence) for each of `names` (the spec's channels) that `given` leaves out."""
    listed = set(given)
    return [(param, f"{what} '{name}' needs an entry") for name in names if name not in listed]


def ordered_ranges(param: str, values: dict[str, list[float]], strict: bool) -> dict[str, list[float]]:
    """`values` when each is [low, high] with low < high (`strict`) or low <= high; a pydantic validator's body.

    Raises:
        ValueError: one is not.
    """
    for name, bounds in values.items():
        if len(bounds) != 2 or (bounds[0] >= bounds[1] if strict else bounds[0] > bounds[1]):
            relation = "<" if strict else "<="
            raise ValueError(f"{param} '{name}' must be [low, high] with low {relation} high, got {bounds}")
    return values


def two_pedals(values: list[str]) -> list[str]:
    """`values` when it names two action channels (throttle, braking) or none; a pydantic validator's body.

    Raises:
        ValueError: it names one, or more than two.
    """
    if len(values) not in (0, 2):
        raise ValueError(f"pedals names two action channels (throttle, braking) or none, got {values}")
    return values


def derived_problems(param: str, entry: str, layout: Layout, outputs: Sequence[str]) -> list[tuple[str, str]]:
    """(param, sentence) when derived entry `entry` is missing or lacks one of `outputs`."""
    if entry not in layout.derived:
        return unknown_names(param, [entry], tuple(layout.derived), "derived entry")
    have = layout.derived[entry]
    return [(param, f"derived entry '{entry}' has no output '{o}' (its outputs: {', '.join(have)})")
            for o in outputs if o not in have]  # fmt: skip


def finite_or_none(values: torch.Tensor | Sequence[float]) -> list[float | None]:
    """A row of numbers as a JSON list, None where a value is infinite (an absent bound)."""
    row = values.detach().flatten().tolist() if isinstance(values, torch.Tensor) else list(values)
    return [float(v) if math.isfinite(v) else None for v in row]


class Task(abc.ABC):
    """A batched RL task.

    `Task.__init__` stores its arguments as `self.params`, `self.layout`, `self.segments`,
    `self.num_envs`, `self.dt` and `self.device` (and `self.shield = None`); a subclass calls it
    first, then sets `n_actions`, `n_obs`, `action_repeat` and `max_steps`. `TaskEnv` counts the
    policy steps of each episode and truncates it after `max_steps` (read once, when the env is
    built); `truncated()` can end an episode earlier.

    Args:
        params: The validated params of this task plugin.
        layout: Names of the state, action and derived channels.
        segments: Reference segments / warm-start histories to draw resets from; all share one
            `history` (see `check_segments`).
        num_envs: Batch size.
        dt: Seconds per model step (the spec's `sample_dt`).
        device: Where the buffers live: the NRD's device in learning, the CPU in transfer.

    Attributes:
        n_actions: Width of the policy's action.
        n_obs: Width of the observation.
        action_repeat: Model steps per policy step.
        max_steps: Policy steps before truncation.

    A task that draws random numbers keeps them in ``self.generator`` (a `torch.Generator`):
    `TaskVectorEnv.reset(seed=...)` reseeds it.
    """

    n_actions: int
    n_obs: int
    action_repeat: int
    max_steps: int
    uses_shield: bool = False
    """True when the task applies the shield itself (`attach_shield`); else `TaskEnv` filters its actions."""
    raw_squash: str = "none"
    """"tanh" when `process_action` squashes the raw action with tanh (the gymnasium env then offers the
    bounded box [-1, 1] and passes atanh of it); "none": raw actions are used as they are (unbounded box)."""

    def __init__(
        self,
        params: BaseModel,
        layout: Layout,
        segments: Sequence[Segment],
        num_envs: int,
        dt: float,
        device: torch.device,
    ) -> None:
        self.params = params
        self.layout = layout
        self.segments = segments
        self.num_envs = num_envs
        self.dt = dt
        self.device = device
        self.shield: Shield | None = None

    @abc.abstractmethod
    def reset(self, env_ids: torch.Tensor, provider: Provider) -> WarmStart:
        """Choose how envs `env_ids` (shape (n,)) restart; reset the task's own per-env state.

        With `evaluation: true`, env i must start from segment i mod len(segments): the transfer
        stage labels episode i with segment i's regime, seed and source. The provider is reset from
        the returned warm start right after this call.
        """

    @abc.abstractmethod
    def process_action(self, raw: torch.Tensor) -> torch.Tensor:
        """Map policy outputs (num_envs, n_actions) to model actions (num_envs, n_action)."""

    @abc.abstractmethod
    def observe(self, provider: Provider) -> torch.Tensor:
        """The policy observation. Shape: (num_envs, n_obs)."""

    @abc.abstractmethod
    def reward(self, provider: Provider) -> torch.Tensor:
        """The reward of the last policy step. Shape: (num_envs,)."""

    @abc.abstractmethod
    def terminated(self, provider: Provider) -> torch.Tensor:
        """Bool flags of envs that failed. Shape: (num_envs,)."""

    @classmethod
    def layout_problems(cls, params: BaseModel, layout: Layout) -> list[tuple[str, str]]:
        """What in `params` names a channel or a derived entry that the spec lacks.

        `abstractor spec validate` calls it with the spec's names (`layout.regimes` empty) and reports
        each problem at its param, before anything is collected or trained. Default: none.

        Returns:
            (param name, one sentence) pairs; `unknown_names`, `missing_names` and `derived_problems`
            write them.
        """
        return []

    def observation_layout(self) -> list[tuple[str, int, str]]:
        """The observation's parts in order: (name, width, what it holds and how it is scaled).

        The widths sum to `n_obs`. `abstractor export` writes them into the policy's manifest.
        """
        return [("obs", self.n_obs, "the task's observation (this task does not describe its parts)")]

    def action_processing(self) -> dict[str, Any] | None:
        """How a raw policy output becomes the model's command, as numbers a deployment can apply.

        `abstractor export` writes it into the manifest and checks it against `process_action`. Keys:
        "squash" ("tanh"), "mode" ("absolute": a = clamp(mean + scale·tanh(raw), low, high), then within
        previous ± rate_limit, then clamped again; "incremental": a = clamp(previous + scale·tanh(raw),
        low, high)), "columns" (the command channel each raw output drives), "mean", "scale", "low",
        "high", "rate_limit" (per raw output; None where a bound is absent). None: the task does not
        describe it (the manifest then says so).
        """
        return None

    def after_step(self, provider: Provider) -> None:  # noqa: B027 - optional hook
        """Called once per policy step, after the model steps (advance references, counters)."""

    def truncated(self) -> torch.Tensor:
        """Bool flags of envs that ran out of time or reference. Shape: (num_envs,)."""
        return torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)

    def metrics(self) -> dict[str, torch.Tensor]:
        """Per-env quantities to log (means are logged). Shapes: (num_envs,)."""
        return {}

    def attach_shield(self, shield: Shield) -> None:
        """Give a task that `uses_shield` the spec's shield (filtering, clearance observations)."""
        self.shield = shield

    # ------------------------------------------------------------------ transfer batteries (optional)

    def batteries(self) -> tuple[Battery, ...]:
        """The evaluation batteries the transfer stage runs, each env for one episode.

        The transfer stage calls it on a probe task that, when it `uses_shield`, has the spec's shield
        attached (`self.shield`), so the batteries can depend on the spec's shield params.
        """
        return (Battery("references"),)

    def trace(self, provider: Provider) -> dict[str, torch.Tensor]:
        """Per-env values recorded after the reset and after every policy step of a transfer episode.

        Default: `metrics()` and every derived output, as "<entry>.<output>". Shapes: (num_envs,).
        """
        out = dict(self.metrics())
        for name, outputs in self.layout.derived.items():
            values = provider.derived[name]
            out.update({f"{name}.{o}": values[:, j] for j, o in enumerate(outputs)})
        return out

    def summarize_episode(self, env: int, trace: dict[str, np.ndarray], status: str) -> dict[str, Any]:
        """What one transfer episode of env `env` shows.

        The transfer stage puts "regime", "seed" and "source" (of the env's segment) before the
        returned keys, and stores the result as one episode of the battery in `transfer.json`.

        Args:
            env: The env, which ran segment `env` of the battery.
            trace: Each `trace` key over the episode, float64. Shape: (policy steps + 1,), row 0
                after the reset.
            status: "completed" (truncated), "terminated" (by the task), "failed" or
                "failed: <reason>" (the simulator diverged) or "ended: <reason>" (the simulator
                ended it, e.g. a contact).

        Returns:
            JSON-serializable values; the default: "status", "steps" (policy steps) and the final
            value of every trace key.
        """
        return {"status": status, "steps": len(next(iter(trace.values()))) - 1,
                **{k: float(v[-1]) for k, v in trace.items()}}  # fmt: skip

    def summarize_battery(self, battery: str, episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
        """Rows of the battery's summary table by group (e.g. regime): name → column → value.

        Args:
            battery: The battery's name.
            episodes: Every episode's summary (`summarize_episode` with "regime", "seed", "source").

        Returns:
            The default: one row named after the battery, with "episodes" (their number) and the mean
            of every key whose value in the first episode is a number or a bool ("seed" and
            "steps" included).
        """
        keys = [k for k, v in episodes[0].items() if isinstance(v, int | float)] if episodes else []
        return {
            battery: {
                "episodes": len(episodes),
                **{k: float(np.mean([e[k] for e in episodes])) for k in keys},
            }
        }

    @classmethod
    def figures(
        cls, battery: str, episodes: list[dict[str, Any]], summary: dict[str, dict[str, float]], out: Path
    ) -> list[Path]:
        """Plots of a battery written under `out` (the report directory)."""
        return []
