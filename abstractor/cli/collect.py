"""`abstractor collect SPEC`: record the dataset of a spec (resumable, parallel)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from abstractor.cli.common import console, handles_errors
from abstractor.cli.spec import OverrideOpt, ProfileOpt, SpecPath
from abstractor.data import CollectionProgress, CollectionReport, collect
from abstractor.runs import DEFAULT_RUNS_DIR
from abstractor.spec import load_spec

RunsDirOpt = Annotated[Path, typer.Option("--runs-dir", help="Root of the run directories.")]
WorkersOpt = Annotated[
    int | None,
    typer.Option("--workers", "-w", min=1, help="Collector processes (default: collection.workers)."),
]


def _describe(state: CollectionProgress) -> str:
    regimes = ", ".join(f"{name} {count}" for name, count in sorted(state.per_regime.items()))
    return f"episodes ({regimes or 'none yet'}; {state.discarded} discarded)"


def print_report(report: CollectionReport) -> None:
    """Print the per-regime summary table of a collection."""
    table = Table(title=f"dataset {report.key}")
    for column in ("regime", "episodes", "transitions", "discarded"):
        table.add_column(column, justify="left" if column in ("regime", "discarded") else "right")
    for regime, count in report.episodes.items():
        reasons = report.discarded.get(regime, {})
        total = sum(reasons.values())
        detail = "; ".join(f"{n}× {reason}" for reason, n in reasons.items())
        table.add_row(
            regime,
            str(count),
            str(report.transitions[regime]),
            f"{total}" + (f" ({detail})" if detail else ""),
        )
    table.add_row(
        "[bold]total[/]",
        str(sum(report.episodes.values())),
        str(sum(report.transitions.values())),
        str(sum(sum(r.values()) for r in report.discarded.values())),
    )
    console.print(table)


@handles_errors
def collect_command(
    spec: SpecPath,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    runs_dir: RunsDirOpt = DEFAULT_RUNS_DIR,
    workers: WorkersOpt = None,
) -> None:
    """Simulate the spec's episodes and write its dataset; rerun to resume an interrupted one."""
    resolved = load_spec(spec, profile, override or [])
    with Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    ) as bar:
        task = bar.add_task("episodes", total=None)

        def update(state: CollectionProgress) -> None:
            bar.update(task, total=state.total, completed=state.done, description=_describe(state))

        report = collect(resolved, runs_dir, workers=workers, progress=update)
    if report.up_to_date:
        console.print(
            f"[green]up to date[/]: {report.path} ({sum(report.episodes.values())} episodes)", highlight=False
        )
        return
    print_report(report)
    console.print(
        f"[green]collected[/] {report.collected} episode(s) in {report.wall_s:.1f} s: {report.path}",
        highlight=False,
    )
