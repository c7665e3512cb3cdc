"""`abstractor plugins ...`: what is registered, and what each plugin takes."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from abstractor import registry as reg
from abstractor.cli.common import console, handles_errors
from abstractor.errors import UsageError, did_you_mean
from abstractor.registry import validate_params

app = typer.Typer(help="List and describe registered plugins.", no_args_is_help=True)


@app.command("list")
@handles_errors
def list_(
    kind: Annotated[str | None, typer.Option("--kind", "-k", help=f"One of: {', '.join(reg.KINDS)}.")] = None,
) -> None:
    """List plugins with their kind, name, origin and params."""
    kinds = [reg.registry(kind).kind] if kind else list(reg.KINDS)
    table = Table(title="abstractor plugins", show_lines=False)
    table.add_column("kind", no_wrap=True)
    table.add_column("name", no_wrap=True, style="bold")
    table.add_column("origin", no_wrap=True)
    table.add_column("params", overflow="fold")
    table.add_column("summary", overflow="fold")
    count = 0
    for k in kinds:
        for info in reg.registry(k):
            table.add_row(info.kind, info.name, info.origin, info.params_summary(), info.summary)
            count += 1
    console.print(table)
    console.print(f"{count} plugin(s)")


@app.command()
@handles_errors
def show(
    name: Annotated[str, typer.Argument(help="Plugin name.", show_default=False)],
    kind: Annotated[str | None, typer.Option("--kind", "-k", help="Disambiguate the kind.")] = None,
) -> None:
    """Describe one plugin: params with descriptions and, for backends, the signal catalog."""
    infos = (
        [reg.registry(kind).get(name)]
        if kind
        else [r.get(name) for r in reg.REGISTRIES.values() if name in r]
    )
    if not infos:
        every = [info.name for r in reg.REGISTRIES.values() for info in r]
        raise UsageError(f"unknown plugin '{name}'{did_you_mean(name, every)}")
    for info in infos:
        console.print(f"[bold]{info.name}[/] ({info.kind}, {info.origin}): {info.summary}", highlight=False)
        table = Table(title="params")
        for column in ("name", "type", "default", "description"):
            table.add_column(column, overflow="fold")
        for field_name, field in info.params.model_fields.items():
            default = (
                "required" if field.is_required() else repr(field.get_default(call_default_factory=True))
            )
            table.add_row(
                field_name, str(field.annotation).replace("typing.", ""), default, field.description or ""
            )
        console.print(table)
        if info.kind == "backend":
            catalog = info.obj(validate_params(info.params, {})).catalog()
            signals = Table(title=f"signal catalog ({len(catalog)} signals)")
            for column in ("signal", "kind", "unit", "description"):
                signals.add_column(column, overflow="fold")
            for signal in catalog:
                signals.add_row(signal.name, signal.kind, signal.unit, signal.description)
            console.print(signals)
