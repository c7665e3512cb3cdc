"""The `fk_box_clearance` terms compiled for the CPU (numba): the same formulas as the shield's torch
code, one configuration at a time with every point in registers, instead of a few hundred whole-batch
tensor operations. `FkBoxClearance` uses it for CPU tensors outside autograd and its torch code
elsewhere (a GPU, gradients); `tests/plugins/test_fk_shield.py` holds the two to 1e-12 m.

A configuration's links are placed by the torch FK (`KinematicTree`); the kernel takes their rotations
and origins and, per configuration: the sample points in the root frame; κ_ground, the lowest point
above `ground_z`; κ_vehicle, the least box signed distance of the distal points to the vehicle box padded
for them and of the proximal points to the box padded for those; κ_self, the least signed distance of
each pair's points (link i's) to box j, in box j's frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import torch


@dataclass(frozen=True)
class KernelGeometry:
    """The shield's constants as the kernel reads them (float64; cast per call to the batch's dtype).

    Attributes:
        samples: The sample points, link after link, in their link's frame. Shape: (P, 3).
        point_link: Each point's link. Shape: (P,).
        point_class: 0 not checked against the vehicle (mounted), 1 proximal, 2 distal. Shape: (P,).
        pair_box, pair_start, pair_stop: Per (link i, box j) pair of κ_self: j, and the range of link i's
            points. Shape: (Q,) each.
        box_center, box_half: Each link's box in its frame. Shape: (L, 3).
        vehicle_center, proximal_half, distal_half: The vehicle box and its two paddings. Shape: (3,).
        ground_z: The ground height.
    """

    samples: np.ndarray
    point_link: np.ndarray
    point_class: np.ndarray
    pair_box: np.ndarray
    pair_start: np.ndarray
    pair_stop: np.ndarray
    box_center: np.ndarray
    box_half: np.ndarray
    vehicle_center: np.ndarray
    proximal_half: np.ndarray
    distal_half: np.ndarray
    ground_z: float

    def cast(self, dtype: np.dtype) -> tuple[np.ndarray, ...]:
        """The float arrays in `dtype`, in `_terms`' argument order after the poses."""
        f = lambda a: np.ascontiguousarray(a, dtype=dtype)  # noqa: E731
        return (f(self.samples), self.point_link, self.point_class, self.pair_box, self.pair_start,
                self.pair_stop, f(self.box_center), f(self.box_half), f(self.vehicle_center),
                f(self.proximal_half), f(self.distal_half))  # fmt: skip


@numba.njit(cache=True, inline="always")
def _sdf(x: float, y: float, z: float, hx: float, hy: float, hz: float) -> float:  # pragma: no cover
    ex, ey, ez = abs(x) - hx, abs(y) - hy, abs(z) - hz
    deepest = max(max(ex, ey), ez)
    if deepest < 0:
        return deepest
    ox, oy, oz = max(ex, 0.0), max(ey, 0.0), max(ez, 0.0)
    return np.sqrt(ox * ox + oy * oy + oz * oz)


@numba.njit(cache=True)
def _terms(rotation, translation, samples, point_link, point_class, pair_box, pair_start, pair_stop,
           box_center, box_half, vehicle_center, proximal_half, distal_half, ground_z, out):  # fmt: skip  # pragma: no cover
    batch, points = rotation.shape[0], samples.shape[0]
    world = np.empty((points, 3), dtype=samples.dtype)
    for b in range(batch):
        lowest, vehicle, own = np.inf, np.inf, np.inf
        for n in range(points):
            k = point_link[n]
            for i in range(3):
                world[n, i] = (rotation[b, k, i, 0] * samples[n, 0] + rotation[b, k, i, 1] * samples[n, 1]
                               + rotation[b, k, i, 2] * samples[n, 2] + translation[b, k, i])  # fmt: skip
            lowest = min(lowest, world[n, 2])
            kind = point_class[n]
            if kind > 0:
                half = distal_half if kind == 2 else proximal_half
                d = _sdf(world[n, 0] - vehicle_center[0], world[n, 1] - vehicle_center[1],
                         world[n, 2] - vehicle_center[2], half[0], half[1], half[2])  # fmt: skip
                vehicle = min(vehicle, d)
        for q in range(pair_box.shape[0]):
            j = pair_box[q]
            r = rotation[b, j]
            cx = (
                translation[b, j, 0]
                + r[0, 0] * box_center[j, 0]
                + r[0, 1] * box_center[j, 1]
                + r[0, 2] * box_center[j, 2]
            )
            cy = (
                translation[b, j, 1]
                + r[1, 0] * box_center[j, 0]
                + r[1, 1] * box_center[j, 1]
                + r[1, 2] * box_center[j, 2]
            )
            cz = (
                translation[b, j, 2]
                + r[2, 0] * box_center[j, 0]
                + r[2, 1] * box_center[j, 1]
                + r[2, 2] * box_center[j, 2]
            )
            for n in range(pair_start[q], pair_stop[q]):
                ox, oy, oz = world[n, 0] - cx, world[n, 1] - cy, world[n, 2] - cz
                x = ox * r[0, 0] + oy * r[1, 0] + oz * r[2, 0]
                y = ox * r[0, 1] + oy * r[1, 1] + oz * r[2, 1]
                z = ox * r[0, 2] + oy * r[1, 2] + oz * r[2, 2]
                own = min(own, _sdf(x, y, z, box_half[j, 0], box_half[j, 1], box_half[j, 2]))
        out[b, 0] = lowest - ground_z
        out[b, 1] = vehicle
        out[b, 2] = own


class CompiledTerms:
    """The compiled terms of one shield's geometry (its arrays cast once per dtype).

    Args:
        geometry: The shield's constants.
    """

    def __init__(self, geometry: KernelGeometry) -> None:
        self.geometry = geometry
        self._cast: dict[np.dtype, tuple[np.ndarray, ...]] = {}

    def __call__(self, rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
        """κ_ground, κ_vehicle and κ_self of a batch of link poses, as columns. Shapes: rotation
        (batch, L, 3, 3), translation (batch, L, 3), CPU, float32 or float64 → (batch, 3), same dtype."""
        r = np.ascontiguousarray(rotation.detach().numpy())
        dtype = r.dtype
        if dtype not in self._cast:
            self._cast[dtype] = self.geometry.cast(dtype)
        t = np.ascontiguousarray(translation.detach().numpy(), dtype=dtype)
        out = np.empty((len(r), 3), dtype=dtype)
        _terms(r, t, *self._cast[dtype], dtype.type(self.geometry.ground_z), out)  # type: ignore[call-arg]
        return torch.from_numpy(out)
