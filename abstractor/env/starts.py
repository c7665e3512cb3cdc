"""Warm starts the simulator can reach exactly: the scene at rest, and a recorded moving state.

Both come with the recorded history the NRD is seeded with and the backend commands that take a freshly
reset simulator to the current state (`WarmStart.commands`), so a simulator and an NRD start alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from abstractor import registry as reg
from abstractor.contracts.backend import Backend
from abstractor.contracts.derived import Derived
from abstractor.data.dataset import EpisodeRecord
from abstractor.data.reader import Dataset
from abstractor.dynamics.evaluate import integrate, load_episodes
from abstractor.dynamics.train import Prepared
from abstractor.env.backend_provider import default_commands
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.spec import AbstractionSpec

Track = tuple[Derived, list[int], list[int]]
"""A trajectory output: its plugin, its input columns in [state, action], its position columns."""


@dataclass(frozen=True)
class Start:
    """Where a simulator and an NRD begin: H recorded samples, the last one current.

    Attributes:
        name: "rest" or "moving".
        z: States. Shape: (H, n_state).
        a: Actions applied after each state. Shape: (H, n_action).
        commands: Backend commands from the simulator's reset to the current state. Shape: (k, n_commands).
        seed: Scene seed.
        source: Where it came from, for reports.
    """

    name: str
    z: np.ndarray
    a: np.ndarray
    commands: np.ndarray
    seed: int
    source: str


def _excitation_commands(spec: AbstractionSpec, backend: Backend, regime: str, seed: int) -> np.ndarray:
    """The maneuver the collection drew for an episode of `seed` (`EpisodeRunner`), in catalog order."""
    assert spec.collection is not None
    section = spec.collection.excitation
    info = reg.excitations.get(section.plugin)
    excitation = info.obj(validate_params(info.params, {**section.params, **spec.regimes[regime].excitation}))
    commands = backend.catalog().of_kind("command")
    return np.asarray(excitation.episode(np.random.default_rng(seed), commands, spec.sample_dt).commands)


def rest_start(spec: AbstractionSpec, backend: Backend, prep: Prepared, regime: str, history: int,
               seed: int) -> Start:  # fmt: skip
    """The backend's scene after `history` − 1 steps at the default command."""
    catalog = backend.catalog()
    default = default_commands(catalog.of_kind("command"))
    columns = catalog.indices(prep.projection.state_signals)
    names = catalog.of_kind("command").names
    actions = default[[names.index(s) for s in prep.projection.action_signals]]
    sim = backend.make(
        validate_params(backend.regime_params, spec.regimes[regime].backend), seed, spec.sample_dt
    )
    sim.reset()
    rows = [sim.read()[columns]]
    for _ in range(history - 1):
        info = sim.step(default)
        if info.unstable or info.terminated:
            raise UsageError(
                f"the simulator does not rest in regime '{regime}' at the default command ({info.reason})"
            )
        rows.append(sim.read()[columns])
    sim.close()
    commands = np.repeat(default[None], history - 1, axis=0)
    return Start("rest", np.array(rows), np.repeat(actions[None], history, axis=0), commands, seed,
                 f"{history - 1} steps at the default command")  # fmt: skip


def _speed_scores(prep: Prepared, ids: Sequence[int], history: int, lead: int,
                  track: Track | None) -> torch.Tensor:  # fmt: skip
    """Displacement over the `history` samples ending at each sample s in [history − 1, history − 1 + lead].

    Without a trajectory output, the displacement is the state change in units of the state std.

    Returns:
        -inf past an episode's end. Shape: (episodes, lead + 1).
    """
    ep = load_episodes(prep.cache, ids)
    span = min(ep.z.shape[1], history + lead)
    z, a = ep.z[:, :span].double(), ep.a[:, :span].double()
    if track is not None:
        plugin, columns, positions = track
        p = integrate(plugin, torch.cat([z, a], -1)[..., columns], 0)[..., positions]
    else:
        p = z / torch.from_numpy(prep.normalization.arrays()["state_std"]).double()
    moved = (p[:, history - 1 :] - p[:, : span - history + 1]).norm(dim=-1)
    samples = torch.arange(history - 1, span)
    moved[samples[None, :] >= ep.length[:, None]] = -math.inf
    return torch.nn.functional.pad(moved, (0, lead + 1 - moved.shape[1]), value=-math.inf)


def moving_start(spec: AbstractionSpec, backend: Backend, prep: Prepared, regime: str, history: int, lead: int,
                 track: Track | None) -> Start:  # fmt: skip
    """The recorded state of `regime` where the system moves fastest, with its replayable history.

    Validation episodes are searched first, training episodes when the regime has none.

    Raises:
        UsageError: the dataset has no episode of `regime` of at least `history` samples.
    """
    dataset = prep.dataset
    records = [r for r in dataset.select("val", regime) if r.length >= history]
    records = records or [r for r in dataset.select("train", regime) if r.length >= history]
    if not records:
        raise UsageError(
            f"the dataset has no episode of regime '{regime}' of at least {history} samples to start the moving probes from"
        )
    scores = _speed_scores(prep, [r.id for r in records], history, lead, track)
    best = int(torch.argmax(scores.flatten()))  # the first of equals: deterministic
    record, s = records[best // scores.shape[1]], history - 1 + best % scores.shape[1]
    z, a = prep.cache.get(record.id)
    commands = _replay_commands(spec, backend, dataset, record, s)
    return Start("moving", z[s - history + 1 : s + 1].astype(np.float64), a[s - history + 1 : s + 1].astype(np.float64),
                 commands, record.seed, f"episode {record.id} ({record.split}, {record.family}) sample {s}")  # fmt: skip


def _replay_commands(spec: AbstractionSpec, backend: Backend, dataset: Dataset, record: EpisodeRecord,
                     sample: int) -> np.ndarray:  # fmt: skip
    """Backend commands from the simulator's reset to sample `sample` of a recorded episode.

    The collection's warm-up commands are not recorded: the episode's maneuver is drawn again from its
    seed, as the collection drew it, and checked against the recorded commands.
    """
    assert spec.collection is not None
    warmup = round(spec.collection.warmup_s / spec.sample_dt)
    names = backend.catalog().of_kind("command").names
    _, recorded = dataset.episode(record.id, 0, sample)
    recorded = recorded[:, [dataset.command_names.index(n) for n in names]]
    maneuver = _excitation_commands(spec, backend, record.regime, record.seed)
    if len(maneuver) < warmup + sample or not np.allclose(maneuver[warmup : warmup + sample], recorded):
        raise UsageError(
            f"episode {record.id}'s maneuver cannot be drawn again from its seed (the excitation changed since collection)"
        )
    return maneuver[: warmup + sample]
