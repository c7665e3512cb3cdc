"""The example third-party distribution `examples/reacher`, installed with pip into a fresh virtual
environment next to abstractor: its plugins are found through its entry point, its own tests (the
contract suites) pass there, and `abstractor run` takes its spec end to end at the smoke profile.

The fresh environment sees this one's packages through a `.pth` file (`site.addsitedir`, so their
own `.pth` hooks such as abstractor's editable install run too), so torch, MuJoCo and abstractor
are not reinstalled; only `abstractor-reacher` is installed into it. The main suite's `testpaths`
do not reach `examples/`, so the example's tests run here, inside that environment.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import sysconfig
from importlib import metadata
from pathlib import Path

import pytest

from tests.conftest import ROOT

EXAMPLE = ROOT / "examples" / "reacher"


def _run(
    python: Path, *args: str, cwd: Path | None = None, timeout: float = 300
) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "250", "OMP_NUM_THREADS": "1"}
    env.pop("PYTHONPATH", None)
    return subprocess.run(
        [str(python), *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=timeout, check=False
    )


@pytest.fixture(scope="module")
def venv(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(python of the fresh venv with abstractor-reacher installed, the installed source copy)."""
    root = tmp_path_factory.mktemp("example_venv")
    # Build from a copy: an in-tree build would leave build/ and *.egg-info in the checkout.
    source = root / "reacher"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "build"))
    env_dir = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True)
    python = env_dir / "bin" / "python"
    purelib = Path(
        _run(python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))").stdout.strip()
    )
    main_site = sysconfig.get_path("purelib")
    (purelib / "_abstractor_site.pth").write_text(f"import site; site.addsitedir({main_site!r})\n")
    installed = _run(
        python, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
        "--disable-pip-version-check", str(source),
    )  # fmt: skip
    assert installed.returncode == 0, installed.stderr
    assert (purelib / "abstractor_reacher" / "__init__.py").is_file()
    return python, source


def test_not_in_this_environment() -> None:
    try:
        metadata.distribution("abstractor-reacher")
        pytest.skip("abstractor-reacher is installed in this environment too")
    except metadata.PackageNotFoundError:
        pass
    listed = subprocess.run(
        [sys.executable, "-m", "abstractor", "plugins", "list"], capture_output=True, text=True, check=False
    )
    assert listed.returncode == 0 and "reacher.mujoco" not in listed.stdout


def test_plugins_listed_with_their_distribution(venv: tuple[Path, Path]) -> None:
    python, _ = venv
    listed = _run(python, "-m", "abstractor", "plugins", "list")
    assert listed.returncode == 0, listed.stderr
    for kind, name in (("backend", "reacher.mujoco"), ("excitation", "reacher_torques"),
                       ("task", "reacher_reach")):  # fmt: skip
        row = next(line for line in listed.stdout.splitlines() if f" {name} " in line)
        assert kind in row and "abstractor-reacher 0.1.0" in row, row
    # The distribution's module comes from the fresh environment, abstractor from this one.
    where = _run(python, "-c", "import abstractor, abstractor_reacher; print(abstractor.__file__); "
                               "print(abstractor_reacher.__file__)")  # fmt: skip
    core, example = where.stdout.split()
    assert Path(core).is_relative_to(ROOT) and Path(example).is_relative_to(python.parents[1])


def test_example_specs_validate(venv: tuple[Path, Path]) -> None:
    python, _ = venv
    specs = sorted(EXAMPLE.glob("**/*.yaml"))
    assert EXAMPLE / "specs" / "reacher.yaml" in specs
    result = _run(python, "-m", "abstractor", "spec", "validate", *map(str, specs))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "(smoke, paper)" in result.stdout


def test_example_tests_pass(venv: tuple[Path, Path]) -> None:
    python, source = venv
    # Not from the source folder: its abstractor_reacher/ would shadow the installed package.
    result = _run(
        python, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(source / "tests"), cwd=source.parent
    )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    assert " passed" in result.stdout and "skipped" not in result.stdout, result.stdout[-2000:]


def test_smoke_run_end_to_end(venv: tuple[Path, Path], tmp_path: Path) -> None:
    python, source = venv
    runs = tmp_path / "runs"
    spec = source / "specs" / "reacher.yaml"
    result = _run(python, "-m", "abstractor", "run", str(spec), "-p", "smoke", "--runs-dir", str(runs))
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    assert "closed-loop transfer, goals" in result.stdout and "closed-loop transfer, hold" in result.stdout
    (transfer_json,) = runs.glob("reacher/transfer-*/transfer.json")
    transfer = json.loads(transfer_json.read_text())
    assert set(transfer["batteries"]) == {"goals", "hold"}
    for name, steps in (("goals", 20), ("hold", 40)):
        battery = transfer["batteries"][name]
        assert len(battery["episodes"]) == 3
        row = battery["summary"]["plane"]
        assert row["goals"] == 3 and {"successes", "median_final_distance", "limit_steps"} <= set(row)
        for episode in battery["episodes"]:
            assert episode["status"] in ("completed", "terminated"), episode["status"]
            assert len(episode["path"]) == episode["steps"] + 1 <= steps + 1
            # The distances from the recorded tip path to the goal, computed here.
            own = [math.dist(tip, episode["goal"]) for tip in episode["path"]]
            assert episode["final_distance"] == pytest.approx(own[-1], abs=1e-5)
            assert episode["closest_distance"] == pytest.approx(min(own[1:] or own), abs=1e-5)
    (report,) = runs.glob("reacher/report-*/report.html")
    page = report.read_text()
    assert "goals_reacher_paths.png" in page and "hold_reacher_paths.png" in page
