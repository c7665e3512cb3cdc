"""Seeded library of bumpy rigid height-field patches."""

from __future__ import annotations

import functools

import numpy as np

PATCH_SIZE = 600.0  # m, square, centred on the start position
PATCH_RES = 1.0  # m between height samples


@functools.lru_cache(maxsize=8)
def bumpy_patch(
    patch_id: int, amplitude: float, min_wavelength: float = 8.0, max_wavelength: float = 60.0
) -> np.ndarray:
    """Heights (m) of patch `patch_id`: a sum of random plane waves, scaled to peak `amplitude`.

    The patch is deterministic in its id, and shifted so that the start position (the centre) is at 0.

    Returns:
        Heights on a regular grid, rows along y. Shape: (n, n) with n = PATCH_SIZE / PATCH_RES + 1.
    """
    rng = np.random.default_rng([0xB0B, patch_id])
    n = round(PATCH_SIZE / PATCH_RES) + 1
    axis = np.linspace(-PATCH_SIZE / 2, PATCH_SIZE / 2, n)
    x, y = np.meshgrid(axis, axis)
    heights = np.zeros((n, n))
    for _ in range(24):
        wavelength = np.exp(rng.uniform(np.log(min_wavelength), np.log(max_wavelength)))
        angle = rng.uniform(0, 2 * np.pi)
        phase = rng.uniform(0, 2 * np.pi)
        k = 2 * np.pi / wavelength
        # Longer waves get larger amplitudes (a rough-terrain-like spectrum).
        heights += wavelength * np.cos(k * (np.cos(angle) * x + np.sin(angle) * y) + phase)
    heights -= heights[n // 2, n // 2]
    heights *= amplitude / np.abs(heights).max()
    return heights
