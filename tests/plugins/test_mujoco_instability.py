"""Simulator failures never enter a dataset: each MuJoCo backend driven unstable on purpose.

A velocity of 1e12 written into `MjData.qvel` is what a solver blow-up looks like to MuJoCo: it
resets the data to the model's initial state and goes on, so the state a backend reads is finite.
Each backend must report that step unstable; collection then retries the episode with the next
attempt's seed, counts the discarded attempt, and stops at `collection.max_discarded`.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.backend import Simulation, StepInfo
from abstractor.data import CollectionError, collect, open_dataset
from abstractor.spec import AbstractionSpec, load_spec
from plugins.tracked.backend import COMMANDS as TRACKED_COMMANDS
from plugins.tracked.backend import TrackedBackend, TrackedParams, TrackedRegime
from plugins.vehicle.backend import TerrainParams, VehicleBackend, VehicleParams, VehicleSim
from tests.conftest import ROOT

REASON = "MuJoCo reset a non-finite or huge state (bad qvel)"


@pytest.fixture(autouse=True)
def quiet(mujoco_warnings: list[str]) -> list[str]:
    """MuJoCo's warnings, collected instead of printed, in every test of this file."""
    return mujoco_warnings


def vehicle(terrain: str) -> tuple[Simulation, np.ndarray]:
    sim = VehicleBackend(VehicleParams(settle_s=0.2)).make(TerrainParams(terrain=terrain), 0, 0.02)  # type: ignore[arg-type]
    return sim, np.array([0.2, 0.6, 0.0])


def tracked(mode: str) -> tuple[Simulation, np.ndarray]:
    sim = TrackedBackend(TrackedParams(settle_s=0.2)).make(TrackedRegime(mode=mode), 0, 0.02)  # type: ignore[arg-type]
    command = {"driver.throttle": 0.6, "arm.q_cmd.shoulder_pitch": 0.3}
    return sim, np.array([command.get(name, 0.0) for name in TRACKED_COMMANDS.names])


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda: vehicle("flat"), id="vehicle-flat"),
        pytest.param(lambda: vehicle("bumpy"), id="vehicle-bumpy"),
        pytest.param(lambda: vehicle("soft_soil"), id="vehicle-soft_soil"),
        pytest.param(lambda: tracked("drive"), id="tracked-drive"),
        pytest.param(lambda: tracked("reach"), id="tracked-reach"),
    ],
)
def test_a_blow_up_is_an_unstable_step_not_a_jump_to_the_start(make, quiet: list[str]) -> None:  # type: ignore[no-untyped-def]
    sim, command = make()
    sim.reset()
    for _ in range(5):
        assert sim.step(command) == StepInfo()
    sim.data.qvel[0] = 1e12  # type: ignore[attr-defined]
    info = sim.step(command)
    assert info.unstable and info.reason == REASON and quiet
    assert np.isfinite(sim.read()).all()  # what the isfinite check alone saw: a finite state
    sim.reset()  # a new episode on the same simulator starts healthy
    assert sim.step(command) == StepInfo()


# -- in collection: retried with the next attempt's seed, counted, never written, capped -----------


class BlowUpVehicleSim(VehicleSim):
    """The real vehicle; at step 30 of a seed divisible by 3 its velocity is set to 1e12."""

    def step(self, command: np.ndarray) -> StepInfo:
        self.steps = getattr(self, "steps", 0) + 1
        if self.seed % 3 == 0 and self.steps == 30:
            self.data.qvel[0] = 1e12
        return super().step(command)


class BlowUpVehicle(VehicleBackend):
    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> Simulation:
        assert isinstance(regime, TerrainParams) and isinstance(self.params, VehicleParams)
        return BlowUpVehicleSim(self.params, regime, seed, sample_dt)


@pytest.fixture
def blow_up_vehicle() -> Iterator[None]:
    reg.backends.add("test.blow_up_vehicle", BlowUpVehicle, params=VehicleParams)
    yield
    reg.backends.remove("test.blow_up_vehicle")


def small_hmmwv(*overrides: str) -> AbstractionSpec:
    return load_spec(
        ROOT / "specs" / "hmmwv.yaml",
        "smoke",
        [
            "backend.plugin=test.blow_up_vehicle",
            "backend.params.settle_s=0.2",
            "collection.episodes={flat: 6}",
            "collection.warmup_s=0.1",
            "collection.excitation.params.duration_min_s=0.5",
            "collection.excitation.params.duration_max_s=0.5",
            *overrides,
        ],
    )


@pytest.mark.usefixtures("blow_up_vehicle")
def test_blown_up_vehicle_episodes_are_retried_counted_and_never_written(tmp_path: Path) -> None:
    report = collect(small_hmmwv("collection.max_discarded=1.0"), tmp_path, workers=1)
    data = open_dataset(report.path)
    retried = [r for r in data.episodes if r.attempt > 0]
    assert retried and all(r.seed % 3 != 0 for r in data.episodes)  # no blown-up attempt was kept
    assert report.discarded == {"flat": {f"unstable ({REASON})": sum(r.attempt for r in data.episodes)}}
    assert data.attrs["summary"]["discarded"] == report.discarded
    # Every episode whole: 50 maneuver steps, 10 of them warm-up, the last command never simulated.
    assert [r.length for r in data.episodes] == [40] * 6


@pytest.mark.usefixtures("blow_up_vehicle")
def test_too_many_blown_up_vehicle_episodes_stop_collection(tmp_path: Path) -> None:
    with pytest.raises(CollectionError) as failure:
        collect(small_hmmwv("collection.max_discarded=0"), tmp_path, workers=1)
    assert str(failure.value).startswith(
        f"1 attempts were discarded, more than collection.max_discarded allows (0: 0 of 6 planned episodes), "
        f"most often 'unstable ({REASON})' (1, in regime 'flat')"
    )
