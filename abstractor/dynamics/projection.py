"""Projection P (column selection from the dataset's catalog), context codes and normalization."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from abstractor.data.reader import Dataset
from abstractor.errors import UsageError
from abstractor.spec import AbstractionSpec

STD_FLOOR = 1e-6


@dataclass(frozen=True)
class Projection:
    """Which dataset columns are the state and the action, and the context code of each regime.

    Attributes:
        state_names: Channel names of z, in order.
        state_signals: The catalog signal of each state channel.
        circular: Whether each state channel is unwrapped per episode.
        action_names: Channel names of a, in order.
        action_signals: The command signal of each action channel.
        action_low: Lower bound of each action. Shape: (n_action,).
        action_high: Upper bound of each action.
        context_codes: Regime name -> its context code (concatenated one-hots). Empty codes when the
            spec has no context.
        state_low: Lower bound of each state channel (-inf: none); empty when no channel is bounded.
        state_high: Upper bound of each state channel (inf: none); empty like state_low.
        integrals: (channel, its derivative) index pairs of the channels NRD rollouts integrate instead
            of predicting (`Channel.integral_of`); empty when none is.
    """

    state_names: tuple[str, ...]
    state_signals: tuple[str, ...]
    circular: tuple[bool, ...]
    action_names: tuple[str, ...]
    action_signals: tuple[str, ...]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    context_codes: dict[str, tuple[float, ...]]
    state_low: tuple[float, ...] = ()
    state_high: tuple[float, ...] = ()
    integrals: tuple[tuple[int, int], ...] = ()

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    @property
    def n_action(self) -> int:
        return len(self.action_names)

    @property
    def n_context(self) -> int:
        return len(next(iter(self.context_codes.values()), ()))

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Projection:
        data = json.loads(text)
        for key, value in data.items():
            if isinstance(value, list):
                data[key] = tuple(value)
        data["context_codes"] = {k: tuple(v) for k, v in data["context_codes"].items()}
        data["integrals"] = tuple(tuple(pair) for pair in data.get("integrals", ()))
        return cls(**data)

    @classmethod
    def from_spec(cls, spec: AbstractionSpec, dataset: Dataset) -> Projection:
        """Resolve the spec's channels against the dataset's catalog.

        Raises:
            UsageError: a channel's signal is not in the dataset.
        """
        catalog = dataset.catalog
        for channel in spec.state:
            if channel.signal not in catalog:
                raise UsageError(
                    f"state channel '{channel.name}': the dataset has no signal '{channel.signal}'"
                )
        for act in spec.action:
            if act.signal not in dataset.command_names:
                raise UsageError(f"action channel '{act.name}': the dataset has no command '{act.signal}'")
        circular = tuple(catalog[c.signal].circular if c.circular is None else c.circular for c in spec.state)
        low, high = [], []
        for act in spec.action:
            bounds = act.range or catalog[act.signal].bounds or (-np.inf, np.inf)
            low.append(float(bounds[0]))
            high.append(float(bounds[1]))
        state_low: tuple[float, ...] = ()
        state_high: tuple[float, ...] = ()
        if any(c.bounds is not None for c in spec.state):
            sides = [c.bounds or (None, None) for c in spec.state]
            state_low = tuple(-np.inf if lo is None else float(lo) for lo, _ in sides)
            state_high = tuple(np.inf if hi is None else float(hi) for _, hi in sides)
        codes: dict[str, tuple[float, ...]] = {}
        for name, regime in spec.regimes.items():
            code: list[float] = []
            for var, variable in spec.context.items():
                code += [1.0 if regime.context[var] == value else 0.0 for value in variable.values]
            codes[name] = tuple(code)
        return cls(
            state_names=tuple(c.name for c in spec.state),
            state_signals=tuple(c.signal for c in spec.state),
            circular=circular,
            action_names=tuple(c.name for c in spec.action),
            action_signals=tuple(c.signal for c in spec.action),
            action_low=tuple(low),
            action_high=tuple(high),
            context_codes=codes,
            state_low=state_low,
            state_high=state_high,
            integrals=tuple(
                (i, [c.name for c in spec.state].index(c.integral_of))
                for i, c in enumerate(spec.state)
                if c.integral_of is not None
            ),
        )

    def state_bounds(self, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor] | None:
        """(low, high) of the state channels as float32 tensors, or None when none is bounded."""
        if not self.state_low:
            return None
        low = torch.tensor(self.state_low, dtype=torch.float32, device=device)
        return low, torch.tensor(self.state_high, dtype=torch.float32, device=device)

    def integrate(self, z: torch.Tensor, z_next: torch.Tensor, dt: float) -> torch.Tensor:
        """`z_next` with its integrated channels replaced by the trapezoidal step from `z`.

        x_{t+1} = x_t + dt·(ẋ_t + ẋ_{t+1})/2 for each (x, ẋ) of `integrals`, the rate ẋ_{t+1} taken from
        `z_next`. Shapes: (..., n_state) each; returns `z_next` itself when no channel is integrated.
        """
        if not self.integrals:
            return z_next
        channel, rate = ([pair[k] for pair in self.integrals] for k in (0, 1))
        out = z_next.clone()
        out[..., channel] = z[..., channel] + 0.5 * dt * (z[..., rate] + z_next[..., rate])
        return out

    def project(self, dataset: Dataset, episode_id: int) -> tuple[np.ndarray, np.ndarray]:
        """The state and action series of one episode, circular channels unwrapped.

        Returns:
            z of shape (T, n_state) and a of shape (T, n_action), float32. a[t] is the command
            applied between samples t and t+1.
        """
        signals, commands = dataset.episode(episode_id)
        catalog = dataset.catalog
        z = signals[:, [catalog.index(s) for s in self.state_signals]]
        for j, circ in enumerate(self.circular):
            if circ:
                z[:, j] = np.unwrap(z[:, j])
        a = commands[:, [dataset.command_names.index(s) for s in self.action_signals]]
        return z.astype(np.float32), a.astype(np.float32)


@dataclass(frozen=True)
class Normalization:
    """Per-channel mean and std of states, actions and one-step deltas (training split).

    Also the per-regime delta variance, for domain-rebalanced loss weights.
    """

    state_mean: tuple[float, ...]
    state_std: tuple[float, ...]
    action_mean: tuple[float, ...]
    action_std: tuple[float, ...]
    delta_mean: tuple[float, ...]
    delta_std: tuple[float, ...]
    delta_var_by_regime: dict[str, tuple[float, ...]]

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Normalization:
        data = json.loads(text)
        for key, value in data.items():
            if isinstance(value, list):
                data[key] = tuple(value)
        data["delta_var_by_regime"] = {k: tuple(v) for k, v in data["delta_var_by_regime"].items()}
        return cls(**data)

    def arrays(self) -> dict[str, np.ndarray]:
        """The statistics as float32 arrays (state_mean, state_std, ...)."""
        keys = ("state_mean", "state_std", "action_mean", "action_std", "delta_mean", "delta_std")
        return {key: np.asarray(getattr(self, key), dtype=np.float32) for key in keys}


class _Moments:
    """Streaming sum / sum of squares in float64 (memory independent of the dataset size)."""

    def __init__(self, n: int) -> None:
        self.count = 0
        self.total = np.zeros(n)
        self.squares = np.zeros(n)

    def add(self, x: np.ndarray) -> None:
        x = x.astype(np.float64)
        self.count += len(x)
        self.total += x.sum(axis=0)
        self.squares += (x * x).sum(axis=0)

    def mean(self) -> np.ndarray:
        return self.total / max(self.count, 1)

    def var(self) -> np.ndarray:
        return np.maximum(self.squares / max(self.count, 1) - self.mean() ** 2, 0.0)


def compute_normalization(
    projection: Projection, dataset: Dataset, episode_ids: Iterable[int]
) -> Normalization:
    """Statistics over the given (training) episodes, streamed one episode at a time."""
    state, action, delta = (
        _Moments(projection.n_state),
        _Moments(projection.n_action),
        _Moments(projection.n_state),
    )
    by_regime: dict[str, _Moments] = {}
    for i in episode_ids:
        z, a = projection.project(dataset, i)
        d = z[1:] - z[:-1]
        state.add(z)
        action.add(a[:-1])
        delta.add(d)
        by_regime.setdefault(dataset.episodes[i].regime, _Moments(projection.n_state)).add(d)
    if state.count == 0:
        raise UsageError("no training episodes to compute normalization statistics from")

    def std(m: _Moments) -> tuple[float, ...]:
        return tuple(float(s) for s in np.maximum(np.sqrt(m.var()), STD_FLOOR))

    return Normalization(
        state_mean=tuple(map(float, state.mean())),
        state_std=std(state),
        action_mean=tuple(map(float, action.mean())),
        action_std=std(action),
        delta_mean=tuple(map(float, delta.mean())),
        delta_std=std(delta),
        delta_var_by_regime={r: tuple(map(float, m.var())) for r, m in sorted(by_regime.items())},
    )


def channel_weights(
    mode: str,
    norm: Normalization,
    names: tuple[str, ...],
    explicit: dict[str, float],
    regimes: Iterable[str],
    integrated: Sequence[int] = (),
) -> np.ndarray:
    """Per-channel loss weights w_j, mean 1.

    `equal_domain_combined_std`: w_j = σ_ref,j² / mean_d σ_{j,d}² with σ_ref the pooled delta std, so a
    channel whose variance is dominated by one domain (soil forces) does not dominate the loss. The
    `integrated` channels (rollouts integrate them instead of taking the model's prediction) get 0.
    """
    n = len(names)
    if integrated:
        weights = channel_weights(mode, norm, names, explicit, regimes)
        weights[list(integrated)] = 0.0
        return (weights / weights.mean()).astype(np.float32)
    if mode == "none":
        return np.ones(n, dtype=np.float32)
    if mode == "explicit":
        weights = np.array([explicit.get(name, 1.0) for name in names])
    else:
        per_domain = np.array([norm.delta_var_by_regime[r] for r in regimes if r in norm.delta_var_by_regime])
        ref = np.asarray(norm.delta_std) ** 2
        weights = ref / np.maximum(per_domain.mean(axis=0), STD_FLOOR**2)
    return (weights / weights.mean()).astype(np.float32)
