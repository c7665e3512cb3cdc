"""Task contract: observation map, reward, termination, reset distribution and action processing.

Tasks are written on named channels (never index slices) and serve both dynamics providers.
"""

from __future__ import annotations

import abc

import torch
from pydantic import BaseModel


class Task(abc.ABC):
    """A batched RL task over a reduced-state provider.

    Args:
        params: The validated params of this task plugin.
    """

    def __init__(self, params: BaseModel) -> None:
        self.params = params

    @abc.abstractmethod
    def process_action(self, raw: torch.Tensor) -> torch.Tensor:
        """Map policy outputs to model actions (scaling, clamping, rate limits).

        Args:
            raw: Shape: (num_envs, n_policy_actions).

        Returns:
            Shape: (num_envs, n_actions).
        """

    @abc.abstractmethod
    def observe(self) -> torch.Tensor:
        """The policy observation. Shape: (num_envs, n_obs)."""

    @abc.abstractmethod
    def reward(self) -> torch.Tensor:
        """The reward of the last step. Shape: (num_envs,)."""

    @abc.abstractmethod
    def terminated(self) -> torch.Tensor:
        """Bool flags of envs that failed. Shape: (num_envs,)."""
