"""The slice of an `abstractor refine` round: the policy's own simulator episodes, written as a dataset.

`policy_episodes` drives the simulator with the policy (its learner's exploration noise scaled) from
fresh rest-start references, recording every simulation from its reset through a wrapping backend;
`_fan_out` runs one job per regime over spawned processes; `_excitation_episodes` is the control run's
slice from the spec's ordinary excitation; `write_slice` writes the episodes as a complete dataset of
the base's signals, split by `collection.val_ratio`.
"""

from __future__ import annotations

import json
import multiprocessing
import shutil
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor import registry as reg
from abstractor.contracts.backend import Backend, Simulation, StepInfo
from abstractor.contracts.learner import Learner
from abstractor.data.dataset import DatasetWriter, EpisodeRecord
from abstractor.data.episodes import EpisodeRunner, val_ranks
from abstractor.data.executor import spawn_guard_problem
from abstractor.data.reader import Dataset
from abstractor.env.backend_provider import BackendProvider
from abstractor.env.build import build_backend, build_shield, build_task, derived_plugins
from abstractor.env.learn import history_length, reference_length
from abstractor.env.references import record_references
from abstractor.env.task_env import TaskEnv
from abstractor.env.transfer import load_policy
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.spec import AbstractionSpec


class _Recording(Simulation):
    """A simulation that keeps every sample it reads after a reset or a step, and every command."""

    def __init__(self, inner: Simulation) -> None:
        self.inner = inner
        self.rows: list[np.ndarray] = []
        self.commands: list[np.ndarray] = []
        self.terminated = False

    def reset(self) -> None:
        self.inner.reset()
        self.rows, self.commands = [np.asarray(self.inner.read(), dtype=np.float64).copy()], []

    def step(self, command: np.ndarray) -> StepInfo:
        info = self.inner.step(command)
        if not info.unstable:
            self.commands.append(np.asarray(command, dtype=np.float64).copy())
            self.rows.append(np.asarray(self.inner.read(), dtype=np.float64).copy())
        self.terminated |= bool(info.terminated)
        return info

    def read(self) -> np.ndarray:
        return self.inner.read()

    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        return self.inner.render(width, height)

    def close(self) -> None:
        self.inner.close()

    def episode(self) -> tuple[np.ndarray, np.ndarray]:
        """signals (T, n_signals) and commands (T, n_commands): command t follows sample t."""
        signals = np.stack(self.rows)
        commands = np.stack([*self.commands, self.commands[-1]]) if self.commands else None
        assert commands is not None
        return signals, commands[: len(signals)]


def _recording(inner: Backend) -> Backend:
    """A backend like `inner` whose simulations record themselves (`made`, in creation order)."""
    kind = type(
        f"Recording{type(inner).__name__}", (_RecordingBackend,), {"regime_params": inner.regime_params}
    )
    backend: Backend = kind(inner)
    return backend


class _RecordingBackend(Backend):
    """Wraps a backend so that every simulation it makes records itself (in creation order)."""

    def __init__(self, inner: Backend) -> None:
        self.inner = inner
        self.made: list[_Recording] = []

    def catalog(self) -> Any:
        return self.inner.catalog()

    def make(self, regime: Any, seed: int, sample_dt: float) -> Simulation:
        sim = _Recording(self.inner.make(regime, seed, sample_dt))
        self.made.append(sim)
        return sim


