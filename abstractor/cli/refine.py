"""`abstractor refine`: on-policy refinement rounds (see `abstractor.refine`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from abstractor.cli.common import console, handles_errors
from abstractor.cli.spec import OverrideOpt, ProfileOpt, SpecPath
from abstractor.cli.train import RunsOpt
from abstractor.spec import load_spec


@handles_errors
def refine_command(
    spec: SpecPath,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    runs_dir: RunsOpt = Path("runs"),
    rounds: Annotated[int | None, typer.Option(min=1, help="Rounds to run (default: refine.rounds).")] = None,
    control: Annotated[
        bool, typer.Option(help="The control run: each round adds ordinary excitation episodes instead.")
    ] = False,
) -> None:
    """Refine the NRD where the policy goes: simulate the policy, add its episodes, retrain, re-learn, transfer."""
    from abstractor.refine import refine

    path = refine(load_spec(spec, profile, override or []), runs_dir, rounds, control,
                  say=lambda m: console.print(m, highlight=False))  # fmt: skip
    show(path)


def show(path: Path) -> None:
    """The per-round table of a ``refine.json`` (`abstractor.refine.round_rows`)."""
    from abstractor.refine import round_rows

    data = json.loads(path.read_text())
    rows, columns = round_rows(data["rounds"])
    table = Table(title=f"refine{' (control)' if data['control'] else ''} ({path})")
    table.add_column("")
    for row in rows:
        table.add_column(f"round {row['round']}", justify="right")
    for column in columns[1:]:  # one line per quantity, one column per round
        table.add_row(column, *(_cell(row.get(column)) for row in rows))
    console.print(table)
    console.print(f"report: {path.parent / 'report.html'}", highlight=False)


def _cell(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)
