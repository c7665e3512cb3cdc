"""`abstractor plugins ...`: what is registered, and what each plugin takes."""

from __future__ import annotations

import textwrap
from typing import Annotated

import typer
from pydantic import BaseModel
from rich.table import Table
from rich.text import Text

from abstractor import registry as reg
from abstractor.cli.common import console, handles_errors
from abstractor.errors import UsageError, did_you_mean
from abstractor.registry import validate_params

app = typer.Typer(help="List and describe registered plugins.", no_args_is_help=True)

TABLE_CHROME = 16
"""Columns that the borders and the cell padding of the five-column listing take."""
MIN_TEXT_WIDTH = 60
"""Below this width for the params and summary columns, `plugins list` prints one block per plugin."""


@app.command("list")
@handles_errors
def list_(
    kind: Annotated[str | None, typer.Option("--kind", "-k", help=f"One of: {', '.join(reg.KINDS)}.")] = None,
) -> None:
    """List plugins with their kind, name, origin and params."""
    kinds = [reg.registry(kind).kind] if kind else list(reg.KINDS)
    infos = [info for k in kinds for info in reg.registry(k)]
    fixed = TABLE_CHROME + sum(
        max((len(text) for text in column), default=0)
        for column in ([i.kind for i in infos], [i.name for i in infos], [i.origin for i in infos])
    )
    if console.width - fixed >= MIN_TEXT_WIDTH:
        table = Table(title="abstractor plugins", show_lines=False)
        table.add_column("kind", no_wrap=True)
        table.add_column("name", no_wrap=True, style="bold")
        table.add_column("origin", no_wrap=True)
        table.add_column("params", overflow="fold")
        table.add_column("summary", overflow="fold")
        for info in infos:
            table.add_row(info.kind, info.name, info.origin, info.params_summary(), info.summary)
        console.print(table)
    else:
        # Too narrow for five readable columns: one block per plugin, its params on their own lines.
        for info in infos:
            head = textwrap.fill(f"{info.kind} {info.name} ({info.origin}): {info.summary}", console.width)
            params = textwrap.fill(f"params: {info.params_summary()}", console.width, initial_indent="    ",
                                   subsequent_indent="    ", break_on_hyphens=False)  # fmt: skip
            console.print(Text(f"{head}\n{params}"), soft_wrap=True)
    console.print(f"{len(infos)} plugin(s)")


def _params_table(title: str, params: type[BaseModel]) -> Table:
    """Name, type, default and description of every field of a params model."""
    table = Table(title=title)
    for column in ("name", "type", "default", "description"):
        table.add_column(column, overflow="fold")
    for field_name, field in params.model_fields.items():
        default = "required" if field.is_required() else repr(field.get_default(call_default_factory=True))
        annotation = field.annotation
        shown = (
            annotation.__name__ if isinstance(annotation, type) else str(annotation).replace("typing.", "")
        )
        table.add_row(field_name, shown, default, field.description or "")
    return table


@app.command()
@handles_errors
def show(
    name: Annotated[str, typer.Argument(help="Plugin name.", show_default=False)],
    kind: Annotated[str | None, typer.Option("--kind", "-k", help="Disambiguate the kind.")] = None,
) -> None:
    """Describe one plugin: params with descriptions and, for backends, the regime params and the signal catalog."""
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
        console.print(_params_table("params", info.params))
        if info.kind == "backend":
            backend = info.obj(validate_params(info.params, {}))
            console.print(_params_table("regime params (regimes.*.backend)", backend.regime_params))
            catalog = backend.catalog()
            signals = Table(title=f"signal catalog ({len(catalog)} signals)")
            for column in ("signal", "kind", "unit", "description"):
                signals.add_column(column, overflow="fold")
            for signal in catalog:
                signals.add_row(signal.name, signal.kind, signal.unit, signal.description)
            console.print(signals)
