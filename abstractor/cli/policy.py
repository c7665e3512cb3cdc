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
    from abstractor.env.learn import learn

    out = learn(load_spec(spec, profile, override or []), runs_dir)
    console.print(f"policy exported under {out}", highlight=False)


@handles_errors
def transfer_command(
    spec: SpecPath,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    runs_dir: RunsOpt = Path("runs"),
    policy: Annotated[Path | None, typer.Option(help="A policy directory; default: this spec's.")] = None,
) -> None:
    """Run the policy, unchanged, in the simulator on fresh rest-start references of every regime."""
    from abstractor.env.transfer import transfer

    out = transfer(load_spec(spec, profile, override or []), runs_dir, policy)
    print_transfer(out)


def print_transfer(path: Path) -> None:
    summary = json.loads(path.read_text())["summary"]
    table = Table(title=f"closed-loop transfer ({path})")
    for column in ("regime", "completed", "median XY RMSE", "mean XY RMSE", "IQR", "median yaw RMSE"):
        table.add_column(column, justify="right")
    for regime, s in summary.items():
        table.add_row(regime, f"{s['completed']}/{s['references']}", f"{s['median_xy_rmse']:.3f} m",
                      f"{s['mean_xy_rmse']:.3f} m", f"{s['iqr_low']:.3f}-{s['iqr_high']:.3f} m",
                      f"{s['median_yaw_rmse']:.3f} rad")  # fmt: skip
    console.print(table)


@handles_errors
def run_command(spec: SpecPath, profile: ProfileOpt = None, override: OverrideOpt = None,
                runs_dir: RunsOpt = Path("runs")) -> None:  # fmt: skip
    """collect → train → select → learn → transfer → report, each stage cached and resumable."""
    from abstractor.env.learn import learn_dir
    from abstractor.pipeline import run

    resolved = load_spec(spec, profile, override or [])
    report, times = run(resolved, runs_dir, say=lambda text: console.print(text, highlight=False))
    table = Table(title="stages")
    table.add_column("stage")
    table.add_column("wall time", justify="right")
    for name, seconds in times.items():
        table.add_row(name, f"{seconds:.1f} s")
    table.add_row("total", f"{sum(times.values()):.1f} s")
    console.print(table)
    print_transfer(learn_dir(resolved, runs_dir) / "transfer.json")
    console.print(f"report: {report}", highlight=False)
