"""The layers a plugin may reach: the contracts, the registry, `abstractor.testing`, never the env or report layer."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import ROOT

FORBIDDEN = ("abstractor.env", "abstractor.report", "abstractor.pipeline", "abstractor.dynamics.train")


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports, at any depth (function-local imports included)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return found


def test_no_plugin_imports_the_env_or_report_layer() -> None:
    files = sorted([*(ROOT / "plugins").rglob("*.py"), *(ROOT / "examples").rglob("abstractor_*/*.py")])
    assert len(files) > 20
    offenders = {
        str(path.relative_to(ROOT)): sorted(m for m in imported_modules(path) if m.startswith(FORBIDDEN))
        for path in files
    }
    assert {path: modules for path, modules in offenders.items() if modules} == {}


ROBOT_PACKAGES = ("plugins.tracked", "plugins.vehicle")
GENERIC = ("tasks", "shields", "derived", "models", "learners", "excitation")


def test_no_generic_plugin_imports_a_robot_package() -> None:
    """Tasks, shields, derived outputs, models, learners and generic excitations take their robot from the spec (a model file,
    channel names, params), never from a robot's package."""
    files = sorted(path for folder in GENERIC for path in (ROOT / "plugins" / folder).rglob("*.py"))
    assert len(files) >= 10
    offenders = {
        str(path.relative_to(ROOT)): sorted(m for m in imported_modules(path) if m.startswith(ROBOT_PACKAGES))
        for path in files
    }
    assert {path: modules for path, modules in offenders.items() if modules} == {}


LINE_LIMIT = 400


def test_no_module_of_the_core_or_the_plugins_is_over_400_lines() -> None:
    files = sorted([*(ROOT / "abstractor").rglob("*.py"), *(ROOT / "plugins").rglob("*.py")])
    lengths = {
        str(path.relative_to(ROOT)): len(path.read_text(encoding="utf-8").splitlines()) for path in files
    }
    assert {path: lines for path, lines in lengths.items() if lines > LINE_LIMIT} == {}


STAGE_FUNCTIONS = {
    "abstractor/data/collect.py": ("abstractor.data", "collect"),
    "abstractor/dynamics/train.py": ("abstractor.dynamics.train", "train"),
    "abstractor/env/learn.py": ("abstractor.env.learn", "learn"),
    "abstractor/env/transfer.py": ("abstractor.env.transfer", "transfer"),
}
"""Each stage's module and the function that runs it."""

STAGE_NAMES = {"collect", "prepare", "train", "fit", "learn", "transfer"}


def imported_names(path: Path) -> set[tuple[str, str]]:
    """(module, name) of every ``from module import name`` in a file, at any depth."""
    return {
        (node.module, alias.name)
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0
        for alias in node.names
    }


def test_no_stage_calls_another_stage() -> None:
    """A stage takes the artifacts it reads; only `abstractor.stages` makes them exist (and `refine`,
    which runs the stages on its rounds' own data and NRDs)."""
    stage_modules = {module for module, _ in STAGE_FUNCTIONS.values()} | {"abstractor.data.collect"}
    offenders = {}
    for file in STAGE_FUNCTIONS:
        names = {
            f"{module}.{name}"
            for module, name in imported_names(ROOT / file)
            if (name in STAGE_NAMES and module in stage_modules) or module == "abstractor.stages"
        }
        if names:
            offenders[file] = sorted(names)
    assert offenders == {}