def policy_episodes(
    spec: AbstractionSpec, projection: Any, model_context: int, policy_dir: Path, regimes: Sequence[str],
    count: int, seed: int, noise: float, cache: Path | None = None,
) -> list[tuple[str, int, np.ndarray, np.ndarray, bool]]:  # fmt: skip
    """The policy in the simulator from `count` fresh rest-start references per regime, with noise
    (the references' recordings read from, and written to, `cache`: `record_references`).

    Returns:
        Per episode: regime, scene seed, signals (T, n_signals), commands (T, n_commands), whether the
        simulator ended it early; recorded from the simulation's reset (the warm-start replay included).
    """
    inner = build_backend(spec)
    derived = derived_plugins(spec, projection)
    history = history_length(spec, model_context)
    length = reference_length(spec)
    segments = [s for r in regimes for s in record_references(spec, inner, projection, derived, r, count, length,
                                                             history, seed, cache)]  # fmt: skip
    backend = _recording(inner)
    assert isinstance(backend, _RecordingBackend)
    provider = BackendProvider(spec, backend, projection, derived, tuple(spec.regimes), len(segments))
    task = build_task(spec, provider.layout, segments, len(segments), {"evaluation": True, "seed": seed})
    env = TaskEnv(task, provider, build_shield(spec), auto_reset=False)
    sims = backend.made[-len(segments) :]  # the reset of every env, in env order
    policy = load_policy(policy_dir)
    std = _exploration_std(spec, policy_dir)
    if std is not None:
        std = std * noise
    generator = torch.Generator().manual_seed(seed)
    active = torch.ones(env.num_envs, dtype=torch.bool)
    obs = env.obs.clone()
    with torch.no_grad():
        for _ in range(env.max_episode_length + 1):
            if not active.any():
                break
            raw = policy(obs.float())
            if std is not None:
                raw = raw + std * torch.randn(raw.shape, generator=generator)
            obs, _, terminated, truncated, _ = env.step(raw)
            active &= ~(terminated | truncated)
    provider.close()
    out = []
    for segment, sim in zip(segments, sims, strict=True):
        signals, commands = sim.episode()
        out.append((segment.regime, segment.seed, signals, commands, sim.terminated))
    return out


def _policy_job(job: tuple[Any, ...]) -> list[tuple[str, int, np.ndarray, np.ndarray, bool]]:
    torch.set_num_threads(1)
    return policy_episodes(*job)


def _fan_out(
    jobs: Sequence[tuple[Any, ...]], workers: int
) -> list[list[tuple[str, int, np.ndarray, np.ndarray, bool]]]:
    """`policy_episodes` of every job (one per regime: the same data however many workers run them),
    over up to `workers` spawned processes."""
    if workers < 2 or len(jobs) < 2:
        return [policy_episodes(*job) for job in jobs]
    problem = spawn_guard_problem()
    if problem is not None:
        raise UsageError(problem)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context) as pool:
        return list(pool.map(_policy_job, jobs))


def _exploration_std(spec: AbstractionSpec, policy_dir: Path) -> torch.Tensor | None:
    assert spec.learner is not None
    done = json.loads((policy_dir / "done.json").read_text())
    info = reg.learners.get(spec.learner.plugin)
    learner: Learner = info.obj(validate_params(info.params, spec.learner.params))
    std = learner.exploration_std(Path(done["checkpoint"]))
    return None if std is None else torch.as_tensor(std, dtype=torch.float32).flatten()


def _excitation_episodes(
    spec: AbstractionSpec, regimes: Sequence[str], count: int, round_index: int
) -> list[tuple[str, int, np.ndarray, np.ndarray, bool]]:
    """The control slice: `count` more episodes per regime from the spec's ordinary excitation."""
    runner = EpisodeRunner(spec)
    out = []
    for k, regime in enumerate(regimes):
        for i in range(count):
            episode_id = 1_000_000 * round_index + 10_000 * k + i  # seeds no collected episode has
            result = runner.run(episode_id, regime)
            out.append((regime, result.seed, result.signals, result.commands, bool(result.terminated)))
    return out


def write_slice(path: Path, base: Dataset, episodes: Sequence[tuple[str, int, np.ndarray, np.ndarray, bool]],
                key: str, family: str, val_ratio: float) -> None:  # fmt: skip
    """Write `episodes` as a complete dataset of the base's signals at `path` (atomically)."""
    if path.exists():
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = DatasetWriter(path)
    writer.clear_partial()
    attrs = {**base.attrs, "collection_key": key, "complete": False, "episodes": 0}
    writer.create(attrs)
    records: list[EpisodeRecord] = []
    by_regime: dict[str, list[int]] = {}
    for i, (regime, *_rest) in enumerate(episodes):
        by_regime.setdefault(regime, []).append(i)
    for regime, members in by_regime.items():
        val = val_ranks(len(members), val_ratio)
        for rank, i in enumerate(members):
            _, seed, signals, commands, terminated = episodes[i]
            record = EpisodeRecord(len(records), regime, "val" if rank in val else "train", family,
                                   len(signals), int(seed), 0, terminated)  # fmt: skip
            writer.write_episode(record, signals, commands, {})
            records.append(record)
    regimes = sorted(by_regime)
    writer.finish(records, {**attrs, "complete": True, "episodes": len(records), "regimes": regimes})
