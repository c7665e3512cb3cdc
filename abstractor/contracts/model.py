"""Dynamics-model contract: predicts the normalized state residual at every position.

A model may also stream: advance thousands of sequences by one token per step from a cache instead of
re-running the window (`DynamicsModel.streamer`). Streaming must be exact: the output of a step equals
the output at that position of a full forward pass over every token the sequence has seen since its
reset. Models that cannot stream are run by recomputing their window (`abstractor.dynamics.streaming`).
"""

from __future__ import annotations

import abc
from typing import Any

import torch
from pydantic import BaseModel


class Streamer(abc.ABC):
    """Per-sequence inference state of a model for `batch` sequences advanced in lockstep.

    Attributes:
        batch: Number of sequences.
    """

    batch: int

    @abc.abstractmethod
    def reset(self, ids: torch.Tensor, history: torch.Tensor) -> None:
        """Restart sequences `ids` (shape (n,)) from `history` tokens; the next step's token follows them.

        Args:
            ids: Sequence indices. Shape: (n,).
            history: Normalized tokens, oldest first; may be empty. Shape: (n, h, token_dim).
        """

    @abc.abstractmethod
    def step(self, tokens: torch.Tensor) -> torch.Tensor:
        """Append one token to every sequence and predict there.

        Args:
            tokens: Normalized tokens. Shape: (batch, token_dim).

        Returns:
            Normalized residuals at the appended tokens. Shape: (batch, n_state).
        """


class StreamStep(torch.nn.Module, abc.ABC):
    """One streaming step with its cache as explicit inputs and outputs (what `abstractor export` writes).

    All sequences advance under one step counter `pos`. Sequence b attends to no position older than
    `start[b]`: restarting it at step `pos` is setting `start[b] = pos` (its old cache entries are then
    masked), and warming it up is streaming its history tokens through the step.
    """

    @abc.abstractmethod
    def cache_shape(self, batch: int) -> tuple[int, ...]:
        """The shape of each of the two caches (keys and values) for `batch` sequences; they start as zeros."""

    @abc.abstractmethod
    def forward(
        self,
        tokens: torch.Tensor,
        keys: torch.Tensor,
        values: torch.Tensor,
        pos: torch.Tensor,
        start: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Append one token to every sequence.

        Args:
            tokens: Normalized tokens. Shape: (batch, token_dim).
            keys: The key cache. Shape: `cache_shape(batch)`.
            values: The value cache, same shape.
            pos: The step counter of this token, int64. Shape: (1,).
            start: The first step each sequence may attend to, int64. Shape: (batch,).

        Returns:
            Normalized residuals (batch, n_state), and the updated key and value caches.
        """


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
        """The training window: the length of the token sequences the model is trained on."""

    @property
    def receptive_field(self) -> int | None:
        """Tokens (the current one included) a prediction depends on; None when unbounded.

        Recomputing over the last `receptive_field` tokens reproduces a full forward pass exactly.
        """
        return self.context_length

    @classmethod
    def history_params(cls, history: int) -> dict[str, Any] | None:
        """The params to merge over this model's so that it sees `history` tokens: what the history
        dimension of `abstractor search` writes. None: the model has no history length to change.

        The length a trained model sees is `context_length`.
        """
        return None

    def with_context(self, context: int) -> DynamicsModel | None:
        """A freshly initialized model of this architecture that attends to the last `context` tokens.

        Used by `abstractor bench` to measure cost against context length; None when not meaningful.
        """
        return None

    def streamer(self, batch: int) -> Streamer | None:
        """An exact streaming state for `batch` sequences, or None when the model cannot stream."""
        return None

    def stream_step(self) -> StreamStep | None:
        """The streaming step as a pure function of explicit cache tensors (for ONNX export), or None.

        It computes what `streamer` computes, with no state of its own: see `StreamStep`.
        """
        return None

    @abc.abstractmethod
    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """Predict normalized residuals.

        Args:
            tokens: Shape: (batch, time, token_dim).

        Returns:
            Δz at every position; position t depends only on tokens 0..t. Shape: (batch, time, n_state).
        """
