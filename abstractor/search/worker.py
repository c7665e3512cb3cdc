"""One search worker: the trial objective (compile → level 1/2 → gate → level 3) and the deletion tests.

Every result a trial measures is stored in its user attributes (``level2``, ``level3``, ``level``,
``gate``, ``candidate``, ``overrides``, ``train_key``, ``error``), so the study alone — on any machine —
holds the ranking; a candidate already measured in the study, or whose stages are already in the run
directory, is not measured again.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from abstractor.data import CollectionProgress, collect
from abstractor.data.metadata import collection_key
from abstractor.dynamics.train import train_key
from abstractor.runs import run_dir
from abstractor.search.hierarchy import level2, level3, transfer_text
from abstractor.search.space import Params, SearchSpace, SpecSource, compile_candidate
from abstractor.search.study import is_surplus, requeue
from abstractor.spec import AbstractionSpec

MEASURED = ("level", "level2", "level3", "gate", "infeasible", "error")
"""User attributes a trial measures; a retry starts with them cleared."""


class SearchEvents:
    """What a worker reports while it runs; the CLI shows it with rich. Every method may be left out."""

    def say(self, text: str) -> None:
        """A line of progress."""

    def collecting(self, progress: CollectionProgress) -> None:
        """Dataset collection progress (once per spec, before the first trial)."""

    def trial_started(self, number: int, label: str) -> None:
        """Trial `number` evaluates candidate `label`."""

    def training(
        self, kind: str, epoch: int, step: int, values: dict[str, float], epochs: int, steps: int
    ) -> None:
        """NRD training progress of the current trial (`abstractor.dynamics.train.train`'s callback)."""

    def trial_finished(self, number: int, state: str, text: str) -> None:
        """Trial `number` ended COMPLETE / PRUNED / FAIL; `text` says what it measured or why."""

    def waiting(self, running: int) -> None:
        """The budget is used up; `running` trials still run on other workers."""


def one_line(exc: BaseException) -> str:
    """An exception as one line: its type and the first line of its message."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


@contextlib.contextmanager
def file_lock(path: Path, events: SearchEvents, what: str) -> Iterator[None]:
    """Hold an exclusive lock on `path` (released when the process dies, even by kill -9)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            events.say(f"  waiting for another worker {what}")
            fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def ensure_dataset(spec: AbstractionSpec, runs_dir: Path, events: SearchEvents) -> None:
    """Collect the one dataset every candidate trains on, one worker at a time."""
    lock = run_dir(spec, runs_dir) / "locks" / f"collect-{collection_key(spec)}.lock"
    with file_lock(lock, events, "collecting the dataset"):
        collect(spec, runs_dir, progress=events.collecting)


@dataclass
class Worker:
    """The objective and the deletion tests of one worker process."""

    source: SpecSource
    space: SearchSpace
    runs_dir: Path
    study: optuna.Study
    n_trials: int
    events: SearchEvents = field(default_factory=SearchEvents)

    def objective(self, trial: optuna.Trial) -> list[float]:
        """Evaluate one trial; returns (fidelity S, NRD step FLOPs, state dim)."""
        if is_surplus(self.study.get_trials(deepcopy=False), trial.number, self.n_trials):
            trial.set_user_attr("surplus", True)
            raise optuna.TrialPruned("the study already holds search.n_trials trials")
        for stale in MEASURED:  # a retry inherits the user attributes of the trial it replaces
            if stale in trial.user_attrs:
                trial.set_user_attr(stale, None)
        params = {d.name: trial.suggest_categorical(d.name, d.choices) for d in self.space.dimensions}
        label = self.space.label(params)
        trial.set_user_attr("candidate", label)
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        self.events.trial_started(trial.number, label)
        started = time.perf_counter()
        try:
            values = self._evaluate(trial, params)
        except optuna.TrialPruned as exc:
            self.events.trial_finished(trial.number, "PRUNED", str(exc))
            raise
        except KeyboardInterrupt:
            trial.set_user_attr("error", "interrupted")
            requeue(self.study, trial)
            raise
        except Exception as exc:
            trial.set_user_attr("error", one_line(exc))
            self.events.trial_finished(trial.number, "FAIL", one_line(exc))
            raise
        finally:
            trial.set_user_attr("wall_s", time.perf_counter() - started)
        self.events.trial_finished(trial.number, "COMPLETE", describe(trial.user_attrs, values))
        return values

    def _evaluate(self, trial: optuna.Trial, params: Params) -> list[float]:
        violation = self.space.violation(params)
        if violation is not None:
            trial.set_user_attr("infeasible", violation)
            raise optuna.TrialPruned(f"infeasible: the candidate {violation}")
        spec = compile_candidate(self.source, self.space, params, budget=True)
        trial.set_user_attr("overrides", self.space.overrides(params))
        trial.set_user_attr("train_key", train_key(spec))
        trial.set_user_attr("level", 0)
        with self._candidate_lock(spec):
            result2 = self.measure_level2(spec, trial.number)
            trial.set_user_attr("level2", result2)
            trial.set_user_attr("level", 2)
            score = result2["score"]
            if not math.isfinite(score):
                trial.set_user_attr("gate", "S is not finite (rollouts barely move)")
                raise optuna.TrialPruned("open-loop score S is not finite (the rollouts barely move)")
            passed, reason = self.gate(spec, score)
            trial.set_user_attr("gate", reason)
            if passed:
                trial.set_user_attr("level3", self.measure_level3(spec, trial.number))
                trial.set_user_attr("level", 3)
        return [score, float(result2["step_flops"]), float(result2["state_dim"])]

    def gate(self, spec: AbstractionSpec, score: float) -> tuple[bool, str]:
        """Whether a candidate of score S climbs to level 3, and why (recorded as the trial's ``gate``)."""
        search = self.space.search
        if search.max_level < 3:
            return False, "level 3 off (search.max_level 2)"
        if search.transfer_metric is None:
            return False, "level 3 off (no search.transfer_metric)"
        if spec.task is None or spec.learner is None:
            return False, "level 3 off (the spec has no task and learner)"
        finished = self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        scores = [t.values[0] for t in finished if t.values and math.isfinite(t.values[0])]
        best = min([*scores, score])
        bound = search.level3_factor * best
        if score <= bound:
            return True, f"passed: S {score:.4g} <= {search.level3_factor:g} x best {best:.4g}"
        return False, f"stopped at level 2: S {score:.4g} > {search.level3_factor:g} x best {best:.4g}"

    # ---------------------------------------------------------------------------------- measuring

    @contextlib.contextmanager
    def _candidate_lock(self, spec: AbstractionSpec) -> Iterator[None]:
        lock = run_dir(spec, self.runs_dir) / "locks" / f"nrd-{train_key(spec)}.lock"
        with file_lock(lock, self.events, "training the same candidate"):
            yield

    def _earlier(self, key: str, exclude: int | None) -> list[FrozenTrial]:
        states = (TrialState.COMPLETE, TrialState.PRUNED)
        return [
            t
            for t in self.study.get_trials(deepcopy=False, states=states)
            if t.user_attrs.get("train_key") == key and t.number != exclude
        ]

    def measure_level2(self, spec: AbstractionSpec, number: int | None) -> dict[str, Any]:
        """Levels 1 and 2 and the cost, from an earlier trial of the same candidate or measured here."""
        key = train_key(spec)
        for earlier in self._earlier(key, number):
            if "level2" in earlier.user_attrs:
                return {**earlier.user_attrs["level2"], "reused": True, "reused_from": earlier.number}
        epochs, steps = spec.training.epochs, spec.training.batches_per_epoch

        def progress(kind: str, epoch: int, step: int, values: dict[str, float]) -> None:
            self.events.training(kind, epoch, step, values, epochs, steps)

        return level2(spec, self.runs_dir, progress)

    def earlier_level3(self, spec: AbstractionSpec, number: int | None) -> dict[str, Any] | None:
        """Level 3 of an earlier trial of the same candidate with the same transfer metric, or None."""
        metric = self.space.search.transfer_metric
        if metric is None:
            return None
        for earlier in self._earlier(train_key(spec), number):
            found = earlier.user_attrs.get("level3")
            if found and found.get("metric") == metric.model_dump(mode="json"):
                return {**found, "reused": True, "reused_from": earlier.number}
        return None

    def measure_level3(self, spec: AbstractionSpec, number: int | None) -> dict[str, Any]:
        """Level 3, from an earlier trial of the same candidate and metric or measured here."""
        metric = self.space.search.transfer_metric
        assert metric is not None
        found = self.earlier_level3(spec, number)
        if found is not None:
            return found
        self.events.say("  level 3: policy learning in the NRD, then transfer to the simulator "
                        "(the learner's output: level3.log in the policy directory)")  # fmt: skip
        result = level3(spec, self.runs_dir, metric, self.events.say, self.space.search.level3_seeds)
        return {**result, "metric": metric.model_dump(mode="json")}

    def deletion_tests(self, best: Params, level: int) -> dict[str, dict[str, Any]]:
        """Each kept group (and the context) of the best candidate removed, retrained and measured.

        Returns:
            Deleted name -> {"candidate", "level2", "level3" (when measured), "error" (when it failed)}.
        """
        out: dict[str, dict[str, Any]] = {}
        for name, params in self.space.deletions(best).items():
            label = self.space.label(params)
            self.events.say(f"deletion test: without {name} ({label})")
            entry: dict[str, Any] = {"candidate": label, "params": params}
            try:
                spec = compile_candidate(self.source, self.space, params, budget=True)
                with self._candidate_lock(spec):
                    entry["level2"] = self.measure_level2(spec, None)
                    if level >= 3 and self.space.search.deletion_level >= 3:
                        entry["level3"] = self.measure_level3(spec, None)
                    elif level >= 3 and (found := self.earlier_level3(spec, None)) is not None:
                        entry["level3"] = found  # a trial of the grid measured it already: shown, not rerun
            except Exception as exc:
                entry["error"] = one_line(exc)
                self.events.say(f"  deletion of {name} failed: {entry['error']}")
            out[name] = entry
        return out


def describe(attrs: dict[str, Any], values: list[float]) -> str:
    """What a completed trial measured, in one line."""
    text = f"level {attrs.get('level')}: S {values[0]:.4g}, {values[1] / 1e6:.3g} MFLOP/step, state dim {int(values[2])}"
    found = attrs.get("level3")
    if found:
        text += f", transfer {found['column']} {transfer_text(found)}"
    if attrs.get("level2", {}).get("reused"):
        text += " (reused)"
    return text
