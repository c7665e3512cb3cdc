"""Search figures (matplotlib, headless): Pareto front, optimization history, parameter importances."""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import optuna
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from abstractor.search.results import TrialRow
from abstractor.search.study import OBJECTIVES

LEVEL_COLORS = {2: "#6a8caf", 3: "#d1495b"}
"""Marker colour by the highest level a trial reached (2 open-loop, 3 closed-loop transfer)."""


def _save(fig: Figure, path: Path) -> Path:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.png")  # concurrent workers write the same figures
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)
    return path


def pareto_figure(rows: list[TrialRow], best: TrialRow | None, path: Path) -> Path:
    """Fidelity S against NRD step FLOPs and against the state dimension; the Pareto front joined."""
    done = [r for r in rows if r.state == "COMPLETE" and math.isfinite(r.score)]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, (x_of, xlabel) in zip(
        axes,
        ((lambda r: r.step_flops / 1e6, "NRD step cost (MFLOP per dynamics step)"),
         (lambda r: float(r.state_dim or 0), "state dimension")),
        strict=True,
    ):  # fmt: skip
        for level, color in LEVEL_COLORS.items():
            pts = [r for r in done if (r.level or 0) == level]
            if pts:
                ax.scatter([x_of(r) for r in pts], [r.score for r in pts], c=color, s=36, label=f"level {level}",
                           edgecolors=["k" if r.front == 1 else "none" for r in pts])  # fmt: skip
        front = _front_2d(done, x_of)
        if front:
            ax.step([x_of(r) for r in front], [r.score for r in front], where="post", color="k", lw=1, alpha=0.6,
                    label="Pareto front (2-D)")  # fmt: skip
        for r in done:
            ax.annotate(
                str(r.number), (x_of(r), r.score), fontsize=7, xytext=(3, 3), textcoords="offset points"
            )
        if best is not None and best in done:
            ax.scatter(
                [x_of(best)],
                [best.score],
                marker="*",
                s=220,
                c="gold",
                edgecolors="k",
                zorder=5,
                label="best",
            )
        ax.set_xlabel(xlabel)
        ax.set_ylabel("open-loop score S (err/dist)")
        if (
            done
            and min(r.score for r in done) > 0
            and max(r.score for r in done) > 10 * min(r.score for r in done)
        ):
            ax.set_yscale("log")
        ax.legend(fontsize=8)
    fig.suptitle("abstraction search: fidelity vs cost (black edge: on the 3-objective Pareto front)")
    fig.tight_layout()
    return _save(fig, path)


def _front_2d(rows: list[TrialRow], x_of: Callable[[TrialRow], float]) -> list[TrialRow]:
    front, best = [], math.inf
    for r in sorted(rows, key=lambda r: (x_of(r), r.score)):
        if r.score < best:
            front.append(r)
            best = r.score
    return front


def history_figure(rows: list[TrialRow], path: Path) -> Path:
    """S per trial number (colour: level reached; x: failed or pruned) and the best S so far."""
    fig, ax = plt.subplots(figsize=(7, 4))
    ordered = sorted(rows, key=lambda r: r.number)
    finite = [r.score for r in ordered if math.isfinite(r.score)]
    top = max(finite) * 1.2 if finite else 1.0
    best, xs, ys = math.inf, [], []
    for r in ordered:
        if r.state == "COMPLETE" and math.isfinite(r.score):
            ax.scatter([r.number], [r.score], c=LEVEL_COLORS.get(r.level or 2, "#6a8caf"), s=36)
            best = min(best, r.score)
        elif r.state in ("FAIL", "PRUNED"):
            ax.scatter([r.number], [r.score if math.isfinite(r.score) else top], marker="x", c="k", s=36)
        if math.isfinite(best):
            xs.append(r.number)
            ys.append(best)
    if xs:
        ax.step(xs, ys, where="post", color="k", lw=1, label="best S so far")
    for level, color in LEVEL_COLORS.items():
        ax.scatter([], [], c=color, s=36, label=f"level {level}")
    ax.scatter([], [], marker="x", c="k", label="failed / pruned")
    ax.legend(fontsize=8)
    ax.set_xlabel("trial")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("open-loop score S (err/dist)")
    ax.set_title("optimization history")
    fig.tight_layout()
    return _save(fig, path)


def importance_figure(study: optuna.Study, path: Path) -> Path:
    """fANOVA importance of each searched param for each objective (needs two completed candidates)."""
    done = [t for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))]
    distinct = {tuple(sorted(t.params.items())) for t in done}
    fig, ax = plt.subplots(figsize=(7, 4))
    importances: dict[str, dict[str, float]] = {}
    if len(distinct) >= 2 and done and done[0].params:
        for i, name in enumerate(OBJECTIVES):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    importances[name] = optuna.importance.get_param_importances(
                        study,
                        target=lambda t, i=i: t.values[i],  # type: ignore[misc]
                    )
            except (RuntimeError, ValueError):
                continue
    if importances:
        params = sorted({p for values in importances.values() for p in values})
        width = 0.8 / len(importances)
        for k, (name, values) in enumerate(importances.items()):
            ax.barh([j + k * width for j in range(len(params))], [values.get(p, 0.0) for p in params],
                    height=width, label=name)  # fmt: skip
        ax.set_yticks([j + 0.4 - width / 2 for j in range(len(params))], params)
        ax.set_xlabel("importance (fANOVA)")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "parameter importances need at least two\ncompleted trials of different candidates",
                ha="center", va="center", transform=ax.transAxes)  # fmt: skip
        ax.set_axis_off()
    ax.set_title("parameter importances")
    fig.tight_layout()
    return _save(fig, path)
