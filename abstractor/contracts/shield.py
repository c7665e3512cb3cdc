"""Shield contract: filter a proposed action and report clearance."""

from __future__ import annotations

import abc

import torch
from pydantic import BaseModel


class Shield(abc.ABC):
    """A batched safety filter.

    Args:
        params: The validated params of this shield plugin.
    """

    def __init__(self, params: BaseModel) -> None:
        self.params = params

    @abc.abstractmethod
    def clearance(self, setpoint: torch.Tensor) -> torch.Tensor:
        """Signed clearance of a configuration (negative: in collision).

        Args:
            setpoint: Shape: (batch, n_actions).

        Returns:
            Shape: (batch,).
        """

    @abc.abstractmethod
    def filter(self, current: torch.Tensor, proposed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Accept `proposed` where it is safe, hold `current` elsewhere.

        Args:
            current: Shape: (batch, n_actions).
            proposed: Shape: (batch, n_actions).

        Returns:
            The filtered setpoint, shape (batch, n_actions), and a bool rejected flag, shape (batch,).
        """
