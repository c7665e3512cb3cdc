"""The compiled soil footprint against the formulas written out in plain numpy (`soil.reference`), on
the wheel states of a real soft-soil run and across tile borders: forces, torques, sinkage, ruts."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from plugins.vehicle import backend as vehicle
from plugins.vehicle.soil import TILE, SoilGrid, SoilParams, reference


class Checked(SoilGrid):
    """A soil grid that checks every wheel call against `reference` on a copy of its ruts."""

    calls: list[int] = []

    def wheel(self, center, spin_axis, velocity, omega, radius, width):  # type: ignore[no-untyped-def]
        twin = copy.deepcopy(self)
        want = reference(twin, center, spin_axis, velocity, omega, radius, width)
        got = super().wheel(center, spin_axis, velocity, omega, radius, width)
        scale = max(1.0, float(np.abs(want["force"]).max()))
        np.testing.assert_allclose(got.force, want["force"], rtol=1e-9, atol=1e-9 * scale)
        np.testing.assert_allclose(got.torque, want["torque"], rtol=1e-9, atol=1e-9 * scale)
        assert got.normal_force == pytest.approx(want["normal"], rel=1e-9, abs=1e-9 * scale)
        assert got.sinkage == pytest.approx(want["sinkage"], rel=1e-12, abs=1e-15)
        assert set(self.tiles) == set(twin.tiles)
        for key, tile in twin.tiles.items():
            np.testing.assert_allclose(self.tiles[key], tile, rtol=0, atol=1e-15)
        Checked.calls.append(int(want["normal"] > 0))
        return got

    def wheels(self, kinematics, radius, width, bodies, xfrc, force_sum, normal_sum, sinkage_max):  # type: ignore[no-untyped-def]
        twin = copy.deepcopy(self)
        wants = [reference(twin, *(kinematics[i, k].copy() for i in range(4)), radius, width)
                 for k in range(kinematics.shape[1])]  # fmt: skip
        normal_before, sinkage_before = normal_sum.copy(), sinkage_max.copy()
        super().wheels(kinematics, radius, width, bodies, xfrc, force_sum, normal_sum, sinkage_max)
        for k, want in enumerate(wants):
            scale = max(1.0, float(np.abs(want["force"]).max()))
            np.testing.assert_allclose(xfrc[bodies[k], :3], want["force"], rtol=1e-9, atol=1e-9 * scale)
            np.testing.assert_allclose(xfrc[bodies[k], 3:], want["torque"], rtol=1e-9, atol=1e-9 * scale)
            normal = normal_sum[k] - normal_before[k]
            assert normal == pytest.approx(want["normal"], rel=1e-9, abs=1e-9 * scale)
            assert sinkage_max[k] == pytest.approx(
                max(sinkage_before[k], want["sinkage"]), rel=1e-12, abs=1e-15
            )
            Checked.calls.append(int(want["normal"] > 0))
        # The compiled call allocates every tile its footprint's box touches, the formulas only those of
        # the nodes under the wheel: a tile one side lacks must be untouched soil on the other.
        mine, theirs, fresh = self.tiles, twin.tiles, np.zeros((TILE, TILE))
        assert set(theirs) <= set(mine)
        for key, tile in mine.items():
            np.testing.assert_allclose(tile, theirs.get(key, fresh), rtol=0, atol=1e-15)


def test_the_footprint_matches_the_formulas_on_a_soft_soil_run(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(vehicle, "SoilGrid", Checked)
    Checked.calls.clear()
    sim = vehicle.VehicleBackend(vehicle.VehicleParams(settle_s=0.2)).make(
        vehicle.TerrainParams(terrain="soft_soil"), 0, 0.01
    )
    sim.reset()
    for k in range(24):  # a launch, then a turn: both travel directions of the grid
        sim.step(np.array([0.8 if k > 12 else 0.0, 1.0, 0.0]))
    # The four wheels were in the soil at (nearly) every physics step, across tile borders too.
    assert len(Checked.calls) > 350 and np.mean(Checked.calls) > 0.9
    assert len(sim.soil.tiles) >= 2 and sim.soil.max_rut_depth() > 0.01  # type: ignore[attr-defined]


def test_a_footprint_across_four_tiles_leaves_the_same_ruts() -> None:
    grid, border = Checked(SoilParams()), TILE * SoilParams().grid  # the corner of four tiles
    axis = np.array([np.sin(0.3), np.cos(0.3), 0.0])  # yawed 0.3 rad
    Checked.calls.clear()
    for k in range(3):  # sinking deeper each time, rolling and slipping over its own rut
        center = np.array([border + 0.02 * k, border, 0.45 - 0.03 * k])
        grid.wheel(center, axis, np.array([2.0, -0.6, -0.1]), np.array([-3.0, 8.0, 0.5]), 0.47, 0.32)
    assert Checked.calls == [1, 1, 1] and len(grid.tiles) == 4 and grid.max_rut_depth() > 0.05
    # The same three through `wheels` (one wheel each time) on a fresh grid.
    batched, xfrc = Checked(SoilParams()), np.zeros((2, 6))
    for k in range(3):
        center = np.array([border + 0.02 * k, border, 0.45 - 0.03 * k])
        kinematics = np.array([center, axis, [2.0, -0.6, -0.1], [-3.0, 8.0, 0.5]])[:, None, :]
        batched.wheels(
            kinematics, 0.47, 0.32, np.array([1]), xfrc, np.zeros((1, 3)), np.zeros(1), np.zeros(1)
        )
    assert Checked.calls == [1] * 6 and set(batched.tiles) == set(grid.tiles)
    for key, tile in grid.tiles.items():
        np.testing.assert_array_equal(batched.tiles[key], tile)


def test_new_tiles_past_the_first_pool_are_read_and_written() -> None:
    # Every ninth new tile grows the pool; a read or write that allocates it must use the grown one.
    grid = SoilGrid(SoilParams())
    for k in range(2 * len(grid.pool) + 1):
        i, j = np.array([k * TILE + 3]), np.array([5])
        assert grid.gather(i, j)[0] == 0.0
        grid.scatter(np.array([k * TILE + 7]), j, np.array([-0.01 * (k + 1)]))
    assert len(grid.tiles) == 17 and len(grid.pool) >= 17
    assert [grid.tiles[(k, 0)][7, 5] for k in range(17)] == pytest.approx(
        [-0.01 * (k + 1) for k in range(17)]
    )


def test_wheels_rolling_into_new_tiles_match_the_formulas() -> None:
    # `wheels` keeps each wheel's tile slots while it stays in the same tiles; rolling over a border
    # must pick up the new tile (the formulas' copy of the ruts is the judge, call by call).
    h = SoilParams().grid
    grid, xfrc = Checked(SoilParams()), np.zeros((3, 6))
    axis = np.array([0.0, 1.0, 0.0])
    Checked.calls.clear()
    seen = []
    for k in range(60):  # one wheel 2 cm a call from one tile well into the next, one held in the first
        x = TILE * h - 0.6 + 0.02 * k
        kinematics = np.array([
            [[x, 1.0, 0.44], [1.5, 1.0, 0.44]], [axis, axis], [[2.0, 0.0, 0.0]] * 2, [[0.0, 4.6, 0.0]] * 2,
        ])  # fmt: skip
        grid.wheels(
            kinematics, 0.47, 0.32, np.array([1, 2]), xfrc, np.zeros((2, 3)), np.zeros(2), np.zeros(2)
        )
        seen.append(len(grid.tiles))
    assert len(Checked.calls) == 120 and all(Checked.calls)
    assert seen[0] == 1 and seen[-1] == 2  # the first wheel crossed, the other stayed
