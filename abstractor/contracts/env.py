"""The task vocabulary: what a task sees of the system it runs on and of the references it draws.

`Layout` (the names of the channels), `Provider` (the reduced state of `num_envs` systems, advanced one
model step at a time: the frozen NRD in learning, the simulators in transfer, so transfer is "swap the
provider"), `WarmStart` (how envs restart) and `Segment` (a recorded reference with its warm-start
history). They live in the contracts so that a task plugin needs nothing of the env layer;
`abstractor.env.provider` and `abstractor.env.references` re-export them.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch

from abstractor.errors import UsageError


@dataclass(frozen=True)
class Layout:
    """Names of the state, action and derived channels, for tasks written on named channels.

    Attributes:
        state: The spec's state channel names, in the column order of `Provider.z` and `Segment.z`.
        action: The spec's action channel names, in the column order of model actions.
        derived: Output names of each derived entry, in the column order of `Provider.derived[entry]`.
        regimes: Every regime name of the spec; regime indices (`Provider.regime`, `WarmStart.regime`)
            index this tuple.
    """

    state: tuple[str, ...]
    action: tuple[str, ...]
    derived: dict[str, tuple[str, ...]]
    regimes: tuple[str, ...]

    def s(self, name: str) -> int:
        """Column of state channel `name`."""
        return self._index(self.state, name, "state")

    def a(self, name: str) -> int:
        """Column of action channel `name`."""
        return self._index(self.action, name, "action")

    def d(self, output: str, name: str) -> int:
        """Column of output `name` of derived entry `output`."""
        if output not in self.derived:
            raise UsageError(f"the spec has no derived output '{output}' (known: {', '.join(self.derived)})")
        return self._index(self.derived[output], name, f"derived '{output}'")

    @staticmethod
    def _index(names: tuple[str, ...], name: str, what: str) -> int:
        if name not in names:
            raise UsageError(f"no {what} channel '{name}' (known: {', '.join(names)})")
        return names.index(name)


@dataclass
class WarmStart:
    """How a set of envs restarts: recorded history ending at the current state.

    H is normally the shared history of the task's segments (`Segment.history`: the pipeline's
    max(model context, task `history` × `action_repeat`) + 1), i.e. `segment.z[:history]`: the NRD
    is fed the first H − 1 (state, action) pairs as its token history and starts from the last state.
    Any dtype and device will do; providers convert.

    Attributes:
        z: States, the last one current. Shape: (n, H, n_state).
        a: Actions applied after each state; the last row is replaced by the policy, the one before
            it is the shield's first "current" setpoint. Shape: (n, H, n_action).
        regime: Regime index per env (into `Layout.regimes`), long. Shape: (n,).
        derived: Derived outputs at the current state, per derived entry. Shape: (n, n_outputs).
        seed: Scene seed per env (rebuilds the simulator's terrain). Shape: (n,).
        commands: Backend commands to replay from the simulator's reset to reach the current state, one
            per env (`Segment.commands`), each of shape (H − 1, n_commands) in catalog order. The
            simulator needs them (`BackendProvider` refuses a reset without one per env); the NRD
            ignores them, so learning passes [] (its dataset segments have none).
    """

    z: torch.Tensor
    a: torch.Tensor
    regime: torch.Tensor
    derived: dict[str, torch.Tensor]
    seed: torch.Tensor
    commands: list[torch.Tensor] = field(default_factory=list)


class Provider(abc.ABC):
    """Reduced state of `num_envs` systems (physical units).

    Tensors live on `device`: float32 on the NRD's device (`NRDProvider`, learning), float64 on the
    CPU (`BackendProvider`, transfer). A task converts what it reads, e.g.
    `provider.z.to(self.device, torch.float32)`.

    Attributes:
        layout: The channel and regime names.
        num_envs: Number of envs.
        dt: Seconds per model step.
        device: Where its tensors live.
        z: Current states, in the order of `layout.state`. Shape: (num_envs, n_state).
        derived: Current derived outputs per entry. Shape: (num_envs, n_outputs).
        regime: Regime index per env. Shape: (num_envs,).
        failed: The system of an env diverged or went unstable since its reset. Shape: (num_envs,).
        ended: The simulator ended the episode of an env (a contact, a joint limit), always False in
            an NRD. Shape: (num_envs,).
    """

    layout: Layout
    num_envs: int
    dt: float
    device: torch.device
    z: torch.Tensor
    derived: dict[str, torch.Tensor]
    regime: torch.Tensor
    failed: torch.Tensor
    ended: torch.Tensor

    @abc.abstractmethod
    def reset(self, env_ids: torch.Tensor, warm: WarmStart) -> None:
        """Restart envs `env_ids` (shape (n,)) from `warm`."""

    @abc.abstractmethod
    def step(self, action: torch.Tensor) -> None:
        """Advance every env by one model step holding `action` (shape (num_envs, n_action))."""

    def release(self, env_ids: torch.Tensor) -> None:  # noqa: B027 - optional hook
        """Envs `env_ids` are finished until their next reset: a provider may stop simulating them."""

    def signal(self, name: str) -> torch.Tensor | None:
        """A raw signal of the high-fidelity system (e.g. a contact count), or None where there is none.

        Returns:
            Shape: (num_envs,), or None (the default, and always in an NRD).
        """
        return None

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources."""


@dataclass(frozen=True)
class Segment:
    """One reference.

    The pipeline's segments hold float64 CPU tensors; sample k is k sample periods into the recording.

    Attributes:
        regime: Regime name.
        seed: Scene seed (rebuilds the simulator's terrain).
        history: Leading samples that form the warm-start history; the reference proper follows.
        z: States. Shape: (history + length, n_state).
        a: Actions applied after each state. Shape: like z with n_action.
        derived: Derived outputs per entry, zero at sample 0. Shape: (history + length, n_outputs).
        commands: Backend commands from the simulator's reset to sample `history − 1`, or None when
            the segment cannot be replayed (a mid-episode window). Shape: (history − 1, n_commands).
            Learning's segments (windows of dataset episodes) have None; transfer's (rest-start
            recordings) have them, and the simulator needs them to reach the start.
        source: Where it came from, for reports.
    """

    regime: str
    seed: int
    history: int
    z: torch.Tensor
    a: torch.Tensor
    derived: dict[str, torch.Tensor]
    commands: torch.Tensor | None
    source: str

    @property
    def length(self) -> int:
        """Samples after the history."""
        return self.z.shape[0] - self.history


def check_segments(segments: Sequence[Segment], layout: Layout, task: str, min_history: int = 1) -> int:
    """Check that `segments` fit a task on `layout`; returns their shared history.

    Raises:
        UsageError: no segments, differing or too short histories, a regime the layout lacks, a missing
            derived entry, or state / action widths unlike the layout's.
    """
    if not segments:
        raise UsageError(f"{task} needs at least one segment")
    histories = {s.history for s in segments}
    if len(histories) != 1 or min(histories) < min_history:
        raise UsageError(
            f"the segments of {task} must share one history of >= {min_history} samples, got {sorted(histories)}"
        )
    for k, s in enumerate(segments):
        if s.regime not in layout.regimes:
            raise UsageError(f"segment {k} ({s.source}) has regime '{s.regime}', not one of {layout.regimes}")
        missing = [name for name in layout.derived if name not in s.derived]
        if missing:
            raise UsageError(f"segment {k} ({s.source}) lacks the derived entries {missing}")
        if s.z.shape[1] != len(layout.state) or s.a.shape[1] != len(layout.action):
            raise UsageError(
                f"segment {k} ({s.source}) has {s.z.shape[1]} states and {s.a.shape[1]} actions; the "
                f"layout has {len(layout.state)} and {len(layout.action)}"
            )
    return histories.pop()
