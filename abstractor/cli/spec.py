"""`abstractor spec ...`: validate, show and describe specs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
import yaml

from abstractor.cli.common import console, handles_errors
from abstractor.spec import AbstractionSpec, SpecError, load_spec, validate_all_profiles

app = typer.Typer(help="Validate, resolve and describe abstraction specs.", no_args_is_help=True)

SpecPath = Annotated[Path, typer.Argument(help="A spec YAML file.", show_default=False)]
ProfileOpt = Annotated[str | None, typer.Option("--profile", "-p", help="Merge this profile over the spec.")]
OverrideOpt = Annotated[
    list[str] | None, typer.Option("--override", "-o", help="dotted.key=value, applied last (repeatable).")
]


@app.command()
@handles_errors
def validate(
    specs: Annotated[list[Path], typer.Argument(help="Spec YAML files.", show_default=False)],
) -> None:
    """Validate specs and every profile they declare; exit 2 if any is malformed."""
    failed: list[SpecError] = []
    for path in specs:
        try:
            resolved = validate_all_profiles(path)
        except SpecError as exc:
            failed.append(exc)
            continue
        profiles = ", ".join(name for name in resolved if name) or "no profiles"
        spec = resolved[None]
        console.print(
            f"[green]ok[/] {path}: '{spec.name}', {len(spec.state)} state, {len(spec.action)} action, "
            f"{len(spec.regimes)} regimes ({profiles})",
            highlight=False,
        )
    if failed:
        raise SpecError([issue for exc in failed for issue in exc.issues])


@app.command()
@handles_errors
def show(spec: SpecPath, profile: ProfileOpt = None, override: OverrideOpt = None) -> None:
    """Print the fully resolved spec (bases, profile and overrides merged; defaults filled in)."""
    resolved = load_spec(spec, profile, override or [])
    data = resolved.model_dump(mode="json", exclude={"extends"})
    typer.echo(yaml.safe_dump(data, sort_keys=False, width=110), nl=False)


@app.command()
def schema() -> None:
    """Print the JSON Schema of spec files (point your editor's YAML support at it)."""
    typer.echo(json.dumps(spec_json_schema(), indent=2))


def spec_json_schema() -> dict[str, object]:
    """The JSON Schema of `AbstractionSpec`."""
    out = AbstractionSpec.model_json_schema()
    out["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    # A spec that `extends` a base may leave the required sections to its base.
    required = out.pop("required", [])
    out["if"] = {"not": {"required": ["extends"]}}
    out["then"] = {"required": required}
    return out
