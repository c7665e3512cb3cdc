"""The Optuna study of a search: storage, samplers, the trial budget, heartbeats and retries.

Optuna is the distributed engine: every worker (`abstractor search` on any machine) opens the same
storage and study and takes trials from it. The storage is an SQLite file in the search directory by
default and any SQLAlchemy URL otherwise (``postgresql://user@host:5432/db`` for many machines); it
also opens in optuna-dashboard (``optuna-dashboard <url>``).

Budget: ``search.n_trials`` is the size of the whole study, not of one worker. A worker takes trials
while the study holds fewer, so one worker or five produce the same number of trials, and rerunning the
command after a kill finishes the study. A trial is counted unless it was superseded by a retry (its
worker died: heartbeat stale, or it was interrupted) or it is surplus (two workers raced for the last
slot: the later trial number is marked ``surplus`` and pruned before it does any work).

Crashes: any exception in a trial records it FAIL with the message in its ``error`` attribute and the
worker goes on. A worker killed outright (``kill -9``, out of memory) stops sending heartbeats; after
``search.grace_s`` another worker fails its trial and Optuna's `RetryHeartbeatStaleTrialCallback`
queues a copy with the same params, which the next free worker runs (training resumes from the last
checkpoint of the dead worker when it shares the run directory). A worker waits for trials running
elsewhere before it reports, so that stale ones are retried.
"""

from __future__ import annotations

import random
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import optuna
from optuna.distributions import BaseDistribution, CategoricalDistribution
from optuna.samplers import BaseSampler
from optuna.trial import FrozenTrial, TrialState

from abstractor.errors import UsageError
from abstractor.search.space import Params, SearchSpace
from abstractor.spec.models import Search

OBJECTIVES = ("fidelity S", "NRD step FLOPs", "state dim")
"""The study's objectives, all minimized (`abstractor.search.hierarchy`)."""


def storage_url(search: Search, search_dir: Path, cli_storage: str | None) -> str:
    """The storage URL: `--storage`, else `search.storage`, else ``sqlite:///<search_dir>/study.db``."""
    url = cli_storage or search.storage
    if url is None:
        search_dir.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{(search_dir / 'study.db').resolve()}"
    return url


def shown_url(url: str) -> str:
    """`url` without its password."""
    scheme, sep, rest = url.partition("://")
    if sep and "@" in rest:
        credentials, _, host = rest.rpartition("@")
        user = credentials.split(":", 1)[0]
        return f"{scheme}://{user}@{host}" if ":" in credentials else url
    return url


def open_storage(url: str, search: Search) -> optuna.storages.RDBStorage:
    """An RDB storage with heartbeats and the retry of stale trials.

    Raises:
        UsageError: not an SQLAlchemy URL, a missing driver, or the database cannot be reached.
    """
    if "://" not in url:
        raise UsageError(
            f"--storage '{url}' is not a database URL (sqlite:///path or postgresql://user@host/db)"
        )
    scheme, _, rest = url.partition("://")
    # postgresql:// means the driver we install (psycopg 3), whatever SQLAlchemy's default is.
    engine_url = f"postgresql+psycopg://{rest}" if scheme in ("postgresql", "postgres") else url
    kwargs: dict[str, Any] = {"pool_pre_ping": True}
    if url.startswith("sqlite"):
        kwargs["connect_args"] = {"timeout": 60}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=search.max_retry)
    last: Exception | None = None
    for attempt in range(4):  # workers starting together race to create the tables
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                return optuna.storages.RDBStorage(
                    engine_url,
                    engine_kwargs=kwargs,
                    heartbeat_interval=search.heartbeat_s,
                    grace_period=search.grace_s or 3 * search.heartbeat_s,
                    heartbeat_stale_trial_callback=retry,
                )
        except ImportError:
            raise UsageError(
                f"the storage {shown_url(url)} needs its database driver, which is not installed "
                "(postgresql:// uses psycopg: pip install 'psycopg[binary]')"
            ) from None
        except Exception as exc:
            last = exc
            time.sleep(0.5 + random.random() * (attempt + 1))
    reason = str(getattr(last, "orig", None) or last).strip().splitlines()[0]
    raise UsageError(f"cannot open the storage {shown_url(url)}: {reason}")


