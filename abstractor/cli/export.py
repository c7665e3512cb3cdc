"""`abstractor export SPEC [--out DIR]` and `abstractor export --check DIR`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from abstractor.cli.common import console, handles_errors
from abstractor.cli.spec import OverrideOpt, ProfileOpt
from abstractor.cli.train import RunsOpt
from abstractor.errors import UsageError


@handles_errors
def export_command(
    spec: Annotated[Path | None, typer.Argument(help="A spec YAML file.", show_default=False)] = None,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    runs_dir: RunsOpt = Path("runs"),
    out: Annotated[Path | None, typer.Option(help="Export folder; default: <policy stage>/export.")] = None,
    check: Annotated[
        Path | None,
        typer.Option(
            help="Check this export folder in onnxruntime instead of exporting.", show_default=False
        ),
    ] = None,
) -> None:
    """Export the policy and the NRD (one step, and the streaming step) as ONNX with manifest.json and golden
    vectors; or, with --check DIR, run them in onnxruntime against the golden vectors and the torch models."""
    from abstractor.export import export, sources
    from abstractor.spec import load_spec

    if check is not None:
        if spec is not None:
            raise UsageError("give either a spec to export or --check DIR, not both")
        _check(check, runs_dir if runs_dir != Path("runs") else None)
        return
    if spec is None:
        raise UsageError("give a spec to export (abstractor export SPEC) or an export to check (--check DIR)")
    overrides = override or []
    resolved = load_spec(spec, profile, overrides)
    src = sources(resolved, runs_dir, str(spec), profile, overrides)
    folder = export(src, out, say=lambda m: console.print(m, highlight=False))
    _check(folder, runs_dir)


def _check(folder: Path, runs_dir: Path | None) -> None:
    from abstractor.export_check import check

    rows = check(folder, runs_dir)
    table = Table(title=f"export check ({folder})")
    for column in ("check", "max error", "tolerance", "result", "note"):
        table.add_column(column, justify="right" if column in ("max error", "tolerance") else "left")
    for row in rows:
        table.add_row(
            row.name,
            "" if row.error is None else f"{row.error:.2e}",
            "" if row.tolerance is None else f"{row.tolerance:.0e}",
            "[green]pass[/green]" if row.passed else "[red]FAIL[/red]",
            row.note,
        )
    console.print(table)
    # A manifest field that differs names the cause; the numeric comparisons it breaks follow from it.
    failed = sorted(
        (row for row in rows if not row.passed), key=lambda row: not row.name.startswith("manifest field")
    )
    if failed:
        first = failed[0]
        raise UsageError(f"export check of {folder} failed: {first.name}" + (f" ({first.note})" if first.note else "")
                         + (f" and {len(failed) - 1} more" if len(failed) > 1 else ""))  # fmt: skip
