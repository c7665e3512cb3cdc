"""A windowed MLP baseline: Δz_t from the flattened last `history` tokens."""

from __future__ import annotations

import itertools
from typing import Any

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn
from torch.nn import functional as F

from abstractor import registry as reg
from abstractor.contracts.model import DynamicsModel
from plugins.models.transformer import parameter_groups


class WindowMLPParams(BaseModel):
    """Params of `mlp_window`."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    history: int = Field(default=8, ge=1, description="Tokens t-history+1..t seen by the prediction at t.")
    hidden: int = Field(default=256, ge=1, description="Width of every hidden layer.")
    layers: int = Field(default=3, ge=1, description="Number of hidden Linear → GELU layers.")


@reg.models.register("mlp_window", params=WindowMLPParams)
class WindowMLP(DynamicsModel):
    """MLP baseline over a sliding window of the last `history` tokens (zero-padded at the start).

    Every position is computed at once: the sequence is left-padded with history-1 zero tokens and
    unfolded into overlapping causal windows, so position t sees tokens t-history+1..t only.
    """

    params: WindowMLPParams

    def __init__(self, params: WindowMLPParams, n_state: int, n_action: int, n_context: int) -> None:
        super().__init__(params, n_state, n_action, n_context)
        p = params
        widths = [p.history * self.token_dim] + [p.hidden] * p.layers
        hidden: list[nn.Module] = []
        for width_in, width_out in itertools.pairwise(widths):
            hidden += [nn.Linear(width_in, width_out), nn.GELU()]
        self.net = nn.Sequential(*hidden, nn.Linear(widths[-1], n_state))

    @property
    def context_length(self) -> int:
        return self.params.history

    @classmethod
    def history_params(cls, history: int) -> dict[str, Any]:
        """The window `history`."""
        return {"history": history}

    def with_context(self, context: int) -> WindowMLP:
        """Same widths over the last `context` tokens."""
        params = WindowMLPParams.model_validate({**self.params.model_dump(), "history": context})
        return WindowMLP(params, self.n_state, self.n_action, self.n_context)

    def num_parameters(self) -> int:
        """The number of trainable scalars."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def parameter_groups(self, weight_decay: float) -> list[dict[str, object]]:
        """AdamW param groups: `weight_decay` on ≥2-D tensors, 0 on the biases."""
        return parameter_groups(self, weight_decay)

    def windows(self, tokens: torch.Tensor) -> torch.Tensor:
        """The flattened causal window ending at each position.

        Args:
            tokens: Shape: (batch, time, token_dim).

        Returns:
            Oldest token first. Shape: (batch, time, history * token_dim).
        """
        history = self.params.history
        batch, time, width = tokens.shape
        padded = F.pad(tokens, (0, 0, history - 1, 0))  # (batch, history-1+time, token_dim)
        windows = padded.unfold(1, history, 1)  # (batch, time, token_dim, history)
        return windows.transpose(2, 3).reshape(batch, time, history * width)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """Predict Δz at every position.

        Args:
            tokens: Shape: (batch, time, token_dim).

        Returns:
            Normalized residuals; position t depends on tokens t-history+1..t. Shape: (batch, time, n_state).

        Raises:
            ValueError: the tokens are not (batch, time, token_dim).
        """
        if tokens.dim() != 3 or tokens.shape[-1] != self.token_dim:
            raise ValueError(
                f"expected tokens of shape (batch, time, {self.token_dim}), got {tuple(tokens.shape)}"
            )
        return self.net(self.windows(tokens))  # (batch, time, n_state)
