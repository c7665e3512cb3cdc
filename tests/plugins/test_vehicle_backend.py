"""Physics checks of the MuJoCo HMMWV backend on its three terrains (short real simulations)."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.vehicle.backend import CATALOG, TerrainParams, VehicleBackend, VehicleParams, VehicleSim

CORNERS = ("fl", "fr", "rl", "rr")


def make(terrain: str, seed: int = 0, **kwargs: object) -> VehicleSim:
    sim = VehicleBackend(VehicleParams()).make(TerrainParams(terrain=terrain, **kwargs), seed, 0.01)  # type: ignore[arg-type]
    sim.reset()
    assert isinstance(sim, VehicleSim)
    return sim


def drive(sim: VehicleSim, command: tuple[float, float, float], seconds: float) -> np.ndarray:
    """Hold `command`; returns the signals after every step. Shape: (steps, n_signals)."""
    rows = []
    for _ in range(round(seconds / sim.sample_dt)):
        info = sim.step(np.array(command))
        assert not info.unstable, info.reason
        rows.append(sim.read())
    return np.array(rows)


def col(rows: np.ndarray, name: str) -> np.ndarray:
    return rows[..., CATALOG.index(name)]


def wheels(rows: np.ndarray, quantity: str) -> np.ndarray:
    return np.stack([col(rows, f"wheel.{c}.{quantity}") for c in CORNERS], axis=-1)


def test_static_normal_forces_sum_to_weight() -> None:
    sim = make("flat")
    rows = drive(sim, (0.0, 0.0, 1.0), 1.0)
    weight = sim.model.body_mass.sum() * 9.81
    total = wheels(rows[-50:], "normal_force").sum(axis=1).mean()
    assert abs(total / weight - 1) < 0.01


def test_free_rolling_slip_is_small() -> None:
    sim = make("flat")
    drive(sim, (0.0, 0.5, 0.0), 3.0)
    rolling = drive(sim, (0.0, 0.0, 0.0), 1.0)
    assert col(rolling, "chassis.vel_body.x").min() > 3.0
    assert np.abs(wheels(rolling, "slip_long")).max() < 0.02


def test_braking_shifts_load_forward_and_cornering_outward() -> None:
    sim = make("flat")
    cruise = drive(sim, (0.0, 0.4, 0.0), 3.0)[-20:]
    braking = drive(sim, (0.0, 0.0, 0.6), 0.6)[-20:]
    front = lambda rows: wheels(rows, "normal_force")[:, :2].sum(axis=1).mean()  # noqa: E731
    assert front(braking) > 1.15 * front(cruise)
    sim = make("flat")
    drive(sim, (0.0, 0.4, 0.0), 2.5)
    left_turn = drive(sim, (0.6, 0.2, 0.0), 2.0)[-50:]
    fz = wheels(left_turn, "normal_force").mean(axis=0)
    assert col(left_turn, "chassis.ang_vel_body.z").mean() > 0.1
    assert fz[1] + fz[3] > 1.2 * (fz[0] + fz[2])  # right (outside) wheels carry more


@pytest.fixture(scope="module")
def soil_and_rigid() -> tuple[VehicleSim, np.ndarray, np.ndarray]:
    command = (0.0, 0.45, 0.0)
    soil = make("soft_soil")
    soil_rows = drive(soil, command, 5.0)
    rigid_rows = drive(make("flat"), command, 5.0)
    return soil, soil_rows, rigid_rows


def test_soil_slips_and_sinks_unlike_rigid(soil_and_rigid: tuple[VehicleSim, np.ndarray, np.ndarray]) -> None:
    _, soil, rigid = soil_and_rigid
    slip_soil = wheels(soil[-200:], "slip_long").mean()
    slip_rigid = wheels(rigid[-200:], "slip_long").mean()
    assert 0.04 < slip_soil < 0.35, slip_soil
    assert abs(slip_rigid) < 0.02
    assert slip_soil > 4 * abs(slip_rigid)
    assert wheels(soil[-100:], "sinkage").mean() > 0.02
    assert np.all(wheels(rigid, "sinkage") == 0)
    # The same command from rest evolves differently: soil is slower and rides lower.
    assert col(soil, "chassis.vel_body.x")[-1] < 0.85 * col(rigid, "chassis.vel_body.x")[-1]
    assert col(soil, "chassis.pos.z").mean() < col(rigid, "chassis.pos.z").mean() - 0.02


def test_soil_ruts_persist(soil_and_rigid: tuple[VehicleSim, np.ndarray, np.ndarray]) -> None:
    sim, _, _ = soil_and_rigid
    assert sim.soil is not None
    # The start position, long left behind, still carries the rut of the settled wheels.
    h = sim.soil.params.grid
    start = np.array([round(1.649 / h)]), np.array([round(0.910 / h)])
    assert sim.soil.gather(*start)[0] < -0.02
    assert sim.soil.max_rut_depth() > 0.03


def test_bumpy_normal_forces_vary_and_vehicle_stays_upright() -> None:
    command = (0.0, 0.3, 0.0)
    bumpy = drive(make("bumpy", seed=3), command, 8.0)
    flat = drive(make("flat"), command, 8.0)
    # Driving straight at a gentle throttle, the flat ground's loads change only with the slow
    # acceleration; the bumps (8-60 m waves) move them and the chassis up and down.
    spread = lambda rows: wheels(rows[-300:], "normal_force").std(axis=0).mean()  # noqa: E731
    assert spread(bumpy) > 2.0 * spread(flat)
    assert np.ptp(col(bumpy, "chassis.pos.z")) > 10 * np.ptp(col(flat, "chassis.pos.z"))
    assert np.abs(col(bumpy, "chassis.roll")).max() < 0.3
    assert np.all(col(bumpy, "terrain.patch_id") == 3)


def test_bumpy_patch_is_rebuilt_from_its_id() -> None:
    a = make("bumpy", seed=5).model.hfield_data.copy()
    b = make("bumpy", seed=21).model.hfield_data.copy()  # 21 mod 16 = 5
    c = make("bumpy", seed=6).model.hfield_data.copy()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_sample_dt_must_be_a_multiple_of_the_physics_step() -> None:
    with pytest.raises(ValueError, match="whole multiple"):
        VehicleBackend(VehicleParams()).make(TerrainParams(), 0, 0.003)


@pytest.mark.parametrize(("terrain", "seconds"), [("flat", 1.5), ("bumpy", 1.5), ("soft_soil", 0.2)])
def test_the_compiled_step_is_the_plain_numpy_step(
    terrain: str, seconds: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`plugins.vehicle.substep` and the compiled driveline against `_substep_reference` and
    `Driveline.step_reference`, from the same reset, under steering, throttle and braking; soil only
    for 0.2 s, since its plastic ruts amplify a rounding difference within a second."""
    from plugins.vehicle.driveline import Driveline

    def run(compiled: bool) -> np.ndarray:
        monkeypatch.setattr(VehicleSim, "compiled", compiled)
        monkeypatch.setattr(Driveline, "compiled", compiled)
        sim = make(terrain, seed=3)
        rows = [sim.read()]
        for k in range(round(seconds / sim.sample_dt)):
            t = k * sim.sample_dt
            sim.step(np.array([0.6 * np.sin(2.0 * t), 0.7 if t < 1.0 else 0.1, 0.4 if t >= 1.0 else 0.0]))
            rows.append(sim.read())
        return np.array(rows)

    reference, compiled = run(False), run(True)
    assert np.ptp(col(reference, "chassis.vel_body.x")) > 0.1  # it drove
    np.testing.assert_allclose(compiled, reference, rtol=1e-8, atol=1e-8)
