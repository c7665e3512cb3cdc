"""Episodes: the deterministic collection plan, episode seeds, splits, and simulating one episode.

The plan numbers episodes 0..N-1 regime by regime, regimes in sorted name order (the stage key is
insensitive to key order, so the numbering must be too), and within a regime in rank order 0..n-1.
An episode's seed depends only on ``(collection.seed, episode id, attempt)``; its split only on its
rank within its regime and that regime's episode count (see `val_ranks`), so a dataset is the same
whatever the number of workers and the order in which episodes finish.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.backend import Backend, Simulation
from abstractor.contracts.excitation import Excitation
from abstractor.errors import AbstractorError, UsageError
from abstractor.registry import validate_params
from abstractor.spec.models import AbstractionSpec, Collection

Split = Literal["train", "val"]
SPLITS: tuple[Split, ...] = ("train", "val")


class CollectionError(AbstractorError):
    """Collection could not finish: an episode was discarded in every attempt."""


@dataclass(frozen=True)
class PlannedEpisode:
    """One episode of the plan.

    Attributes:
        id: Global episode id, 0..N-1.
        regime: The regime it is collected in.
        rank: Its position among the episodes of its regime, 0..n-1.
        split: "train" or "val".
    """

    id: int
    regime: str
    rank: int
    split: Split


def val_ranks(n: int, val_ratio: float) -> frozenset[int]:
    """Ranks of the validation episodes among the `n` episodes of one regime.

    ``round(n * val_ratio)`` episodes, at least 1 and at most ``n - 1`` (none when ``n == 1``), at
    evenly spaced ranks, so every regime gets its share of validation episodes however small it is.
    """
    if n < 2:
        return frozenset()
    n_val = min(n - 1, max(1, math.floor(n * val_ratio + 0.5)))
    return frozenset(math.floor((j + 0.5) * n / n_val) for j in range(n_val))


def episode_plan(collection: Collection) -> tuple[PlannedEpisode, ...]:
    """Every episode to collect, in id order."""
    plan: list[PlannedEpisode] = []
    for regime in sorted(collection.episodes):
        n = collection.episodes[regime]
        val = val_ranks(n, collection.val_ratio)
        for rank in range(n):
            plan.append(PlannedEpisode(len(plan), regime, rank, "val" if rank in val else "train"))
    return tuple(plan)


def episode_seed(base_seed: int, episode_id: int, attempt: int) -> int:
    """The seed of one attempt at one episode: a non-negative int below 2**63.

    Derived with `numpy.random.SeedSequence` from the collection seed (negative seeds are taken
    modulo 2**64) and the spawn key ``(episode_id, attempt)``.
    """
    sequence = np.random.SeedSequence(base_seed % 2**64, spawn_key=(episode_id, attempt))
    return int(sequence.generate_state(1, np.uint64)[0] >> np.uint64(1))


@dataclass(frozen=True)
class EpisodeResult:
    """A recorded episode, as a worker returns it to the parent.

    Attributes:
        id: Global episode id.
        regime: Its regime.
        seed: Seed of the attempt that was kept.
        attempt: Number of that attempt, 0 when the first one was kept.
        family: Maneuver family.
        signals: Every catalog signal after reset+warm-up and after every step. Shape: (T, n_signals).
        commands: The command applied at each sample, held until the next one; the last row is the
            maneuver's next command, never simulated. Shape: (T, n_commands).
        terminated: The backend's reason when the episode terminated early, else "".
        discarded: Why each earlier attempt was discarded, in attempt order.
    """

    id: int
    regime: str
    seed: int
    attempt: int
    family: str
    signals: np.ndarray
    commands: np.ndarray
    terminated: str
    discarded: tuple[str, ...]


class _Discard(Exception):
    """An attempt produced data that must not be kept."""


class EpisodeRunner:
    """Builds the backend once and simulates episodes of any regime of a spec.

    Args:
        spec: A resolved spec with a `collection` section.
        max_attempts: Attempts per episode before collection fails.
    """

    def __init__(self, spec: AbstractionSpec, max_attempts: int = 5) -> None:
        if spec.collection is None:
            raise UsageError(f"spec '{spec.name}' has no collection section")
        self.spec = spec
        self.collection: Collection = spec.collection
        self.max_attempts = max_attempts
        info = reg.backends.get(spec.backend.plugin)
        self.backend: Backend = info.obj(validate_params(info.params, spec.backend.params))
        self.catalog = self.backend.catalog()
        self.command_catalog = self.catalog.of_kind("command")
        self.warmup_steps = round(self.collection.warmup_s / spec.sample_dt)
        self._regimes: dict[str, tuple[BaseModel, Excitation]] = {}

    def _regime(self, name: str) -> tuple[BaseModel, Excitation]:
        if name not in self._regimes:
            regime = self.spec.regimes[name]
            section = self.collection.excitation
            einfo = reg.excitations.get(section.plugin)
            excitation = einfo.obj(validate_params(einfo.params, {**section.params, **regime.excitation}))
            params = validate_params(self.backend.regime_params, regime.backend)
            self._regimes[name] = (params, excitation)
        return self._regimes[name]

    def run(self, episode_id: int, regime: str) -> EpisodeResult:
        """Simulate one episode, retrying discarded attempts with the next attempt's seed.

        Raises:
            CollectionError: every one of `max_attempts` attempts was discarded.
            UsageError: the excitation draws maneuvers of the wrong shape or too short.
        """
        discarded: list[str] = []
        for attempt in range(self.max_attempts):
            seed = episode_seed(self.collection.seed, episode_id, attempt)
            try:
                signals, commands, family, terminated = self._attempt(regime, seed)
            except _Discard as exc:
                discarded.append(str(exc))
                continue
            return EpisodeResult(
                episode_id, regime, seed, attempt, family, signals, commands, terminated, tuple(discarded)
            )
        raise CollectionError(
            f"episode {episode_id} (regime '{regime}') was discarded in all {self.max_attempts} attempts "
            f"(last: {discarded[-1]}); check the backend and the excitation's command ranges"
        )

    def _attempt(self, regime: str, seed: int) -> tuple[np.ndarray, np.ndarray, str, str]:
        params, excitation = self._regime(regime)
        rng = np.random.default_rng(seed)
        maneuver = excitation.episode(rng, self.command_catalog, self.spec.sample_dt)
        commands = np.asarray(maneuver.commands, dtype=np.float64)
        plugin = self.collection.excitation.plugin
        if commands.ndim != 2 or commands.shape[1] != len(self.command_catalog):
            raise UsageError(
                f"excitation '{plugin}' drew commands of shape {commands.shape}; expected "
                f"(n_steps, {len(self.command_catalog)}) for the commands {', '.join(self.command_catalog.names)}"
            )
        warmup = self.warmup_steps
        if len(commands) < warmup + 2:
            raise UsageError(
                f"excitation '{plugin}' drew a maneuver of {len(commands)} steps in regime '{regime}', too "
                f"short for {warmup} warm-up steps (collection.warmup_s) and 2 recorded samples"
            )
        if not np.isfinite(commands).all():
            raise _Discard("non-finite command")
        sim = self.backend.make(params, seed, self.spec.sample_dt)
        try:
            signals, terminated = self._record(sim, commands, warmup)
        finally:
            sim.close()
        return signals, commands[warmup : warmup + len(signals)].copy(), maneuver.family, terminated

    def _record(self, sim: Simulation, commands: np.ndarray, warmup: int) -> tuple[np.ndarray, str]:
        """Samples after reset+warm-up and after each step, and the reason of an early termination."""
        sim.reset()
        for k in range(warmup):
            info = sim.step(commands[k])
            if info.unstable:
                raise _Discard(f"unstable ({info.reason or 'no reason given'})")
            if info.terminated:
                raise _Discard(f"terminated during warm-up ({info.reason or 'no reason given'})")
        samples = [self._read(sim)]
        for command in commands[warmup:-1]:
            info = sim.step(command)
            if info.unstable:
                raise _Discard(f"unstable ({info.reason or 'no reason given'})")
            samples.append(self._read(sim))
            if info.terminated:
                return np.stack(samples), info.reason or "terminated"
        return np.stack(samples), ""

    def _read(self, sim: Simulation) -> np.ndarray:
        values = np.asarray(sim.read(), dtype=np.float64)
        if values.shape != (len(self.catalog),):
            raise UsageError(
                f"backend '{self.spec.backend.plugin}' read {values.shape} values; its catalog has "
                f"{len(self.catalog)} signals"
            )
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise _Discard(f"non-finite {self.catalog.signals[int(bad[0])].name}")
        return values
