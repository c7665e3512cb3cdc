"""Task contract: observation map, reward, termination, reset distribution and action processing.

A task is written once on named channels (`Layout`) and serves both dynamics providers: during
learning the provider is the frozen NRD, in transfer the simulator. It never sees which one it has.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from pydantic import BaseModel

if TYPE_CHECKING:
    from abstractor.env.provider import Layout, Provider, WarmStart
    from abstractor.env.references import Segment


class Task(abc.ABC):
    """A batched RL task.

    Args:
        params: The validated params of this task plugin.
        layout: Names of the state, action and derived channels.
        segments: Reference segments / warm-start histories to draw resets from.
        num_envs: Batch size.
        dt: Seconds per model step.
        device: Where the buffers live.

    Attributes:
        n_actions: Width of the policy's action.
        n_obs: Width of the observation.
        action_repeat: Model steps per policy step.
        max_steps: Policy steps before truncation.
    """

    n_actions: int
    n_obs: int
    action_repeat: int
    max_steps: int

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

    @abc.abstractmethod
    def reset(self, env_ids: torch.Tensor, provider: Provider) -> WarmStart:
        """Choose how envs `env_ids` (shape (n,)) restart; reset the task's own per-env state."""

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

    def after_step(self, provider: Provider) -> None:  # noqa: B027 - optional hook
        """Called once per policy step, after the model steps (advance references, counters)."""

    def truncated(self) -> torch.Tensor:
        """Bool flags of envs that ran out of time or reference. Shape: (num_envs,)."""
        return torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)

    def metrics(self) -> dict[str, torch.Tensor]:
        """Per-env quantities to log (means are logged). Shapes: (num_envs,)."""
        return {}
