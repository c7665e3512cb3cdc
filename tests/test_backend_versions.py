"""Physics lives in Python too (soil, powertrain, tyres): a shipped backend's source is pinned to its version.

A backend's source is its module and every module of its own top-level package (``plugins`` for the
built-ins, ``abstractor_reacher`` for the example) that it imports, transitively, found by reading
the import statements: ``from pkg import name`` counts ``pkg/name.py`` when that module exists, else
``pkg/__init__.py``. Files are hashed, not imported, so the example's backend is checked without
installing it. The core's MuJoCo simulator skeleton (`abstractor.contracts.mujoco_sim`) simulates too:
a backend that imports it has it in its hash. Changing any of them (comments included) changes the collection key only through a
bumped `version`; this table makes the bump impossible to forget.
"""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

import pytest

from tests.conftest import ROOT

PINNED = {
    # plugin name: (backend module, version, sha256 of its source files)
    "mujoco.vehicle": (
        "plugins/vehicle/backend.py",
        "9",
        "2e83ab52fc0959d5db5877887019d092a8895813a045889eae4b8295213432c0",
    ),
    "mujoco.tracked": (
        "plugins/tracked/backend.py",
        "6",
        "2499f2f752a4989cce1446f36d285e54cefbcd20da9530209d4f0590b050993d",
    ),
    "reacher.mujoco": (
        "examples/reacher/abstractor_reacher/backend.py",
        "5",
        "861f4cf4af6280affadb6b4e65a7fcac0ec42ba75fc9cf57747299df52cc2fec",
    ),
}
"""Update a row together with the backend's `version` whenever its source changes."""

SHIPPED = (ROOT / "plugins", ROOT / "examples")
CORE_PHYSICS = ("abstractor.contracts.mujoco_sim",)
"""Core modules that simulate (the MuJoCo simulator skeleton's settle, step and status checks): a backend
that imports one has its source in the backend's hash too."""


def _package(module: Path) -> Path:
    """The directory of the module's top-level package."""
    package = module.parent
    while (package.parent / "__init__.py").exists():
        package = package.parent
    return package


def _resolve(package: Path, dotted: str) -> Path | None:
    """The file of module `dotted` when it is in `package`, else None."""
    parts = dotted.split(".")
    if parts[0] != package.name:
        return None
    base = package.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _imports(path: Path, root: Path) -> set[Path]:
    """The files of top-level package `root` that the import statements of `path` load names from."""
    found: set[Path] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if (target := _resolve(root, alias.name)) is not None:
                    found.add(target)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                target = _resolve(root, f"{node.module}.{alias.name}") or _resolve(root, node.module)
                if target is not None:
                    found.add(target)
    return found


def source_files(module: Path) -> list[Path]:
    """The backend module and every module of its top-level package it imports, transitively; sorted."""
    root = _package(module)
    seen, todo = {module}, [module]
    while todo:
        for target in _imports(todo.pop(), root) - seen:
            seen.add(target)
            todo.append(target)
    core = {ROOT.joinpath(*name.split(".")).with_suffix(".py") for name in CORE_PHYSICS}
    seen |= {path for path in core for source in list(seen) if _names(source, path)}
    return sorted(seen)


def _names(source: Path, core: Path) -> bool:
    """Whether the import statements of `source` load names from core module `core`."""
    dotted = ".".join(core.relative_to(ROOT).with_suffix("").parts)
    for node in ast.walk(ast.parse(source.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module == dotted:
            return True
        if isinstance(node, ast.Import) and any(alias.name == dotted for alias in node.names):
            return True
    return False


def source_hash(module: Path) -> str:
    """sha256 over each source file's repository path and text (line endings normalised)."""
    digest = hashlib.sha256()
    for path in source_files(module):
        digest.update(path.relative_to(ROOT).as_posix().encode() + b"\0")
        digest.update(path.read_bytes().replace(b"\r\n", b"\n") + b"\0")
    return digest.hexdigest()


def declared(module: Path) -> dict[str, str]:
    """Per backend registered in `module` (``@backends.register("name", ...)``): its `version` string."""
    versions: dict[str, str] = {}
    for node in ast.walk(ast.parse(module.read_text(encoding="utf-8"))):
        if not isinstance(node, ast.ClassDef):
            continue
        names = [
            d.args[0].value
            for d in node.decorator_list
            if isinstance(d, ast.Call)
            and isinstance(d.func, ast.Attribute)
            and d.func.attr == "register"
            and isinstance(d.func.value, ast.Name)
            and d.func.value.id == "backends"
            and d.args
            and isinstance(d.args[0], ast.Constant)
        ]
        version = next(
            (
                item.value.value
                for item in node.body
                if isinstance(item, ast.Assign)
                and any(isinstance(t, ast.Name) and t.id == "version" for t in item.targets)
                and isinstance(item.value, ast.Constant)
            ),
            "0",
        )
        versions.update({str(name): str(version) for name in names})
    return versions


def test_every_shipped_backend_is_pinned() -> None:
    found = {
        name: path.relative_to(ROOT).as_posix()
        for top in SHIPPED
        for path in sorted(top.rglob("*.py"))
        if "backends.register" in path.read_text(encoding="utf-8")
        for name in declared(path)
    }
    assert found == {name: row[0] for name, row in PINNED.items()}, (
        "add every shipped backend to PINNED in tests/test_backend_versions.py"
    )


@pytest.mark.parametrize("name", sorted(PINNED))
def test_source_changes_come_with_a_version_bump(name: str) -> None:
    module, version, pinned = PINNED[name]
    path = ROOT / module
    actual_version = declared(path)[name]
    actual = source_hash(path)
    package = path.parent.relative_to(ROOT).as_posix()
    if actual_version != version:
        pytest.fail(
            f"{name} is now version {actual_version} but PINNED says {version}: update its row to "
            f'("{module}", "{actual_version}", "{actual}")'
        )
    if actual != pinned:
        pytest.fail(
            f"{package} source changed (sha256 {actual}) but {name} is still version {version}: bump its "
            "`version` and update its row in PINNED (tests/test_backend_versions.py)"
        )


def test_source_files_follow_the_imports() -> None:
    files = [p.relative_to(ROOT).as_posix() for p in source_files(ROOT / "plugins/vehicle/backend.py")]
    assert files == [
        "abstractor/contracts/mujoco_sim.py",
        "plugins/vehicle/backend.py",
        "plugins/vehicle/driveline.py",
        "plugins/vehicle/hmmwv.py",
        "plugins/vehicle/mjcf.py",
        "plugins/vehicle/signals.py",
        "plugins/vehicle/soil.py",
        "plugins/vehicle/soil_reference.py",
        "plugins/vehicle/substep.py",
        "plugins/vehicle/terrain.py",
        "plugins/vehicle/tmeasy.py",
        "plugins/vehicle/tyres.py",
    ]
    reacher = source_files(ROOT / "examples/reacher/abstractor_reacher/backend.py")
    assert [p.relative_to(ROOT).as_posix() for p in reacher] == [
        "abstractor/contracts/mujoco_sim.py",
        "examples/reacher/abstractor_reacher/backend.py",
        "examples/reacher/abstractor_reacher/model.py",
    ]
