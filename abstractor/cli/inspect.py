"""`abstractor inspect PATH`: what a dataset, a stage directory or a spec's run folder holds."""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from abstractor.cli.common import console, handles_errors
from abstractor.errors import UsageError
from abstractor.inspection import (
    PRESSED,
    DatasetSummary,
    classify,
    dataset_figures,
    inspect_dataset,
    inspect_run_folder,
    inspect_stage,
)
from abstractor.inventory import human_age, human_size, write_json

ROUND_SHOWN = 3
"""Significant digits of the numbers in the tables."""


@handles_errors
def inspect_command(
    path: Annotated[
        Path,
        typer.Argument(
            help="A dataset (dataset.zarr, or the data-<key>/ or slice/ holding one), a stage directory "
            "(<stage>-<key>/, recordings/) or a spec's run folder (runs/<name>/).",
            show_default=False,
        ),
    ],
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Also write what is shown here as JSON.")
    ] = None,
    plot: Annotated[
        Path | None,
        typer.Option(
            help="A dataset's figures into this directory: coverage.png (the command pairs) and signals.png "
            "(a histogram per signal)."
        ),
    ] = None,
) -> None:
    """Show what PATH holds: a dataset's episodes, durations, signal ranges and command-pair coverage; a
    stage directory's files and key metrics; a run folder's stage directories."""
    kind = classify(path)
    if plot is not None and kind != "dataset":
        raise UsageError(f"--plot draws a dataset's figures, and {path} is not a dataset")
    if kind == "dataset":
        summary = _read_dataset(path)
        show_dataset(summary)
        data = summary.to_json()
        if plot is not None:
            for figure in dataset_figures(summary, plot):
                console.print(f"wrote {figure}", highlight=False)
    elif kind == "stage":
        data = inspect_stage(path)
        show_stage(data)
    else:
        data = inspect_run_folder(path)
        show_run_folder(data)
    if json_path is not None:
        write_json(json_path, data)
        console.print(f"wrote {json_path}", highlight=False)


def _read_dataset(path: Path) -> DatasetSummary:
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=True, disable=not console.is_terminal) as bar:  # fmt: skip
        task = bar.add_task("reading episodes", total=None)
        return inspect_dataset(path, lambda done, total: bar.update(task, completed=done, total=total))


