"""The HMMWV as a vehicle (`scripts/vehicle_tests.py`): the static, tyre-rig, cornering and braking checks
pass within their tolerances (the longer runs, top speed and the bumpy episodes, are the script's)."""

from __future__ import annotations

import importlib.util
from types import ModuleType

import pytest

from tests.conftest import ROOT


def script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("vehicle_tests", ROOT / "scripts" / "vehicle_tests.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", ["static", "tyre_rig", "turn", "braking"])
def test_the_vehicle_meets_its_targets(name: str) -> None:
    rows = script().TESTS[name]()
    checked = [row for row in rows if row["pass"] is not None]
    assert checked, rows
    assert [row["quantity"] for row in checked if not row["pass"]] == [], rows
