"""`plugins.vehicle.tyres`: the compiled tyre step equals the numpy reference, and the contact geometry
and forces read right on flat and sloped ground."""

from __future__ import annotations

import numpy as np

from plugins.vehicle.tmeasy import hmmwv_tmeasy
from plugins.vehicle.tyres import HeightField, TyreContact, flat_ground


def random_states(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    centres = rng.uniform([-20, -20, 0.38], [20, 20, 0.5], size=(4, 3))
    axes = rng.normal([0.0, 1.0, 0.0], 0.08, size=(4, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return (centres, axes, rng.normal(0, 5, (4, 3)), rng.normal(0, 1, (4, 3)), rng.normal(0, 20, 4),
            rng.uniform(0.2, 1.2, 4))  # fmt: skip


def test_the_compiled_step_equals_the_reference_on_flat_and_bumpy_ground() -> None:
    rng = np.random.default_rng(0)
    axis = np.linspace(-50, 50, 101)
    x, y = np.meshgrid(axis, axis)
    grounds = [flat_ground(), HeightField(0.3 * np.sin(x / 7.0) * np.cos(y / 11.0), 100.0)]
    for ground in grounds:
        fast, slow = TyreContact(ground, hmmwv_tmeasy(), 0.002), TyreContact(ground, hmmwv_tmeasy(), 0.002)
        slow.compiled = False
        for _ in range(300):
            state = random_states(rng)
            for a, b in zip(fast.step(*state), slow.step(*state), strict=True):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(fast.xe, slow.xe, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(fast.deflection, slow.deflection, rtol=1e-12, atol=1e-15)


def test_a_wheel_at_rest_on_a_slope_is_pressed_along_the_ground_normal() -> None:
    # A plane z = 0.1 x: the normal leans back by atan(0.1); a wheel 2 cm into it (along the normal)
    # feels Cz times that.
    axis = np.linspace(-50, 50, 11)
    x, _ = np.meshgrid(axis, axis)
    tyres = TyreContact(HeightField(0.1 * x, 100.0), hmmwv_tmeasy(), 0.002)
    tilt = np.arctan(0.1)
    normal = np.array([-np.sin(tilt), 0.0, np.cos(tilt)])
    centres = np.array([[0.0, 0.0, 0.0]] * 4) + (tyres.r0 - 0.02) * normal
    axes = np.tile([0.0, 1.0, 0.0], (4, 1))
    zero = np.zeros((4, 3))
    force, _, fz, points = tyres.step(centres, axes, zero, zero, np.zeros(4), np.ones(4))
    assert np.allclose(tyres.deflection, 0.02, rtol=1e-9)  # measured along the normal
    assert np.allclose(fz, hmmwv_tmeasy().cz * tyres.deflection, rtol=1e-9)
    assert np.allclose(force / np.linalg.norm(force, axis=1, keepdims=True), normal, atol=1e-9)
    assert np.allclose(points[:, 2], 0.1 * points[:, 0], atol=1e-12)


def test_a_driven_wheel_pushes_forward_and_a_skidding_one_is_pushed_back() -> None:
    tyres = TyreContact(flat_ground(), hmmwv_tmeasy(), 0.002)
    centres = np.array([[0.0, 0.0, tyres.r0 - 0.025]] * 4)
    axes = np.tile([0.0, 1.0, 0.0], (4, 1))
    velocity = np.tile([5.0, 0.0, 0.0], (4, 1))
    spin = np.array(
        [5.0 / 0.46 * 1.1, 5.0 / 0.46 * 0.9, 0.0, 5.0 / 0.46]
    )  # driving, braking, locked, rolling
    for _ in range(400):  # the tread relaxes to its steady force
        force, torque, _, _ = tyres.step(centres, axes, velocity, spin[:, None] * axes, spin, np.ones(4))
    assert force[0, 0] > 1000 and force[1, 0] < -1000 and force[2, 0] < -1000
    assert abs(force[3, 0]) < 0.1 * abs(force[0, 0])
    # The ground's forward push at the contact point turns the wheel backwards about its axis.
    assert torque[0, 1] < 0
