"""Shared fixtures: the toy plugins are registered for every test."""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

# Headless rendering: MuJoCo fixes its GL backend at first import, which may happen in any test module.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

import tests.fixtures.toy_plugins  # noqa: F401  (registers toy.* plugins)

ROOT = Path(__file__).resolve().parents[1]


def script(name: str) -> ModuleType:
    """``scripts/<name>.py`` imported as a module."""
    found = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    assert found is not None and found.loader is not None
    module = importlib.util.module_from_spec(found)
    found.loader.exec_module(module)
    return module


SPECS = Path(__file__).resolve().parent / "specs"


@pytest.fixture
def spec_dir() -> Path:
    return SPECS


@pytest.fixture
def mujoco_warnings() -> Iterator[list[str]]:
    """MuJoCo's warnings, collected instead of printed (and written to MUJOCO_LOG.TXT)."""
    import mujoco

    warnings: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(warnings.append)
    yield warnings
    mujoco.set_mju_user_warning(previous)


@pytest.fixture(scope="session")
def hmmwv_smoke_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """`abstractor run specs/hmmwv.yaml -p smoke` once per session: its runs directory and its output.

    Shared by every test that reads a finished smoke run; a test that changes stages copies them first.
    """
    from typer.testing import CliRunner

    from abstractor.cli.main import app

    runs = tmp_path_factory.mktemp("hmmwv-smoke-runs")
    result = CliRunner().invoke(
        app, ["run", str(ROOT / "specs" / "hmmwv.yaml"), "-p", "smoke", "--runs-dir", str(runs)]
    )
    assert result.exit_code == 0, result.output
    return runs, result.stdout
