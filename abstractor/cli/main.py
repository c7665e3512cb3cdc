"""Entry point of the `abstractor` command."""

from __future__ import annotations

import os
from typing import Annotated

# Headless rendering: MuJoCo picks its GL backend when it is first imported, so choose it before that.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

import typer

from abstractor import __version__
from abstractor.cli import bench, collect, plugins, policy, probe, refine, runs, search, spec, train
from abstractor.cli.common import state
from abstractor.cli.export import export_command
from abstractor.cli.inspect import inspect_command
from abstractor.cli.render import render

app = typer.Typer(
    name="abstractor",
    help="Declarative neural reduced-dynamics abstractions: collect, train, select, learn, transfer.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
app.add_typer(spec.app, name="spec")
app.add_typer(plugins.app, name="plugins")
app.command()(render)
app.command("collect")(collect.collect_command)
app.command("train")(train.train_command)
app.command("evaluate")(train.evaluate_command)
app.command("learn")(policy.learn_command)
app.command("transfer")(policy.transfer_command)
app.command("run")(policy.run_command)
app.command("bench")(bench.bench_command)
app.command("search")(search.search_command)
app.command("probe")(probe.probe_command)
app.command("refine")(refine.refine_command)
app.add_typer(runs.app, name="runs")
app.command("inspect")(inspect_command)
app.command("export")(export_command)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"abstractor {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks of errors.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """abstractor: turn an abstraction spec into a learned reduced-dynamics model and a policy."""
    state["debug"] = debug


def main() -> None:
    """Run the CLI."""
    app()
