"""`abstractor learn`, `abstractor transfer` and `abstractor run`."""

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
def learn_command(spec: SpecPath, profile: ProfileOpt = None, override: OverrideOpt = None,
                  runs_dir: RunsOpt = Path("runs")) -> None:  # fmt: skip
    """Train the policy inside the frozen, selected NRD (training the NRD first if needed)."""
    from abstractor.stages import ensure_policy

    out = ensure_policy(load_spec(spec, profile, override or []), runs_dir)
    console.print(f"policy exported under {out}", highlight=False)
    print_throughput(out)


def print_throughput(policy: Path) -> None:
    """The dynamics steps/s of a policy's learning, update included (its `throughput.json`)."""
    path = policy / "throughput.json"
    if path.is_file():
        t = json.loads(path.read_text())
        console.print(f"learning: {t['dynamics_steps_per_s']:,.0f} dynamics steps/s inside the NRD, update included "
                      f"({t['num_envs']} envs, {t['wall_s'] / 60:.1f} min)", highlight=False)  # fmt: skip


@handles_errors
def transfer_command(
    spec: SpecPath,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    runs_dir: RunsOpt = Path("runs"),
    policy: Annotated[Path | None, typer.Option(help="A policy directory; default: this spec's.")] = None,
) -> None:
    """Run the policy, unchanged, in the simulator on fresh rest-start references of every regime."""
    from abstractor.stages import ensure_transfer

    out = ensure_transfer(load_spec(spec, profile, override or []), runs_dir, policy,
                   say=lambda m: console.print(m, highlight=False))  # fmt: skip
    print_transfer(out)


def print_transfer(path: Path) -> None:
    """Each battery's summary table of a `transfer.json`."""
    data = json.loads(path.read_text())
    batteries = data.get("batteries") or {"references": {"summary": data["summary"]}}
    for name, battery in batteries.items():
        summary = battery["summary"]
        columns = list(dict.fromkeys(k for row in summary.values() for k in row))
        table = Table(title=f"closed-loop transfer, {name} ({path})")
        table.add_column("group")
        for column in columns:
            table.add_column(column.replace("_", " "), justify="right")
        for group, row in summary.items():
            table.add_row(group, *(_cell(row.get(c)) for c in columns))
        console.print(table)


def _cell(value: object) -> str:
    if isinstance(value, bool) or value is None:
        return "" if value is None else str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


RedoOpt = Annotated[
    str | None,
    typer.Option(
        "--redo",
        metavar="STAGE",
        help="Redo this stage (collect, train, learn, transfer or report) and every stage after it, "
        "for this spec's keys only.",
    ),
]


@handles_errors
def run_command(spec: SpecPath, profile: ProfileOpt = None, override: OverrideOpt = None,
                runs_dir: RunsOpt = Path("runs"), redo: RedoOpt = None) -> None:  # fmt: skip
    """collect → train → select → learn → transfer → report, each stage cached and resumable."""
    from abstractor.env.transfer import transfer_dir
    from abstractor.pipeline import run

    resolved = load_spec(spec, profile, override or [])
    say = lambda text: console.print(text, highlight=False)  # noqa: E731
    report, times = run(resolved, runs_dir, say=say, redo_from=redo)
    table = Table(title="stages")
    table.add_column("stage")
    table.add_column("wall time", justify="right")
    for name, seconds in times.items():
        table.add_row(name, f"{seconds:.1f} s")
    table.add_row("total", f"{sum(times.values()):.1f} s")
    console.print(table)
    print_transfer(transfer_dir(resolved, runs_dir) / "transfer.json")
    console.print(f"report: {report}", highlight=False)
