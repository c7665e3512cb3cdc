"""`abstractor search`: the command; what it prints is in `abstractor.cli.search_output`.

The search machinery (and torch with it) is imported when the command runs, so that `abstractor spec
schema` and `--help` work where torch is not importable.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from abstractor.cli.common import handles_errors
from abstractor.cli.spec import OverrideOpt, ProfileOpt, SpecPath
from abstractor.cli.train import RunsOpt


@handles_errors
def search_command(
    spec: SpecPath,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    runs_dir: RunsOpt = Path("runs"),
    storage: Annotated[
        str | None,
        typer.Option(
            help="Optuna storage URL shared by workers (postgresql://user@host/db); default: "
            "an SQLite file in the search directory."
        ),
    ] = None,
    study: Annotated[str | None, typer.Option(help="Study name; default: <spec name>-<search key>.")] = None,
    n_trials: Annotated[
        int | None, typer.Option("--n-trials", min=1, help="Trials of the whole study (search.n_trials).")
    ] = None,
    deletion: Annotated[
        bool,
        typer.Option("--deletion/--no-deletion", help="Deletion test of each group of the best candidate."),
    ] = True,
) -> None:
    """Search the candidate abstractions of the spec's search: section (Optuna; run it on many machines
    with one --storage): train each, climb one-step → open-loop → closed-loop for the promising ones,
    print the ranking (Pareto front first) and the deletion table, write the best spec as YAML."""
    from abstractor.cli.search_output import RichEvents, print_deletion, print_ranking
    from abstractor.search import SpecSource, run_search
    from abstractor.search.space import SearchSpace

    source = SpecSource(spec, profile, tuple(override or []))
    # Bound to this stdout (level 3 sends the learner's own prints to a log file meanwhile); a file or a
    # pipe gets 200 columns rather than 80, so that the tables and paths stay readable.
    out = Console(file=sys.stdout)
    if not out.is_terminal:
        out = Console(file=sys.stdout, width=200)
    with RichEvents(out) as events:
        result = run_search(source, runs_dir, storage=storage, study_name=study, n_trials=n_trials,
                            deletion=deletion, events=events)  # fmt: skip
    space = SearchSpace.of(source.load())
    print_ranking(out, result, space)
    if result.deletion:
        print_deletion(out, result)
    tally = ", ".join(f"{v} {k.lower()}" for k, v in result.counts.items() if v)
    out.print(f"trials: {tally}", highlight=False)
    out.print(f"best spec: {result.best_spec}", highlight=False)
    out.print(f"figures: {', '.join(str(p) for p in result.figures)}", highlight=False)
    out.print(f"report: {result.report}", highlight=False)
    out.print(f"storage: {result.storage} (study '{result.study}'; browse it with `optuna-dashboard {result.storage}`)",
                  highlight=False)  # fmt: skip
