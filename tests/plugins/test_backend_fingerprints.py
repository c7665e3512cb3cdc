"""The collection key covers what a MuJoCo backend builds: its MJCF, its numbers and MuJoCo's version."""

from __future__ import annotations

import dataclasses

import pytest

from abstractor.data import collection_key
from abstractor.spec import AbstractionSpec, load_spec
from plugins.tracked import backend as tracked
from plugins.vehicle import backend as vehicle
from plugins.vehicle import mjcf as vehicle_mjcf
from tests.conftest import ROOT


def spec(name: str, *overrides: str) -> AbstractionSpec:
    return load_spec(ROOT / "specs" / f"{name}.yaml", "smoke", list(overrides))


@pytest.mark.parametrize("name", ["hmmwv", "tracked_vehicle", "arm"])
def test_key_is_stable_and_ignores_settings_that_change_no_data(name: str) -> None:
    base = collection_key(spec(name))
    assert collection_key(spec(name)) == base
    assert collection_key(spec(name, "collection.workers=7", "collection.max_discarded=0.9")) == base


def test_a_python_side_physics_constant_changes_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    base = collection_key(spec("hmmwv"))
    # The brake torque is applied by the backend's Python code: it is in no MJCF.
    stronger = dataclasses.replace(vehicle.HMMWV(), max_brake_torque=4500.0)
    monkeypatch.setattr(vehicle, "HMMWV", lambda: stronger)
    assert collection_key(spec("hmmwv")) != base


def test_a_soil_parameter_changes_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    base = collection_key(spec("hmmwv"))
    soils = {**vehicle.SOILS, "hmmwv_demo": dataclasses.replace(vehicle.SOILS["hmmwv_demo"], k_phi=3e6)}
    monkeypatch.setattr(vehicle, "SOILS", soils)
    assert collection_key(spec("hmmwv")) != base


def test_the_generated_mjcf_changes_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    base = collection_key(spec("hmmwv"))
    original = vehicle_mjcf.vehicle_xml
    monkeypatch.setattr(
        vehicle_mjcf, "vehicle_xml", lambda *args: original(*args).replace('damping="0.5"', 'damping="0.6"')
    )
    assert collection_key(spec("hmmwv")) != base


def test_a_tracked_vehicle_constant_changes_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    base = collection_key(spec("tracked_vehicle"))
    stronger = dataclasses.replace(tracked.M113(), max_brake_torque=12000.0)
    monkeypatch.setattr(tracked, "M113", lambda: stronger)
    assert collection_key(spec("tracked_vehicle")) != base


def test_the_mujoco_version_changes_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    base = collection_key(spec("hmmwv"))
    monkeypatch.setattr("abstractor.contracts.mujoco_sim.mujoco_version", lambda: "0.0.1")
    assert collection_key(spec("hmmwv")) != base


def test_each_regime_has_its_own_fingerprint() -> None:
    backend = vehicle.VehicleBackend(vehicle.VehicleParams())
    prints = {
        t: backend.fingerprint(vehicle.TerrainParams(terrain=t)) for t in ("flat", "bumpy", "soft_soil")
    }
    assert len(set(prints.values())) == 3
    soft = vehicle.TerrainParams(terrain="soft_soil", soil="soft")
    assert backend.fingerprint(soft) != prints["soft_soil"]
