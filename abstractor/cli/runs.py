"""`abstractor runs ...`: list the stage directories under a runs directory, and remove stale ones."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from abstractor.cli.common import console, handles_errors
from abstractor.inventory import StageDir, human_size, remove_dirs, scan, write_json
from abstractor.runs import DEFAULT_RUNS_DIR
from abstractor.staleness import Current, current_dirs, stale_dirs

app = typer.Typer(
    help="List the stage directories under a runs directory and remove those no spec points to.",
    no_args_is_help=True,
)

RunsDirOpt = Annotated[Path, typer.Option("--runs-dir", help="Root of the run directories.")]


def stage_table(dirs: Sequence[StageDir], title: str, current: bool = True) -> Table:
    """One row per directory: spec name, stage, key, size, age and (with `current`) whether it is current."""
    table = Table(title=title)
    for column in ("spec", "stage", "key"):
        table.add_column(column)
    table.add_column("size", justify="right")
    table.add_column("age", justify="right")
    if current:
        table.add_column("current")
    for d in dirs:
        row = [d.spec, d.stage, d.key or "—", human_size(d.size), d.to_json()["age"]]
        if current:
            row.append("—" if d.current is None else "[green]yes[/]" if d.current else "[yellow]no[/]")
        table.add_row(*row)
    return table


def _dirs(n: int, what: str = "") -> str:
    return f"{n} {what}director{'y' if n == 1 else 'ies'}"


def _measured(runs_dir: Path) -> list[StageDir]:
    with console.status(f"measuring {runs_dir} ...", spinner="dots"):
        return scan(runs_dir)


def _current(specs: Sequence[Path], runs_dir: Path) -> Current:
    with console.status("computing the current stage keys ...", spinner="dots") as status:
        return current_dirs(specs, runs_dir, lambda what: status.update(f"computing the {what} ..."))


@app.command("list")
@handles_errors
def list_command(
    specs: Annotated[
        list[Path] | None,
        typer.Argument(
            help="Spec files: mark which directories their current stage keys (every profile) point to.",
            show_default=False,
        ),
    ] = None,
    runs_dir: RunsDirOpt = DEFAULT_RUNS_DIR,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Also write the listing here as JSON.")
    ] = None,
) -> None:
    """List every stage directory <runs>/<spec name>/<stage>-<key>/ (and recordings/) with its size and age.

    With spec files, the `current` column says whether a current stage key of one of their profiles points
    to a directory of their spec names (`abstractor runs clean` removes the others).
    """
    dirs = _measured(runs_dir)
    if specs:
        _current(specs, runs_dir).mark(dirs)
    if not dirs:
        console.print(f"{runs_dir} holds no stage directories", highlight=False)
    else:
        total = human_size(sum(d.size for d in dirs))
        console.print(stage_table(dirs, f"{runs_dir}: {_dirs(len(dirs))}, {total}", current=bool(specs)))
    if json_path is not None:
        write_json(json_path, [d.to_json() for d in dirs])
        console.print(f"wrote {json_path}", highlight=False)


@app.command("clean")
@handles_errors
def clean_command(
    specs: Annotated[
        list[Path],
        typer.Argument(
            help="Spec files: their spec names' directories that no current stage key points to are removed.",
            show_default=False,
        ),
    ],
    runs_dir: RunsDirOpt = DEFAULT_RUNS_DIR,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Remove without asking.")] = False,
    older_than: Annotated[
        float,
        typer.Option(
            "--older-than",
            min=0.0,
            help="Keep stale directories touched within this many hours (a running job, e.g. one with -o "
            "overrides, may be writing them); 0 keeps none.",
        ),
    ] = 1.0,
) -> None:
    """Remove the stage directories of the specs' names that no current stage key of theirs points to.

    Current: the stages of the default profile and of every profile of each spec file (collect, train,
    learn, transfer, report, probe, refine and refine --control, search), what their refinements and
    policies name (a round's policy, NRD and slice, the transfer of each round's policy), and the stages
    of every candidate of a current search. recordings/, other spec names and anything that is not a
    stage directory are never removed; nor is a stale directory touched within --older-than hours. A run
    with -o overrides has other keys: its directories are stale once untouched. Prints what would go and
    asks first (unless --yes).
    """
    dirs = _measured(runs_dir)
    current = _current(specs, runs_dir)
    stale = stale_dirs(dirs, current, older_than * 3600)
    kept = [d for d in dirs if d.current]
    recent = [d for d in dirs if d.current is False and d not in stale]
    shown = ", ".join(sorted(current.names))
    if recent:
        console.print(f"keeping {_dirs(len(recent), 'stale ')} touched in the last {older_than:g} h",
                      highlight=False)  # fmt: skip
    if not stale:
        console.print(
            "nothing to remove" + ("" if recent else f": every directory of {shown} is current"),
            highlight=False,
        )
        return
    total = sum(d.size for d in stale)
    console.print(
        stage_table(stale, f"stale directories of {shown}: {len(stale)}, {human_size(total)}", False)
    )
    console.print(f"keeping {_dirs(len(kept), 'current ')} of {shown}", highlight=False)
    if not yes and not typer.confirm(f"remove {_dirs(len(stale))} ({human_size(total)})?"):
        console.print("nothing removed", highlight=False)
        return
    freed = remove_dirs(stale)
    console.print(f"[green]removed[/] {_dirs(len(stale))}, freed {human_size(freed)}", highlight=False)
