"""`abstractor probe`: the constant-command battery, the NRD against the simulator."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from abstractor.cli.common import console, handles_errors
from abstractor.cli.spec import OverrideOpt, ProfileOpt, SpecPath
from abstractor.spec import load_spec

ProbeRunsOpt = Annotated[Path, typer.Option("--runs", "--runs-dir", help="Root of the run directories.")]


@handles_errors
def probe_command(
    spec: SpecPath,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    runs_dir: ProbeRunsOpt = Path("runs"),
    seconds: Annotated[
        float | None,
        typer.Option(
            help="How long each probe holds its command; default: the first selection horizon, at most 5 s."
        ),
    ] = None,
    levels: Annotated[
        int,
        typer.Option(
            help="Levels per side of each action's default: k/N of the way to each end of its range."
        ),
    ] = 2,
    regime: Annotated[
        list[str] | None,
        typer.Option(
            help="Regime to probe (repeatable); default: every training regime that is not held out."
        ),
    ] = None,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Write every probe's metrics here; default: probe.json.")
    ] = None,
    plot: Annotated[
        Path | None,
        typer.Option(help="Write the ranking PNG here, coverage.png beside it; default: probe.png."),
    ] = None,
    top: Annotated[int, typer.Option(help="Probes printed, worst first.")] = 15,
    nrd: Annotated[
        Path | None,
        typer.Option(
            help="Probe this training directory's selected NRD instead (e.g. a refine round's nrd/); "
            "outputs go to its probe/."
        ),
    ] = None,
) -> None:
    """Hold every action alone and every pair of actions from rest and moving; rank where the NRD diverges.

    Each probe runs in the simulator and in the trained, selected NRD (training it first if needed) from
    the same warm start. Writes probe.json, probe.png and coverage.png under
    <runs>/<spec name>/probe-<NRD key>/.
    """
    from abstractor.probe import probe_dir, run_probes, write_outputs

    resolved = load_spec(spec, profile, override or [])
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=True) as bar:  # fmt: skip
        task = bar.add_task("probes", total=None)

        def progress(what: str, done: int, total: int) -> None:
            bar.update(task, description=what, completed=done, total=total)

        result = run_probes(resolved, runs_dir, seconds, levels, regime, progress, nrd)
    paths = write_outputs(result, probe_dir(resolved, runs_dir, nrd), json_path, plot)
    unit = "m" if not result.positions[0].endswith("/std") else "σ"
    table = Table(
        title=f"NRD vs simulator: {len(result.outcomes)} probes held {result.seconds:g} s, "
        f"the worst {min(top, len(result.outcomes))} by final position error"
    )
    for column in ("#", "regime", "start", "command"):
        table.add_column(column, justify="right" if column == "#" else "left")
    for column in (f"pos error ({unit})", f"sim dist ({unit})", "err/dist", "state RMS (σ)", "disagreement"):
        table.add_column(column, justify="right")
    for k, o in enumerate(result.outcomes[:top]):
        note = "" if o.sim_status == "ok" else f" ({o.sim_status})"
        table.add_row(
            str(k + 1),
            o.regime,
            o.start,
            o.label + note,
            f"{o.position_error:.3f}",
            f"{o.distance:.3f}",
            "-" if o.err_per_distance is None else f"{100 * o.err_per_distance:.1f} %",
            f"{o.state_rmse:.3f}",
            "-" if not o.disagreement else f"{o.disagreement:.4f}",
        )
    console.print(table)
    for name, starts in result.starts.items():
        console.print(f"{name}: moving start = {starts['moving']['source']}", highlight=False)
    for path in paths.values():
        console.print(f"wrote {path}", highlight=False)
