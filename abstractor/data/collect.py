"""The collection stage: simulate the planned episodes and write the dataset, resumably.

`collect` is idempotent. On a missing dataset it collects everything; on an incomplete one (an
interrupted run, even ``kill -9``) it keeps the complete episodes, drops work in progress and
collects the missing ids, ending with the same bytes as an uninterrupted run; on a complete one it
returns at once. A directory that is not a dataset of this spec's collection key, or that is
inconsistent, is refused with a `UsageError` and left untouched.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import shutil
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from abstractor.data.dataset import DatasetWriter, EpisodeRecord, read_index, read_root
from abstractor.data.episodes import CollectionError, EpisodeResult, PlannedEpisode, episode_plan
from abstractor.data.executor import CollectionJob, Executor, local_executor
from abstractor.data.metadata import (
    collection_key,
    complete_episodes,
    dataset_path,
    require_collection,
    root_attrs,
)
from abstractor.errors import UsageError
from abstractor.runs import DEFAULT_RUNS_DIR
from abstractor.spec.models import AbstractionSpec


@dataclass
class CollectionProgress:
    """Where a collection stands; passed to the `progress` callback of `collect`.

    Attributes:
        total: Episodes in the plan.
        done: Episodes in the dataset, resumed ones included.
        per_regime: Episodes in the dataset per regime.
        discarded: Attempts discarded so far, resumed episodes' included.
    """

    total: int
    done: int = 0
    per_regime: Counter[str] = field(default_factory=Counter)
    discarded: int = 0


@dataclass(frozen=True)
class CollectionReport:
    """What `collect` did.

    Attributes:
        path: The ``dataset.zarr`` directory.
        key: The collection stage key.
        up_to_date: The dataset was already complete; nothing was simulated.
        collected: Episodes simulated by this call.
        episodes: Episodes per regime in the dataset.
        transitions: Transitions (samples - 1) per regime in the dataset.
        discarded: Per regime, how many attempts were discarded for each reason.
        wall_s: Seconds this call took.
    """

    path: Path
    key: str
    up_to_date: bool
    collected: int
    episodes: dict[str, int]
    transitions: dict[str, int]
    discarded: dict[str, dict[str, int]]
    wall_s: float


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / ".lock", "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise UsageError(
                f"another `abstractor collect` is writing {directory}; wait for it to finish"
            ) from None
        yield


def collect(
    spec: AbstractionSpec,
    runs_dir: str | Path = DEFAULT_RUNS_DIR,
    *,
    workers: int | None = None,
    max_attempts: int = 5,
    executor: Executor | None = None,
    progress: Callable[[CollectionProgress], None] | None = None,
) -> CollectionReport:
    """Collect (or finish collecting) the dataset of `spec`.

    Args:
        spec: A resolved spec with a `collection` section.
        runs_dir: Root of the run directories.
        workers: Worker processes; defaults to `collection.workers`. Ignored when `executor` is given.
        max_attempts: Attempts per episode before collection fails with `CollectionError`.
        executor: Where episodes are simulated; defaults to `local_executor(workers)`.
        progress: Called after the dataset is opened and after each episode is written.

    Raises:
        UsageError: no collection section, or the directory holds something else than an
            incomplete or complete dataset of this spec (it is then left untouched).
        CollectionError: an episode was discarded in every attempt, or more attempts were discarded
            than `collection.max_discarded` allows (the episodes written so far are kept: a rerun
            with a larger cap resumes).
    """
    started = time.perf_counter()
    collection = require_collection(spec)
    key = collection_key(spec)
    path = dataset_path(spec, runs_dir)
    plan = episode_plan(collection)
    done = _complete_without_lock(path, key, spec, started)
    if done is not None:
        return done
    with _locked(path.parent):
        writer = DatasetWriter(path)
        attrs = root_attrs(spec, key)
        if path.exists() or path.is_symlink():
            stored = read_root(path)
            if stored["collection_key"] != key:
                raise UsageError(
                    f"{path} was collected for another spec (collection key {stored['collection_key']}, "
                    f"expected {key}); move it away or use another --runs-dir"
                )
            if (stored["signals"], stored["commands"]) != (attrs["signals"], attrs["commands"]):
                raise UsageError(
                    f"{path} was collected with another signal catalog of backend '{spec.backend.plugin}' "
                    "(its version should have been bumped); move the dataset away to collect it again"
                )
            if stored["complete"]:
                records = read_index(path, stored["episodes"])
                summary = stored.get("summary")
                if not isinstance(summary, dict) or not isinstance(summary.get("discarded"), dict):
                    raise UsageError(
                        f"{path} is a corrupt dataset: its root attribute 'summary' is unreadable"
                    )
                shutil.rmtree(writer.partial, ignore_errors=True)
                return _report(path, key, True, 0, records, summary["discarded"], started)
            existing = complete_episodes(path, stored, plan, collection.seed)
            attrs = stored  # a dataset keeps the attributes it was created with
            writer.clear_partial()
        else:
            writer.clear_partial()
            writer.create(attrs)
            existing = {}
        state = CollectionProgress(total=len(plan))
        for record, extra in existing.values():
            _count(state, record.regime, len(extra["discarded"]))
        if progress:
            progress(state)
        cap = math.ceil(collection.max_discarded * len(plan))
        _check_discarded(existing, state.discarded, cap, collection.max_discarded, len(plan))
        missing = [(p.id, p.regime) for p in plan if p.id not in existing]
        n_workers = max(1, min(workers or collection.workers, len(missing)))
        runner = executor or local_executor(n_workers)
        for result in runner.run(CollectionJob.of(spec, max_attempts), missing) if missing else ():
            existing[result.id] = _write(writer, plan[result.id], result)
            _count(state, result.regime, len(result.discarded))
            if progress:
                progress(state)
            _check_discarded(existing, state.discarded, cap, collection.max_discarded, len(plan))
        records = [existing[i][0] for i in sorted(existing)]
        discarded = _discarded(existing, sorted(collection.episodes))
        summary = {"transitions": sum(record.length - 1 for record in records), "discarded": discarded}
        writer.finish(records, {**attrs, "complete": True, "summary": summary})
        return _report(path, key, False, len(missing), records, discarded, started)


def _complete_without_lock(
    path: Path, key: str, spec: AbstractionSpec, started: float
) -> CollectionReport | None:
    """The report of a complete dataset of this key, read without the writer's lock, or None.

    Concurrent readers (search workers, a training next to a collection) must not be refused just because
    another process is checking the same finished dataset; anything short of a complete, matching
    dataset goes through the locked path and its checks.
    """
    if not path.is_dir():
        return None
    try:
        stored = read_root(path)
        if not stored.get("complete") or stored.get("collection_key") != key:
            return None
        attrs = root_attrs(spec, key)
        if (stored["signals"], stored["commands"]) != (attrs["signals"], attrs["commands"]):
            return None
        records = read_index(path, stored["episodes"])
        discarded = stored["summary"]["discarded"]
    except Exception:  # a half-written root or index: the locked path decides
        return None
    return _report(path, key, True, 0, records, discarded, started)


def _discarded(
    existing: dict[int, tuple[EpisodeRecord, dict[str, Any]]], regimes: list[str]
) -> dict[str, dict[str, int]]:
    """Per regime, how many attempts were discarded for each reason."""
    counts: dict[str, Counter[str]] = {regime: Counter() for regime in regimes}
    for record, extra in existing.values():
        counts[record.regime].update(extra["discarded"])
    return {regime: dict(sorted(reasons.items())) for regime, reasons in counts.items()}


def _check_discarded(
    existing: dict[int, tuple[EpisodeRecord, dict[str, Any]]], total: int, cap: int, fraction: float,
    planned: int,
) -> None:  # fmt: skip
    """Stop the collection when more than `cap` attempts were discarded (every episode written stays)."""
    if total <= cap:
        return
    by_reason: Counter[str] = Counter()
    in_regimes: dict[str, set[str]] = {}
    for record, extra in existing.values():
        by_reason.update(extra["discarded"])
        for reason in extra["discarded"]:
            in_regimes.setdefault(reason, set()).add(record.regime)
    reason, n = min(by_reason.items(), key=lambda item: (-item[1], item[0]))
    regimes = ", ".join(f"'{regime}'" for regime in sorted(in_regimes[reason]))
    raise CollectionError(
        f"{total} attempts were discarded, more than collection.max_discarded allows ({cap}: {fraction:g} of "
        f"{planned} planned episodes), most often '{reason}' ({n}, in regime {regimes}); fix the backend or "
        "the excitation, or raise collection.max_discarded and rerun to resume"
    )


def _count(state: CollectionProgress, regime: str, discarded: int) -> None:
    state.done += 1
    state.per_regime[regime] += 1
    state.discarded += discarded


def _write(
    writer: DatasetWriter, planned: PlannedEpisode, result: EpisodeResult
) -> tuple[EpisodeRecord, dict[str, Any]]:
    record = EpisodeRecord(
        id=result.id,
        regime=result.regime,
        split=planned.split,
        family=result.family,
        length=len(result.signals),
        seed=result.seed,
        attempt=result.attempt,
        terminated=bool(result.terminated),
    )
    extra = {"terminated_reason": result.terminated, "discarded": list(result.discarded)}
    writer.write_episode(record, result.signals, result.commands, extra)
    return record, extra


def _report(
    path: Path, key: str, up_to_date: bool, collected: int, records: list[EpisodeRecord],
    discarded: dict[str, dict[str, int]], started: float,
) -> CollectionReport:  # fmt: skip
    episodes: Counter[str] = Counter()
    transitions: Counter[str] = Counter()
    for record in records:
        episodes[record.regime] += 1
        transitions[record.regime] += record.length - 1
    return CollectionReport(
        path=path,
        key=key,
        up_to_date=up_to_date,
        collected=collected,
        episodes=dict(sorted(episodes.items())),
        transitions=dict(sorted(transitions.items())),
        discarded=discarded,
        wall_s=time.perf_counter() - started,
    )
