"""The HMMWV as a vehicle (`scripts/vehicle_tests.py`): the static, tyre-rig, cornering and braking checks
pass within their tolerances (the longer runs, top speed and the bumpy episodes, are the script's)."""

from __future__ import annotations

import pytest

from tests.conftest import script


@pytest.mark.parametrize("name", ["static", "tyre_rig", "turn", "braking"])
def test_the_vehicle_meets_its_targets(name: str) -> None:
    rows = script("vehicle_tests").TESTS[name]()
    checked = [row for row in rows if row["pass"] is not None]
    assert checked, rows
    assert [row["quantity"] for row in checked if not row["pass"]] == [], rows
