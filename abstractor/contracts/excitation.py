"""Excitation contract: seeded command sequences that drive data collection."""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel

from abstractor.contracts.backend import SignalCatalog
from abstractor.errors import UsageError


@dataclass(frozen=True)
class Maneuver:
    """One episode's open-loop commands.

    Attributes:
        commands: Command signals in the order of the catalog given to `Excitation.episode`.
            Shape: (n_steps, n_commands).
        family: The maneuver family it was drawn from (stored per episode, used for round-robin
            selection of evaluation episodes).
    """

    commands: np.ndarray
    family: str


class Excitation(abc.ABC):
    """Draws maneuvers; the same generator state always gives the same maneuver.

    Args:
        params: The validated params of this excitation, with the regime's overrides merged in.
    """

    def __init__(self, params: BaseModel) -> None:
        self.params = params

    @abc.abstractmethod
    def families(self) -> tuple[str, ...]:
        """Names of the maneuver families this excitation draws from."""

    @abc.abstractmethod
    def episode(self, rng: np.random.Generator, commands: SignalCatalog, sample_dt: float) -> Maneuver:
        """Draw one maneuver.

        Args:
            rng: The episode's generator (seeded from the episode seed).
            commands: The backend's command signals, with their bounds.
            sample_dt: Seconds between consecutive commands.
        """


# ------------------------------------------------------------------ helpers for excitation plugins


def rate_limit(target: np.ndarray, max_step: float) -> np.ndarray:
    """Follow `target` from 0, changing by at most `max_step` per step. Shape: like `target`."""
    out, value = np.empty_like(target), 0.0
    for i, goal in enumerate(target.tolist()):
        value += min(max(goal - value, -max_step), max_step)
        out[i] = value
    return out


def require_driver(plugin: str, roles: Sequence[str], commands: SignalCatalog, sample_dt: float) -> None:
    """Raise UsageError unless the catalog has the steering, throttle and braking signals and sample_dt > 0."""
    missing = [name for name in roles if name not in commands]
    if missing:
        raise UsageError(
            f"{plugin} needs the command signals {missing}, which the backend lacks "
            f"(its commands: {list(commands.names)}); set the params steering/throttle/braking"
        )
    if sample_dt <= 0:
        raise UsageError(f"{plugin} needs sample_dt > 0, got {sample_dt}")


def command_matrix(
    commands: SignalCatalog,
    columns: Mapping[str, np.ndarray],
    n_steps: int,
    hold: Mapping[str, float] | None = None,
) -> np.ndarray:
    """The commands in catalog order: the given columns, `hold` values for the signals named there, 0
    elsewhere, each clipped to its signal's bounds. Shape: (n_steps, len(commands))."""
    out = np.zeros((n_steps, len(commands)))
    hold = hold or {}
    for j, signal in enumerate(commands):
        if signal.name in columns:
            out[:, j] = columns[signal.name]
        elif signal.name in hold:
            out[:, j] = hold[signal.name]
        if signal.bounds is not None:
            out[:, j] = np.clip(out[:, j], *signal.bounds)
    return out
