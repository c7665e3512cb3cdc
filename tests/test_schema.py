"""`abstractor spec schema` describes every field and validates every shipped spec."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.spec.source import load_tree
from tests.conftest import ROOT, SPECS

SHIPPED = sorted([*ROOT.glob("specs/**/*.yaml"), *ROOT.glob("examples/**/*.yaml")])
# Example specs name the plugins of their own distributions, which are not installed in this
# environment: tests/test_example_plugin.py validates them where they are installed.
VALIDATED_HERE = [path for path in SHIPPED if path.is_relative_to(ROOT / "specs")]
GOOD = sorted((SPECS / "good").glob("*.yaml"))


@pytest.fixture(scope="module")
def schema() -> dict[str, Any]:
    result = CliRunner().invoke(app, ["spec", "schema"])
    assert result.exit_code == 0
    out = json.loads(result.stdout)
    jsonschema.Draft202012Validator.check_schema(out)
    return out


def _properties(node: Any, path: str = "") -> list[tuple[str, dict[str, Any]]]:
    found = []
    if isinstance(node, dict):
        for name, prop in node.get("properties", {}).items():
            found.append((f"{path}.{name}", prop))
        for key, value in node.items():
            found += _properties(value, f"{path}/{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            found += _properties(value, f"{path}[{i}]")
    return found


def test_every_field_is_described(schema: dict[str, Any]) -> None:
    undescribed = [path for path, prop in _properties(schema) if "description" not in prop]
    assert not undescribed


@pytest.mark.parametrize("path", SHIPPED + GOOD, ids=lambda p: str(p.relative_to(ROOT)))
def test_schema_validates_spec_files(schema: dict[str, Any], path: Path) -> None:
    # A spec that extends a base is checked as merged with its base: the schema describes whole specs.
    jsonschema.validate(load_tree(path).data, schema)
    jsonschema.validate(yaml.safe_load(path.read_text()), schema)


@pytest.mark.parametrize("path", VALIDATED_HERE, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_specs_validate(path: Path) -> None:
    result = CliRunner().invoke(app, ["spec", "validate", str(path)])
    assert result.exit_code == 0, result.output


def test_schema_rejects_unknown_keys(schema: dict[str, Any]) -> None:
    data = yaml.safe_load((SPECS / "good" / "toy.yaml").read_text())
    data["modle"] = {}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(data, schema)


def test_spec_and_its_schema_need_no_torch() -> None:
    """Editors and pre-commit hooks read the schema where torch cannot be imported."""
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import abstractor.spec\n"
        "from abstractor.cli.main import main\n"
        "sys.argv = ['abstractor', 'spec', 'schema']\n"
        "main()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["title"] == "AbstractionSpec"