class CandidateGrid(BaseSampler):
    """Every feasible candidate once: the base candidate first, then the rest in a seeded order.

    A trial's candidate is chosen by how many non-retry trials precede it in the study, which the
    storage numbers uniquely, so concurrent workers never draw the same candidate and the study's
    trials are the same whatever the number of workers. Beyond the grid the order repeats (repeated
    candidates reuse their results).
    """

    def __init__(self, space: SearchSpace, seed: int) -> None:
        grid, base = space.grid(), space.base()
        rest = [params for params in grid if params != base]
        random.Random(seed).shuffle(rest)
        self.order: list[Params] = ([base] if base in grid else []) + rest
        self.distributions = distributions(space)

    def infer_relative_search_space(
        self, study: optuna.Study, trial: FrozenTrial
    ) -> dict[str, BaseDistribution]:
        return dict(self.distributions)

    def sample_relative(
        self, study: optuna.Study, trial: FrozenTrial, search_space: dict[str, BaseDistribution]
    ) -> dict[str, Any]:
        if not search_space:
            return {}
        index = sum(
            1 for t in study.get_trials(deepcopy=False) if t.number < trial.number and not is_retry(t)
        )
        return dict(self.order[index % len(self.order)])

    def sample_independent(
        self, study: optuna.Study, trial: FrozenTrial, param_name: str, param_distribution: BaseDistribution
    ) -> Any:
        raise UsageError(f"the grid sampler has no value for param '{param_name}'")


def distributions(space: SearchSpace) -> dict[str, CategoricalDistribution]:
    """One categorical distribution per searched dimension."""
    return {d.name: CategoricalDistribution(d.choices) for d in space.dimensions}


def make_sampler(space: SearchSpace, seed: int) -> BaseSampler:
    """The sampler `search.sampler` names, seeded."""
    kind = space.search.sampler
    if kind == "grid":
        return CandidateGrid(space, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if kind == "tpe":
            return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True)
        if kind == "nsga2":
            return optuna.samplers.NSGAIISampler(seed=seed)
    return optuna.samplers.RandomSampler(seed=seed)


def open_study(storage: optuna.storages.BaseStorage, name: str, key: str, space: SearchSpace) -> optuna.Study:
    """Create or join the study `name`, refusing one created for another search.

    Non-grid samplers are seeded with ``search.seed`` plus the number of trials already in the study,
    so a lone worker is reproducible and a worker joining later does not repeat the first ones.
    """
    probe = optuna.create_study(storage=storage, study_name=name, directions=["minimize"] * len(OBJECTIVES),
                                load_if_exists=True, sampler=optuna.samplers.RandomSampler(0))  # fmt: skip
    stored = probe.user_attrs.get("search_key")
    if stored is None:
        probe.set_user_attr("search_key", key)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            probe.set_metric_names(list(OBJECTIVES))
    elif stored != key:
        raise UsageError(
            f"study '{name}' in this storage belongs to another search (key {stored}, this one {key}); "
            "choose another --study"
        )
    if len(probe.directions) != len(OBJECTIVES):
        raise UsageError(f"study '{name}' in this storage is not an abstractor search study")
    seed = space.search.seed + (
        0 if space.search.sampler == "grid" else len(probe.get_trials(deepcopy=False))
    )
    return optuna.load_study(study_name=name, storage=storage, sampler=make_sampler(space, seed))


# ------------------------------------------------------------------------------------- the budget


def is_retry(trial: FrozenTrial) -> bool:
    """A copy queued for a trial whose worker died."""
    return "failed_trial" in trial.system_attrs


def superseded(trials: Sequence[FrozenTrial]) -> set[int]:
    """Numbers of failed trials that a retry replaced."""
    return {n for t in trials for n in t.system_attrs.get("retry_history", [])}


def counted(trials: Sequence[FrozenTrial]) -> list[FrozenTrial]:
    """The trials that use up the budget: all but surplus ones and those a retry replaced."""
    replaced = superseded(trials)
    return [t for t in trials if not t.user_attrs.get("surplus") and t.number not in replaced]


def is_surplus(trials: Sequence[FrozenTrial], number: int, n_trials: int) -> bool:
    """Whether trial `number` is beyond the budget, counting only the trials numbered before it."""
    return len([t for t in counted(trials) if t.number < number]) >= n_trials


def run_worker(
    study: optuna.Study,
    objective: Callable[[optuna.Trial], Sequence[float]],
    n_trials: int,
    poll_s: float,
    waiting: Callable[[int], None] | None = None,
) -> None:
    """Take trials until the study holds `n_trials` and none is running or queued anywhere."""
    while True:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
        trials = study.get_trials(deepcopy=False)
        queued = any(t.state == TrialState.WAITING for t in trials)
        if len(counted(trials)) < n_trials or queued:
            study.optimize(objective, n_trials=1, catch=(Exception,), gc_after_trial=True)
            continue
        running = [t for t in trials if t.state == TrialState.RUNNING]
        if not running:
            return
        if waiting is not None:
            waiting(len(running))
        time.sleep(poll_s)


def requeue(study: optuna.Study, trial: optuna.Trial) -> None:
    """Queue a copy of an interrupted trial, like a stale one's retry, so that the study loses nothing."""
    earlier = study._storage.get_trial(trial._trial_id).system_attrs.get("retry_history", [])
    history = [*earlier, trial.number]
    study.add_trial(
        optuna.create_trial(
            state=TrialState.WAITING,
            params=trial.params,
            distributions=trial.distributions,
            system_attrs={"failed_trial": history[0], "retry_history": history},
        )
    )
