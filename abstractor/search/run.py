"""`abstractor search`: one worker of a study over the candidate abstractions of a spec.

Layout of ``<runs>/<name>/search-<key>/`` (the key hashes the spec and its search section, not the
budget or the storage): ``study.db`` (the default SQLite storage) and, per study, ``<study>/`` with
``best.yaml``, ``trials.csv``, ``summary.json`` (ranking, best, deletion table, counts),
``pareto.png``, ``history.png``, ``importances.png`` and ``report.html``. Models, policies and the
dataset live in the spec's ordinary stage directories, shared with `abstractor run`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
from sqlalchemy.exc import SQLAlchemyError

from abstractor.errors import AbstractorError, UsageError
from abstractor.runs import run_dir, stage_key
from abstractor.search.hierarchy import seeded
from abstractor.search.outputs import write_best_spec, write_html, write_json, write_trials_csv
from abstractor.search.plots import history_figure, importance_figure, pareto_figure
from abstractor.search.results import TrialRow, best_row, counts, deletion_rows, study_rows
from abstractor.search.space import SearchSpace, SpecSource, check_space
from abstractor.search.study import open_storage, open_study, run_worker, shown_url, storage_url
from abstractor.search.worker import SearchEvents, Worker, ensure_dataset
from abstractor.spec import AbstractionSpec

SEARCH_EXCLUDED = ("search.n_trials", "search.storage", "search.sampler", "search.heartbeat_s", "search.grace_s",
                   "search.max_retry", "search.deletion_level", "search.max_level", "search.level3_factor",
                   "collection.workers")  # fmt: skip
"""Settings that do not change what a trial measures (budget, storage, how far trials climb): a study
keeps its key, and its trials, when they change."""


class SearchFailed(AbstractorError):
    """No trial of the study completed."""


def search_key(spec: AbstractionSpec) -> str:
    """The key of a search: the whole resolved spec but its profiles, and the search section."""
    sections = [
        name for name in AbstractionSpec.model_fields if name not in ("extends", "profiles", "description")
    ]
    return stage_key(spec, sections, exclude=SEARCH_EXCLUDED)


def search_dir(spec: AbstractionSpec, runs_dir: str | Path) -> Path:
    return run_dir(spec, runs_dir) / f"search-{search_key(spec)}"


@dataclass
class SearchResult:
    """What one worker leaves behind once the study is complete."""

    study: str
    storage: str
    out: Path
    rows: list[TrialRow]
    regimes: list[str]
    counts: dict[str, int]
    best: TrialRow | None
    best_spec: Path | None
    deletion: list[dict[str, Any]] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    report: Path | None = None


def run_search(
    source: SpecSource,
    runs_dir: str | Path = "runs",
    *,
    storage: str | None = None,
    study_name: str | None = None,
    n_trials: int | None = None,
    deletion: bool = True,
    events: SearchEvents | None = None,
) -> SearchResult:
    """Run one worker of the study until it is complete, then rank, write the best spec, run the deletion
    tests and write the figures and the report.

    Raises:
        UsageError: a bad spec, search space, storage or study name.
        SearchFailed: no trial completed.
    """
    events = events or SearchEvents()
    runs_dir = Path(runs_dir)
    base = source.load()
    space = SearchSpace.of(base)
    if study_name is not None and not re.fullmatch(r"[A-Za-z0-9_.-]{1,100}", study_name):
        raise UsageError(f"--study '{study_name}' must be 1-100 letters, digits, '_', '.' or '-'")
    key = search_key(base)
    name = study_name or f"{base.name}-{key}"
    check_space(source, space)
    if space.search.level3_seeds > 1 and base.learner is not None:
        seeded(base, 1)  # a learner without a seed fails now, not at the first level 3
    directory = search_dir(base, runs_dir)
    url = storage_url(space.search, directory, storage)
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # the worker reports trials itself
    study = open_study(open_storage(url, space.search), name, key, space)
    events.say(
        f"study '{name}' in {shown_url(url)}: {space.size} candidates, {n_trials or space.search.n_trials} trials"
    )
    ensure_dataset(base, runs_dir, events)
    budget = n_trials or space.search.n_trials
    worker = Worker(source, space, runs_dir, study, budget, events)
    try:
        run_worker(study, worker.objective, budget, min(2.0, space.search.heartbeat_s), events.waiting)
    except SQLAlchemyError as exc:
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        raise SearchFailed(
            f"the storage {shown_url(url)} failed ({reason}); rerun to resume the study"
        ) from None
    return report(source, space, worker, name, shown_url(url), directory / name, deletion)


def report(
    source: SpecSource, space: SearchSpace, worker: Worker, name: str, url: str, out: Path, deletion: bool
) -> SearchResult:
    """Rank the study, write the best spec, run the deletion tests, write tables, figures and the report."""
    out.mkdir(parents=True, exist_ok=True)
    rows = study_rows(worker.study, space)
    regimes = sorted({g for r in rows for g in r.err_per_distance})
    best = best_row(rows)
    tally = counts(worker.study)
    if best is None:
        failures = [r for r in rows if r.error]
        first = f"; trial {failures[0].number}: {failures[0].error}" if failures else ""
        raise SearchFailed(
            f"no trial of study '{name}' completed ({', '.join(f'{v} {k}' for k, v in tally.items() if v)}){first}"
        )
    result = SearchResult(name, url, out, rows, regimes, tally, best, None)
    result.best_spec = write_best_spec(source, space, best, name, out / "best.yaml")
    if deletion:
        tests = worker.deletion_tests(best.params, best.level or 2)
        result.deletion = deletion_rows(best, tests)
        write_json(out / "deletion.json", result.deletion)
    write_trials_csv(rows, regimes, out / "trials.csv")
    result.figures = [
        pareto_figure(rows, best, out / "pareto.png"),
        history_figure(rows, out / "history.png"),
        importance_figure(worker.study, out / "importances.png"),
    ]
    write_json(out / "summary.json", {
        "study": name, "storage": url, "counts": tally, "best": best.as_dict(), "best_spec": str(result.best_spec),
        "ranking": [r.as_dict() for r in rows], "deletion": result.deletion,
    })  # fmt: skip
    result.report = write_html(
        out, f"abstractor search: {name}", rows, regimes, result.deletion, result.figures
    )
    return result
