"""The malformed-spec corpus: each file exits 2 naming its file:line and field path."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from abstractor.cli.main import app

BAD = Path(__file__).resolve().parent / "specs" / "bad"
CASES = sorted(BAD.glob("*.yaml"))


def expectation(case: Path) -> tuple[str, str, str, int]:
    """(field path, message text, file name, line) from the case's header and `# <--` marker."""
    lines = case.read_text().splitlines()
    path, text = (part.strip() for part in lines[0].removeprefix("# expect:").split("|"))
    target = case
    if lines[1].startswith("# expect-file:"):
        target = BAD / lines[1].removeprefix("# expect-file:").strip()
    marked = [
        i + 1 for i, line in enumerate(target.read_text().splitlines()) if line.rstrip().endswith("# <--")
    ]
    assert len(marked) == 1, f"{target.name} needs exactly one '# <--' marker"
    return path, text, target.name, marked[0]


def test_corpus_is_large_enough() -> None:
    assert len(CASES) >= 25


@pytest.mark.parametrize("case", CASES, ids=[case.stem for case in CASES])
def test_malformed_spec_exits_2_with_location(case: Path) -> None:
    path, text, file_name, line = expectation(case)
    result = CliRunner().invoke(app, ["spec", "validate", str(case)])
    assert result.exit_code == 2, result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert errors, result.output
    shown_path = "" if path == "<spec>" else f" {path}:"
    matching = [
        e for e in errors if f"{file_name}:{line}:" in e and (f"{file_name}:{line}:{shown_path}" in e)
    ]
    assert matching, f"expected {file_name}:{line}: {path}: ... in:\n{result.stderr}"
    assert any(text in e for e in matching), f"expected '{text}' in:\n{result.stderr}"
    assert "Traceback" not in result.output


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run(
        [sys.executable, "-m", "abstractor", *args], capture_output=True, text=True, env=env, check=False
    )


def test_real_process_exit_code_and_no_traceback() -> None:
    result = _cli("spec", "validate", str(BAD / "yaml_unclosed_bracket.yaml"))
    assert result.returncode == 2
    assert "yaml_unclosed_bracket.yaml:4: <spec>: YAML syntax error" in result.stderr
    assert "Traceback" not in result.stderr


def test_debug_shows_traceback() -> None:
    result = _cli("--debug", "spec", "validate", str(BAD / "yaml_unclosed_bracket.yaml"))
    assert result.returncode == 2
    assert "Traceback" in result.stderr


def test_override_errors_name_the_override(spec_dir: Path) -> None:
    result = CliRunner().invoke(
        app, ["spec", "show", str(spec_dir / "good" / "toy.yaml"), "-o", "training.epochs=-1"]
    )
    assert result.exit_code == 2
    assert (
        "override '-o training.epochs=-1': training.epochs: input should be greater than 0" in result.stderr
    )


def test_unknown_profile(spec_dir: Path) -> None:
    result = CliRunner().invoke(
        app, ["spec", "show", str(spec_dir / "good" / "toy.yaml"), "--profile", "smok"]
    )
    assert result.exit_code == 2
    assert "profiles: no profile 'smok'; did you mean 'smoke'?" in result.stderr
