"""A study's results: trial rows, Pareto fronts, the ranking, the best candidate and the deletion table.

Ranking: completed trials by Pareto front over the three objectives (fidelity S, NRD step FLOPs, state
dimension; front 1 is non-dominated), then, within a front, trials that reached level 3 first, by
transfer error, then by S; pruned and failed trials follow. Level 3 is a gate-limited extra measurement,
not an objective, because Optuna needs every completed trial to report every objective.

Best: the most faithful candidate, closed loop first — the lowest transfer error among trials that reached
level 3 (ties by S), or the lowest S when no trial did. The Pareto front shows what cheaper candidates cost
in fidelity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from abstractor.search.hierarchy import transfer_error
from abstractor.search.space import Params, SearchSpace
from abstractor.search.study import counted


@dataclass
class TrialRow:
    """One counted trial of the study, flattened."""

    number: int
    state: str
    params: Params
    label: str
    level: int | None = None
    score: float = math.nan
    step_flops: float = math.nan
    state_dim: int | None = None
    err_per_distance: dict[str, float] = field(default_factory=dict)
    one_step_loss: float = math.nan
    transfer: dict[str, Any] | None = None
    gate: str = ""
    error: str = ""
    front: int | None = None
    reused: bool = False
    retry_of: int | None = None

    @property
    def transfer_error(self) -> float:
        return transfer_error(self.transfer)

    @property
    def values(self) -> tuple[float, float, float]:
        return (self.score, self.step_flops, float(self.state_dim or 0))

    def as_dict(self) -> dict[str, Any]:
        return {
            "number": self.number, "state": self.state, "front": self.front, "level": self.level,
            "candidate": self.label, "params": self.params, "score": self.score,
            "step_flops": self.step_flops, "state_dim": self.state_dim,
            "err_per_distance": self.err_per_distance, "one_step_loss": self.one_step_loss,
            "transfer": self.transfer, "gate": self.gate, "error": self.error, "reused": self.reused,
            "retry_of": self.retry_of,
        }  # fmt: skip


def trial_row(trial: FrozenTrial, space: SearchSpace) -> TrialRow:
    attrs = trial.user_attrs
    level2: dict[str, Any] = attrs.get("level2") or {}
    row = TrialRow(
        number=trial.number,
        state=trial.state.name,
        params=dict(trial.params),
        label=attrs.get("candidate") or space.label(dict(trial.params)),
        level=attrs.get("level"),
        score=float(level2.get("score", math.nan)),
        step_flops=float(level2.get("step_flops", math.nan)),
        state_dim=level2.get("state_dim"),
        err_per_distance=dict(level2.get("err_per_distance", {})),
        one_step_loss=float(level2.get("one_step_loss", math.nan)),
        transfer=attrs.get("level3"),
        gate=attrs.get("gate") or attrs.get("infeasible") or "",
        error=attrs.get("error") or "",
        reused=bool(level2.get("reused")),
        retry_of=trial.system_attrs.get("failed_trial"),
    )
    return row


def study_rows(study: optuna.Study, space: SearchSpace) -> list[TrialRow]:
    """The counted trials of `study` (no surplus, no superseded), with Pareto fronts, ranked."""
    rows = [trial_row(t, space) for t in counted(study.get_trials(deepcopy=False))]
    assign_fronts([r for r in rows if r.state == "COMPLETE"])
    return ranking(rows)


def dominates(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(x <= y for x, y in zip(a, b, strict=True)) and any(x < y for x, y in zip(a, b, strict=True))


def assign_fronts(rows: list[TrialRow]) -> None:
    """Non-dominated sorting: front 1 is the Pareto front, front 2 the front without it, and so on."""
    left, front = list(rows), 1
    while left:
        layer = [r for r in left if not any(dominates(o.values, r.values) for o in left if o is not r)]
        for r in layer:
            r.front = front
        left = [r for r in left if r.front is None]
        front += 1


def _nan_last(value: float) -> float:
    return value if math.isfinite(value) else math.inf


def ranking(rows: list[TrialRow]) -> list[TrialRow]:
    """Completed trials by (front, level 3 first, transfer error, S); then pruned, failed, unfinished."""
    order = {"COMPLETE": 0, "PRUNED": 1, "FAIL": 2}

    def key(r: TrialRow) -> tuple[Any, ...]:
        return (order.get(r.state, 3), r.front or 0, -(r.level or 0), _nan_last(r.transfer_error),
                _nan_last(r.score), r.number)  # fmt: skip

    return sorted(rows, key=key)


def best_row(rows: list[TrialRow]) -> TrialRow | None:
    """The lowest transfer error among level-3 trials (ties by S), else the lowest S; None without any."""
    done = [r for r in rows if r.state == "COMPLETE" and math.isfinite(r.score)]
    closed = [r for r in done if math.isfinite(r.transfer_error)]
    if closed:
        return min(closed, key=lambda r: (r.transfer_error, r.score, r.number))
    return min(done, key=lambda r: (r.score, r.number)) if done else None


def relative_change(new: float, old: float) -> float:
    """(new - old) / |old|, NaN when undefined."""
    if not (math.isfinite(new) and math.isfinite(old)) or old == 0:
        return math.nan
    return (new - old) / abs(old)


def deletion_rows(best: TrialRow, tests: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The deletion table: the best candidate, then one row per deleted group with each metric's change."""
    reference = {
        "score": best.score,
        "one_step_loss": best.one_step_loss,
        **{f"err_per_distance.{r}": v for r, v in best.err_per_distance.items()},
        "transfer": best.transfer["value"] if best.transfer else math.nan,
    }
    rows = [{"deleted": "", "candidate": best.label, "state_dim": best.state_dim, "metrics": reference,
             "change": {}, "error": ""}]  # fmt: skip
    for name, test in tests.items():
        level2, level3 = test.get("level2") or {}, test.get("level3")
        metrics = {
            "score": float(level2.get("score", math.nan)),
            "one_step_loss": float(level2.get("one_step_loss", math.nan)),
            **{f"err_per_distance.{r}": float(v) for r, v in level2.get("err_per_distance", {}).items()},
            "transfer": float(level3["value"]) if level3 else math.nan,
        }
        change = {k: relative_change(v, reference.get(k, math.nan)) for k, v in metrics.items()}
        rows.append({"deleted": name, "candidate": test["candidate"], "state_dim": level2.get("state_dim"),
                     "metrics": metrics, "change": change, "error": test.get("error", "")})  # fmt: skip
    return rows


def counts(study: optuna.Study) -> dict[str, int]:
    """Trials per state, surplus and superseded ones apart."""
    trials = study.get_trials(deepcopy=False)
    kept = counted(trials)
    out = {state.name: sum(t.state == state for t in kept) for state in TrialState}
    out = {k: v for k, v in out.items() if v}
    out["superseded"] = len({t.number for t in trials} - {t.number for t in kept} - _surplus(trials))
    out["surplus"] = len(_surplus(trials))
    return out


def _surplus(trials: list[FrozenTrial]) -> set[int]:
    return {t.number for t in trials if t.user_attrs.get("surplus")}
