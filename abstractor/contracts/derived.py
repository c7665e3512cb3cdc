"""Derived-output contract: y = G(z) computed analytically outside the learned model."""

from __future__ import annotations

import abc

import torch
from pydantic import BaseModel


class Derived(abc.ABC):
    """A batched map from the reduced state to derived outputs, stateful where it integrates.

    Args:
        params: The validated params of this derived plugin.
        dt: Seconds between consecutive states.
    """

    def __init__(self, params: BaseModel, dt: float) -> None:
        self.params = params
        self.dt = dt

    @abc.abstractmethod
    def inputs(self) -> tuple[str, ...]:
        """Names of the inputs it needs; a spec maps each to one of its channels."""

    @abc.abstractmethod
    def outputs(self) -> tuple[str, ...]:
        """Names of the outputs, in the order of the last axis of `step`."""

    @abc.abstractmethod
    def reset(self, initial: torch.Tensor) -> None:
        """Start integrating from `initial` outputs. Shape: (batch, n_outputs)."""

    @abc.abstractmethod
    def step(self, z: torch.Tensor) -> torch.Tensor:
        """Advance by one state.

        Args:
            z: Inputs in the order of `inputs()`. Shape: (batch, n_inputs).

        Returns:
            The outputs after this state. Shape: (batch, n_outputs).
        """
