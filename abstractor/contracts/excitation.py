"""Excitation contract: seeded command sequences that drive data collection."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel

from abstractor.contracts.backend import SignalCatalog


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
