"""SCM-type deformable soil acting on rigid wheels (Bekker–Wong pressure–sinkage, Janosi–Hanamoto shear).

The soil is a height grid (spacing `h`) of the *plastic* surface, stored in tiles allocated where
wheels go, so ruts persist for the whole episode. Per wheel and physics step, on the grid nodes under
the tyre footprint:

1. elastic trial   σ = K_e · (z_p − z_w)          (z_w: tyre surface height, z_p: plastic surface)
2. plastic yield   σ_y = (K_c/b + K_φ) · sⁿ       (s: sinkage below the undisturbed level)
   if σ > σ_y: σ = σ_y and the plastic surface drops to z_w + σ/K_e (the rut)
3. damping         σ += R · max(−v_n, 0)
4. shear           τ = (c + σ tan φ)(1 − e^(−j/K)), j = |v_slip| · ℓ / v_roll, where ℓ is the node's
   distance behind the leading edge of the contact patch (Janosi's j = slip · ℓ, per node as in SCM,
   so traction depends on slip like a tyre curve rather than integrating slip forever).

Pressure acts along the tyre-surface normal in the wheel plane (its horizontal part is the
compaction rolling resistance); shear opposes the slip velocity of the contact. Forces and torques
are applied at the wheel centre through `xfrc_applied`. Soil forces are local to the footprint: no
bulldozing and no lateral push from rut walls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TILE = 128
UP = np.array([0.0, 0.0, 1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of 3-vectors or (n, 3) rows, the same arithmetic as np.cross (bit for bit) without
    its per-call axis handling, which dominated the soil step (about 10 µs a call)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


@dataclass(frozen=True)
class SoilParams:
    """SCM soil parameters (Chrono's HMMWV demo set by default)."""

    k_phi: float = 2e6  # N/m^(n+2)
    k_c: float = 0.0  # N/m^(n+1)
    n: float = 1.1
    cohesion: float = 0.0  # Pa
    friction_angle_deg: float = 30.0
    janosi_k: float = 0.01  # m
    elastic_k: float = 2e8  # Pa/m
    damping: float = 3e4  # Pa*s/m
    grid: float = 0.05  # m


@dataclass
class WheelContact:
    """Soil forces on one wheel in one step (world frame)."""

    force: np.ndarray  # (3,)
    torque: np.ndarray  # (3,) about the wheel centre
    normal_force: float
    sinkage: float


class SoilGrid:
    """The plastic surface height of the soil, in lazily allocated tiles (0 = undisturbed)."""

    def __init__(self, params: SoilParams) -> None:
        self.params = params
        self.tiles: dict[tuple[int, int], np.ndarray] = {}

    def _tile(self, key: tuple[int, int]) -> np.ndarray:
        tile = self.tiles.get(key)
        if tile is None:
            tile = self.tiles[key] = np.zeros((TILE, TILE))
        return tile

    def gather(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Heights at integer nodes (i, j). Shape: like i."""
        ti, tj = i // TILE, j // TILE
        if ti.min() == ti.max() and tj.min() == tj.max():  # one tile: most footprints
            return self._tile((int(ti[0]), int(tj[0])))[i % TILE, j % TILE]
        out = np.empty(i.shape)
        for key in set(zip(ti.tolist(), tj.tolist(), strict=True)):
            mask = (ti == key[0]) & (tj == key[1])
            out[mask] = self._tile(key)[i[mask] % TILE, j[mask] % TILE]
        return out

    def scatter(self, i: np.ndarray, j: np.ndarray, values: np.ndarray) -> None:
        """Write heights at integer nodes (i, j)."""
        if i.size == 0:
            return
        ti, tj = i // TILE, j // TILE
        if ti.min() == ti.max() and tj.min() == tj.max():
            self._tile((int(ti[0]), int(tj[0])))[i % TILE, j % TILE] = values
            return
        for key in set(zip(ti.tolist(), tj.tolist(), strict=True)):
            mask = (ti == key[0]) & (tj == key[1])
            self._tile(key)[i[mask] % TILE, j[mask] % TILE] = values[mask]

    def max_rut_depth(self) -> float:
        """Deepest plastic deformation so far (m, positive down)."""
        return max((-tile.min() for tile in self.tiles.values()), default=0.0)

    def wheel(
        self,
        center: np.ndarray,
        spin_axis: np.ndarray,
        velocity: np.ndarray,
        omega: np.ndarray,
        radius: float,
        width: float,
    ) -> WheelContact:
        """Soil forces on a wheel; updates the ruts.

        Args:
            center: Wheel centre, world. Shape: (3,).
            spin_axis: Unit spin axis, world. Shape: (3,).
            velocity: Linear velocity of the centre, world. Shape: (3,).
            omega: Angular velocity of the wheel, world. Shape: (3,).
            radius: Tyre radius (m).
            width: Tyre width (m).
        """
        p = self.params
        h = p.grid
        up = UP
        bottom = center[2] - radius
        if bottom > 0.005:  # above the undisturbed level: no contact possible
            return WheelContact(np.zeros(3), np.zeros(3), 0.0, 0.0)
        none = WheelContact(np.zeros(3), np.zeros(3), 0.0, 0.0)
        forward = _cross(spin_axis, up)
        forward /= np.linalg.norm(forward)
        left = _cross(up, forward)
        half_len = min(0.9 * radius, np.sqrt(max(2 * radius * (0.02 - bottom), 1e-6)))
        half_width = width / 2
        extent = abs(forward[:2]) * half_len + abs(left[:2]) * half_width
        i0, i1 = (
            np.floor((center[:2] - extent) / h).astype(int),
            np.ceil((center[:2] + extent) / h).astype(int),
        )
        axis_i, axis_j = np.arange(i0[0], i1[0] + 1), np.arange(i0[1], i1[1] + 1)
        gi, gj = np.repeat(axis_i, axis_j.size), np.tile(axis_j, axis_i.size)  # the (i, j) grid, i-major
        rel = np.stack([gi * h - center[0], gj * h - center[1]], axis=1)
        dx = rel @ forward[:2]
        dy = rel @ left[:2]
        inside = (np.abs(dx) < half_len) & (np.abs(dy) < half_width)
        if not inside.any():
            return none
        gi, gj, dx = gi[inside], gj[inside], dx[inside]
        dz = np.sqrt(radius**2 - dx**2)
        z_wheel = center[2] - dz
        z_plastic = self.gather(gi, gj)
        contact = z_wheel < z_plastic
        if not contact.any():
            return none
        gi, gj, dx, dz = gi[contact], gj[contact], dx[contact], dz[contact]
        z_wheel, z_plastic = z_wheel[contact], z_plastic[contact]
        sinkage = np.maximum(-z_wheel, 0.0)
        sigma = p.elastic_k * (z_plastic - z_wheel)
        yield_stress = (p.k_c / width + p.k_phi) * sinkage**p.n
        plastic = sigma > yield_stress
        sigma = np.where(plastic, yield_stress, sigma)
        self.scatter(gi[plastic], gj[plastic], z_wheel[plastic] + sigma[plastic] / p.elastic_k)
        # Points of the tyre surface relative to the centre, and their velocity.
        offsets = dx[:, None] * forward + (-dz)[:, None] * up
        point_velocity = velocity + _cross(omega, offsets)
        sigma = np.maximum(sigma + p.damping * np.maximum(-point_velocity[:, 2], 0.0), 0.0)
        normals = -offsets / radius
        area = h * h
        f_normal = (sigma * area)[:, None] * normals
        # Shear from the slip velocity of the contact (tangential to the ground).
        slip = velocity + _cross(omega, -radius * up)
        slip[2] = 0.0
        slip_speed = float(np.linalg.norm(slip))
        travel = float(velocity @ forward)
        roll_speed = max(abs(travel), abs(float(omega @ spin_axis)) * radius, 0.5)
        direction = 1.0 if travel >= 0 else -1.0
        behind_edge = direction * (dx.max() if direction > 0 else dx.min()) - direction * dx
        j = slip_speed * behind_edge / roll_speed + 1e-9
        tau = (p.cohesion + sigma * np.tan(np.deg2rad(p.friction_angle_deg))) * (1 - np.exp(-j / p.janosi_k))
        slip_dir = slip / slip_speed if slip_speed > 1e-9 else np.zeros(3)
        f_shear = -(tau * area)[:, None] * slip_dir
        forces = f_normal + f_shear
        return WheelContact(
            force=forces.sum(axis=0),
            torque=_cross(offsets, forces).sum(axis=0),
            normal_force=float(f_normal[:, 2].sum()),
            sinkage=float(sinkage.max()),
        )
