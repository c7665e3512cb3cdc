"""Dynamics-model contract: predicts the normalized state residual at every position."""

from __future__ import annotations

import abc

import torch
from pydantic import BaseModel


class DynamicsModel(torch.nn.Module, abc.ABC):
    """A causal sequence model over tokens [z, a, c].

    Args:
        params: The validated params of this model plugin.
        n_state: Dimension of the reduced state z.
        n_action: Dimension of the action a.
        n_context: Dimension of the context code c.
    """

    def __init__(self, params: BaseModel, n_state: int, n_action: int, n_context: int) -> None:
        super().__init__()
        self.params = params
        self.n_state = n_state
        self.n_action = n_action
        self.n_context = n_context

    @property
    def token_dim(self) -> int:
        """Width of one token: n_state + n_action + n_context."""
        return self.n_state + self.n_action + self.n_context

    @property
    @abc.abstractmethod
    def context_length(self) -> int:
        """The number of past tokens a prediction may depend on."""

    @abc.abstractmethod
    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """Predict normalized residuals.

        Args:
            tokens: Shape: (batch, time, token_dim).

        Returns:
            Δz at every position; position t depends only on tokens 0..t. Shape: (batch, time, n_state).
        """