def _num(value: Any) -> str:
    """A table cell: numbers to `ROUND_SHOWN` significant digits, None as "—"."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.{ROUND_SHOWN}g}" if value == value else "nan"
    return str(value)


def _table(title: str, columns: list[str], rows: list[list[Any]], left: int = 1) -> Table:
    """A table whose first `left` columns are text and the others numbers."""
    table = Table(title=title)
    for k, column in enumerate(columns):
        table.add_column(column, justify="left" if k < left else "right")
    for row in rows:
        table.add_row(*(cell if isinstance(cell, str) else _num(cell) for cell in row))
    return table


def show_dataset(summary: DatasetSummary) -> None:
    """Episodes per regime and split with durations, families, signal ranges, commands and their pairs."""
    total = sum(sum(s.values()) for s in summary.episodes.values())
    console.print(f"dataset {summary.path}: collection key {summary.collection_key}, {total} episodes, "
                  f"{summary.samples} samples every {summary.sample_dt:g} s", highlight=False)  # fmt: skip
    splits = sorted({s for by_split in summary.episodes.values() for s in by_split})
    rows = []
    for regime, by_split in summary.episodes.items():
        d = summary.durations[regime]
        discarded = None if summary.discarded is None else sum(summary.discarded.get(regime, {}).values())
        rows.append([regime, summary.held_out[regime], *(by_split.get(s, 0) for s in splits),
                     sum(by_split.values()), d["min"], d["mean"], d["max"], summary.terminated[regime],
                     discarded])  # fmt: skip
    columns = ["regime", "held out", *splits, "total", "min s", "mean s", "max s", "ended early", "discarded"]
    console.print(_table("episodes per regime and split, durations", columns, rows))
    for regime, reasons in (summary.discarded or {}).items():
        if reasons:
            detail = "; ".join(f"{n}× {reason}" for reason, n in reasons.items())
            console.print(f"{regime}: discarded attempts: {detail}", highlight=False)
    regimes = list(summary.episodes)
    console.print(_table("episode families", ["family", *regimes],
                         [[f, *(by.get(g, 0) for g in regimes)] for f, by in summary.families.items()]))  # fmt: skip
    rows = [
        [name, s["unit"], s["kind"], s["min"], s["max"], s["mean"]] for name, s in summary.signals.items()
    ]
    console.print(
        _table("signals over every sample", ["signal", "unit", "kind", "min", "max", "mean"], rows, 3)
    )
    rows = [[name, f"[{_num(r['range'][0])}, {_num(r['range'][1])}]", r["default"], *summary.commands[name].values(),
             100 * summary.pressed[name]] for name, r in summary.ranges.items()]  # fmt: skip
    console.print(_table("commands applied", ["command", "range", "default", "min", "max", "mean", "pressed %"],
                         rows, 2))  # fmt: skip
    rows = [[pair, 100 * share] for pair, share in summary.pairs.items()]
    console.print(_table(f"command-pair coverage: samples with both pressed (more than {100 * PRESSED:g} % "
                         "of the range from the default)", ["pair", "both pressed %"], rows))  # fmt: skip


def _flat(data: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """Dotted keys and scalar values of nested mappings (lists shown by their length)."""
    if isinstance(data, Mapping):
        return [item for k, v in data.items() for item in _flat(v, f"{prefix}{k}.")]
    if isinstance(data, list):
        return [(prefix.rstrip("."), f"{len(data)} items")]
    return [(prefix.rstrip("."), data)]


def _pairs(title: str, data: Any, skip: tuple[str, ...] = ()) -> Table:
    rows = [[k, v] for k, v in _flat(data) if not k.startswith(skip)]
    return _table(title, ["", "value"], [[k, v if isinstance(v, str) else _num(v)] for k, v in rows])


def show_stage(data: dict[str, Any]) -> None:
    """A stage directory's files and its key metrics (`abstractor.inspection.stage_metrics`)."""
    console.print(f"{data['path']}: stage {data['stage']}" + (f", key {data['key']}" if data["key"] else "")
                  + f", {data['size']}, modified {data['age']} ago", highlight=False)  # fmt: skip
    now = time.time()
    files = [[f["name"], f["size"], human_age(now - f["modified"])] for f in data["files"]]
    console.print(_table(f"{len(files)} entries", ["name", "size", "age"], files))
    metrics = data["metrics"]
    for name in ("selection", "last_epoch", "done", "throughput", "divergence", "summary"):
        if name in metrics:
            skip = (
                tuple(f"one_step.{g}." for g in metrics[name].get("one_step", {}))
                if name == "last_epoch"
                else ()
            )
            label = {"last_epoch": f"last line of metrics.jsonl ({metrics.get('epochs_logged')} lines)",
                     "summary": "summary.json", "divergence": "learn_summary.json totals"}.get(name, f"{name}.json")  # fmt: skip
            console.print(_pairs(label, metrics[name], skip))
    if "iterations" in metrics:
        console.print(f"learner iterations logged: {metrics['iterations']}", highlight=False)
    for battery, summary in metrics.get("batteries", {}).items():
        console.print(_groups(f"transfer, {battery}", summary))
    if "nrd_battery" in metrics:
        nrd = metrics["nrd_battery"]
        console.print(_groups(f"the {nrd['battery']} battery inside the NRD ({nrd['nrd']})", nrd["summary"]))
    if "rounds" in metrics:
        rounds = metrics["rounds"]
        columns = metrics.get("columns") or sorted({k for r in rounds for k in r})
        table = Table(title=f"refinement rounds ({len(rounds)})")
        table.add_column("")
        for record in rounds:
            table.add_column(f"round {record['round']}", justify="right")
        for column in (c for c in columns if c != "round"):
            table.add_row(column, *(_num(r.get(column)) if not isinstance(r.get(column), dict) else "…"
                                    for r in rounds))  # fmt: skip
        console.print(table)


def _groups(title: str, summary: Mapping[str, Mapping[str, Any]]) -> Table:
    columns = list(dict.fromkeys(k for row in summary.values() for k in row))
    rows = [[group, *(row.get(c) for c in columns)] for group, row in summary.items()]
    return _table(title, ["group", *(c.replace("_", " ") for c in columns)], rows)


def show_run_folder(data: dict[str, Any]) -> None:
    """Each stage directory of a spec's run folder, with its size and age."""
    rows = [[d["stage"], d["key"] or "—", d["size"], d["age"]] for d in data["stages"]]
    title = f"{data['path']}: spec {data['spec']}, {len(rows)} directories, {human_size(data['size_bytes'])}"
    console.print(_table(title, ["stage", "key", "size", "age"], rows, 2))
