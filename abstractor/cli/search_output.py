"""What `abstractor search` shows: progress of the trials, the ranking and the deletion table."""

from __future__ import annotations

import math
from types import TracebackType

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
from rich.table import Table

from abstractor.data import CollectionProgress
from abstractor.search import SearchEvents, SearchResult
from abstractor.search.hierarchy import transfer_text
from abstractor.search.outputs import change, percent
from abstractor.search.space import SearchSpace


class RichEvents(SearchEvents):
    """Progress bars for collection and NRD training, one line per trial event."""

    def __init__(self, out: Console) -> None:
        self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=out)  # fmt: skip
        self.collect_task: TaskID | None = None
        self.train_task: TaskID | None = None
        self.current = ""
        self.last_waiting = 0

    def __enter__(self) -> RichEvents:
        self.progress.start()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.progress.stop()

    def say(self, text: str) -> None:
        self.progress.console.print(text, highlight=False)

    def collecting(self, progress: CollectionProgress) -> None:
        if self.collect_task is None:
            self.collect_task = self.progress.add_task(
                "collecting the dataset", total=progress.total, info=""
            )
        self.progress.update(
            self.collect_task, completed=progress.done, info=f"{progress.discarded} discarded"
        )

    def trial_started(self, number: int, label: str) -> None:
        self.current = f"trial {number}"
        self.say(f"trial {number}: {label}")

    def training(
        self, kind: str, epoch: int, step: int, values: dict[str, float], epochs: int, steps: int
    ) -> None:
        if self.train_task is None:
            self.train_task = self.progress.add_task("", total=epochs * steps, info="")
        if kind == "train":
            self.progress.update(self.train_task, total=epochs * steps, completed=epoch * steps + step,
                                 description=f"{self.current}: NRD epoch {epoch + 1}/{epochs}",
                                 info=f"loss {values['loss']:.4f}")  # fmt: skip
        else:
            self.say(
                f"  epoch {epoch + 1}/{epochs}: val loss {values['val_loss']:.4f}, score S {values['score']:.4f}"
            )

    def trial_finished(self, number: int, state: str, text: str) -> None:
        color = {"COMPLETE": "green", "PRUNED": "yellow", "FAIL": "red"}.get(state, "white")
        self.progress.console.print(f"trial {number} [{color}]{state}[/]: {text}", highlight=False)

    def waiting(self, running: int) -> None:
        if running != self.last_waiting:
            self.say(f"waiting for {running} trial(s) running on other workers")
        self.last_waiting = running


def _number(value: float, digits: int = 4) -> str:
    return f"{value:.{digits}g}" if math.isfinite(value) else "—"


def print_ranking(out: Console, result: SearchResult, space: SearchSpace) -> None:
    """The trials, Pareto front first; * marks the best candidate."""
    table = Table(
        title=f"abstraction search '{result.study}': ranking (front 1 = Pareto front of S, FLOPs, state dim)"
    )
    for column in ["trial", "front", "level", "candidate", "state dim", "MFLOP/step", "S",
                   *[f"{r} err/dist" for r in result.regimes]]:  # fmt: skip
        table.add_column(column, justify="left" if column == "candidate" else "right")
    metric = space.search.transfer_metric
    table.add_column(f"transfer {metric.column}" if metric else "transfer", justify="right")
    table.add_column("gate / error")
    for r in result.rows:
        mark = " *" if result.best is not None and r.number == result.best.number else ""
        table.add_row(
            f"{r.number}{mark}", str(r.front or ""), "" if r.level is None else str(r.level), r.label,
            str(r.state_dim or ""), _number(r.step_flops / 1e6, 3), _number(r.score),
            *[percent(r.err_per_distance.get(g, math.nan)) for g in result.regimes],
            transfer_text(r.transfer), r.error or r.gate or r.state.lower(),
        )  # fmt: skip
    out.print(table)


def print_deletion(out: Console, result: SearchResult) -> None:
    """The paper's ablation table: each group of the best candidate removed and retrained."""
    best = result.deletion[0]
    table = Table(
        title=f"deletion tests of the best candidate (trial {result.best.number if result.best else ''})"
    )
    for column in ["without", "state dim", "S", *[f"{r} err/dist" for r in result.regimes], "one-step loss",
                   "transfer"]:  # fmt: skip
        table.add_column(column, justify="left" if column == "without" else "right")
    for row in result.deletion:
        m, c = row["metrics"], row["change"]
        if row["error"]:
            table.add_row(row["deleted"], "", row["error"], *[""] * (len(result.regimes) + 2))
            continue
        cells = []
        for name in (
            "score",
            *[f"err_per_distance.{g}" for g in result.regimes],
            "one_step_loss",
            "transfer",
        ):
            shown = percent if name.startswith("err_per") else _number
            if not row["deleted"]:
                cells.append(shown(m.get(name, math.nan)))
            elif math.isfinite(m.get(name, math.nan)):
                cells.append(
                    f"{shown(best['metrics'].get(name, math.nan))} → {shown(m[name])} ({change(c.get(name, math.nan))})"
                )
            else:
                cells.append("")
        table.add_row(row["deleted"] or "— (best)", str(row["state_dim"] or ""), *cells)
    out.print(table)
