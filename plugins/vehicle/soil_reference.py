"""The soil footprint of `plugins.vehicle.soil` written out in plain vectorized numpy: the readable
version that the compiled footprint is tested and benchmarked against."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from plugins.vehicle.soil import SoilGrid


def reference(grid: SoilGrid, center: np.ndarray, axis: np.ndarray, velocity: np.ndarray,
              omega: np.ndarray, radius: float, width: float) -> dict[str, Any]:  # fmt: skip
    """`SoilGrid.wheel` written out in plain vectorized numpy, node by node as the module docstring says:
    the readable version that the compiled footprint is tested and benchmarked against
    (`scripts/bench_backend.py --soil-baseline`). Updates the grid's ruts.

    Returns:
        {"force", "torque", "normal", "sinkage"} as in `WheelContact`.
    """
    p = grid.params
    h, up = p.grid, np.array([0.0, 0.0, 1.0])
    zero = {"force": np.zeros(3), "torque": np.zeros(3), "normal": 0.0, "sinkage": 0.0}
    bottom = center[2] - radius
    if bottom > 0.005:
        return zero
    forward = np.cross(axis, up)
    forward /= np.linalg.norm(forward)
    left = np.cross(up, forward)
    half_len = min(0.9 * radius, np.sqrt(max(2 * radius * (0.02 - bottom), 1e-6)))
    extent = abs(forward[:2]) * half_len + abs(left[:2]) * width / 2
    lo, hi = np.floor((center[:2] - extent) / h).astype(int), np.ceil((center[:2] + extent) / h).astype(int)
    gi, gj = (
        g.ravel()
        for g in np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
    )
    rel = np.stack([gi * h - center[0], gj * h - center[1]], axis=1)
    dx, dy = rel @ forward[:2], rel @ left[:2]
    inside = (np.abs(dx) < half_len) & (np.abs(dy) < width / 2)
    if not inside.any():
        return zero
    gi, gj, dx = gi[inside], gj[inside], dx[inside]
    dz = np.sqrt(radius**2 - dx**2)
    z_wheel = center[2] - dz
    z_plastic = grid.gather(gi, gj)
    hit = z_wheel < z_plastic
    if not hit.any():
        return zero
    gi, gj, dx, dz, z_wheel, z_plastic = gi[hit], gj[hit], dx[hit], dz[hit], z_wheel[hit], z_plastic[hit]
    sinkage = np.maximum(-z_wheel, 0.0)
    sigma = np.minimum(p.elastic_k * (z_plastic - z_wheel), (p.k_c / width + p.k_phi) * sinkage**p.n)
    grid.scatter(gi, gj, np.minimum(z_plastic, z_wheel + sigma / p.elastic_k))  # yielding nodes sink
    offsets = dx[:, None] * forward - dz[:, None] * up
    sigma = np.maximum(sigma + p.damping * np.maximum(offsets @ velocity / radius, 0.0), 0.0)
    f_normal = (sigma * h * h / dz)[:, None] * (-offsets)
    slip = velocity + np.cross(omega, -radius * up)
    slip[2] = 0.0
    speed, travel = np.linalg.norm(slip), velocity @ forward
    roll = max(abs(travel), abs(omega @ axis) * radius, 0.5)
    sign = 1.0 if travel >= 0 else -1.0
    behind = sign * (dx.max() if sign > 0 else dx.min()) - sign * dx
    tau = (p.cohesion + sigma * np.tan(np.deg2rad(p.friction_angle_deg))) * (
        1 - np.exp(-(speed * behind / roll + 1e-9) / p.janosi_k)
    )
    forces = f_normal - (tau * h * h)[:, None] * (slip / speed if speed > 1e-9 else 0.0)
    return {"force": forces.sum(0), "torque": np.cross(offsets, forces).sum(0),
            "normal": f_normal[:, 2].sum(), "sinkage": sinkage.max()}  # fmt: skip
