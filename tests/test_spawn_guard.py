"""A script that starts worker processes without a `__main__` guard is told what to add, before any
worker starts (each spawned worker would import the script again)."""

from __future__ import annotations

import subprocess
import sys
import types
from pathlib import Path

import pytest

from abstractor.data.executor import spawn_guard_problem
from tests.conftest import ROOT


def test_a_script_is_checked_for_its_main_guard(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    bare, guarded, reversed_ = tmp_path / "bare.py", tmp_path / "guarded.py", tmp_path / "reversed.py"
    bare.write_text("import abstractor\nif __name__ != '__main__':\n    pass\n")
    guarded.write_text("import abstractor\n\nif __name__ == '__main__':\n    print('go')\n")
    reversed_.write_text("if '__main__' == __name__:\n    pass\n")
    for path, ok in ((bare, False), (guarded, True), (reversed_, True)):
        monkeypatch.setitem(sys.modules, "__main__", types.SimpleNamespace(__file__=str(path)))
        problem = spawn_guard_problem()
        assert (problem is None) == ok, (path, problem)
        if not ok:
            assert problem is not None and problem.startswith(
                f'{path} has no `if __name__ == "__main__":` block'
            )
    monkeypatch.setitem(
        sys.modules, "__main__", types.SimpleNamespace(__file__=str(ROOT / ".venv/bin/abstractor"))
    )
    assert spawn_guard_problem() is None  # the CLI's console script is no .py file
    package_main = types.SimpleNamespace(
        __file__=str(bare), __spec__=types.SimpleNamespace(name="abstractor.__main__")
    )
    monkeypatch.setitem(sys.modules, "__main__", package_main)
    assert spawn_guard_problem() is None  # python -m abstractor: spawn never runs a package's __main__ again


def test_collecting_with_workers_from_an_unguarded_script_fails_in_one_sentence(tmp_path: Path) -> None:
    script = tmp_path / "collect_it.py"
    script.write_text(
        "from abstractor.data import collect\nfrom abstractor.spec import load_spec\n"
        f"collect(load_spec({str(ROOT / 'specs' / 'hmmwv.yaml')!r}, 'smoke'), {str(tmp_path / 'runs')!r}, workers=2)\n"
    )
    result = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert result.returncode != 0
    assert f'{script} has no `if __name__ == "__main__":` block' in result.stderr, result.stderr[-2000:]
    written = [p for d in (tmp_path / "runs").rglob("episodes") for p in d.iterdir() if p.is_dir()]
    assert not written  # refused before any episode was simulated
