"""SCM-type deformable soil acting on rigid wheels (Bekker–Wong pressure–sinkage, Janosi–Hanamoto shear).

The soil is a height grid (spacing `h`) of the *plastic* surface, stored in tiles allocated where
wheels go, so ruts persist for the whole episode. Per wheel and physics step, on the grid nodes under
the tyre footprint:

1. elastic trial   σ = K_e · (z_p − z_w)          (z_w: tyre surface height, z_p: plastic surface)
2. plastic yield   σ_y = (K_c/b + K_φ) · sⁿ       (s: sinkage below the undisturbed level)
   if σ > σ_y: σ = σ_y and the plastic surface drops to z_w + σ/K_e (the rut)
3. damping         σ += R · max(v_n, 0)   (v_n: the rim point's speed into the soil along its normal)
4. shear           τ = (c + σ tan φ)(1 − e^(−j/K)), j = |v_slip| · ℓ / v_roll, where ℓ is the node's
   distance behind the leading edge of the contact patch (Janosi's j = slip · ℓ, per node as in SCM,
   so traction depends on slip like a tyre curve rather than integrating slip forever).

Pressure acts on the rim as in Wong's rigid-wheel theory: a node's σ (Bekker's plate pressure, per
horizontal area h²) loads the rim element above it, of area h²/cos θ, along the rim's inward normal;
its vertical part is σ·h² (the full plate support; Chrono's SCM applies that vertically) and its
horizontal part σ·h²·tan θ is the compaction resistance. Damping uses the tyre-surface point's speed
into the soil along that normal. Shear opposes the slip velocity of the contact. Forces and torques
are applied at the wheel centre through `xfrc_applied`. Soil forces are local to the footprint: no
bulldozing and no lateral push from rut walls. The per-node loop is compiled with numba
(`tests/plugins/test_soil.py` checks it against the formulas in plain numpy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from plugins.vehicle.soil_reference import reference

TILE = 128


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
    # Node spacing. Chrono's HMMWV demo uses 0.05 m; that puts 5 nodes along the 0.27 m contact of a
    # rolling HMMWV wheel and the drawbar pull at 5 % slip half the Bekker-Wong-Janosi value
    # (scripts/vehicle_tests.py drawbar); 0.025 m is within 10 % at every slip.
    grid: float = 0.025  # m


@dataclass
class WheelContact:
    """Soil forces on one wheel in one step (world frame)."""

    force: np.ndarray  # (3,)
    torque: np.ndarray  # (3,) about the wheel centre
    normal_force: float
    sinkage: float


class SoilGrid:
    """The plastic surface height of the soil, in lazily allocated tiles (0 = undisturbed)."""

    compiled = True
    """False: `wheel` runs `reference` (plain numpy, several times slower; a benchmark's baseline)."""

    def __init__(self, params: SoilParams) -> None:
        self.params = params
        self.pool = np.zeros((8, TILE, TILE))
        """The allocated tiles; `slots` maps a tile's (i, j) to its index here."""
        self.slots: dict[tuple[int, int], int] = {}
        self._key = b""
        """`wheels`' last tile ranges (`_boxes`) and their pool slots, reused while no wheel leaves them."""
        self._slots = np.zeros((0, 2, 2), dtype=np.int64)
        p = params
        self.constants = np.array([
            p.grid, p.elastic_k, p.k_c, p.k_phi, p.n, p.damping, p.cohesion,
            np.tan(np.deg2rad(p.friction_angle_deg)), p.janosi_k,
        ])  # fmt: skip

    @property
    def tiles(self) -> dict[tuple[int, int], np.ndarray]:
        """The allocated tiles by their (i, j) (views into `pool`)."""
        return {key: self.pool[slot] for key, slot in self.slots.items()}

    def _slot(self, key: tuple[int, int]) -> int:
        slot = self.slots.get(key)
        if slot is None:
            slot = self.slots[key] = len(self.slots)
            if slot == len(self.pool):
                self.pool = np.concatenate([self.pool, np.zeros_like(self.pool)])
        return slot

    def _tile(self, key: tuple[int, int]) -> np.ndarray:
        slot = self._slot(key)  # first: a new slot may grow (replace) the pool
        return self.pool[slot]

    def gather(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Heights at integer nodes (i, j). Shape: like i."""
        ti, tj = i // TILE, j // TILE
        if i.size and ti.min() == ti.max() and tj.min() == tj.max():  # one tile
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

    def wheels(
        self, kinematics: np.ndarray, radius: float, width: float, bodies: np.ndarray, xfrc: np.ndarray,
        force_sum: np.ndarray, normal_sum: np.ndarray, sinkage_max: np.ndarray,
    ) -> None:  # fmt: skip
        """`wheel` for every wheel in one compiled call: forces into ``xfrc_applied``, the sample's sums.

        Args:
            kinematics: Centres, spin axes, linear and angular velocities of the wheels, world.
                Shape: (4, n_wheels, 3).
            radius, width: The tyre's (m).
            bodies: Each wheel's body id (its row of `xfrc`).
            xfrc: MuJoCo's ``xfrc_applied``; the wheels' rows are set.
            force_sum, normal_sum, sinkage_max: The sample's force and normal-force sums (grown) and
                deepest sinkage (raised), per wheel.
        """
        boxes, key = _boxes(kinematics[0], kinematics[1], radius, width, self.params.grid)
        if (tiles := key.tobytes()) != self._key:  # a wheel crossed into other tiles (or the first call)
            self._key, self._slots = tiles, self._tile_slots(key)
        _wheels(self.pool, self._slots, boxes, kinematics, radius, width, self.constants, bodies, xfrc, force_sum,
                normal_sum, sinkage_max)  # fmt: skip

    def _tile_slots(self, key: np.ndarray) -> np.ndarray:
        """The pool slot of each wheel's tiles (allocating new ones); -1 where a wheel has none."""
        slots = np.full(key.shape, -1, dtype=np.int64)
        for k in range(key.shape[0]):
            t0, t1 = key[k, 0], key[k, 1]  # t1 < t0 where a wheel has no contact: no tiles
            for a in range(int(t1[0] - t0[0]) + 1):
                for b in range(int(t1[1] - t0[1]) + 1):
                    slots[k, a, b] = self._slot((int(t0[0] + a), int(t0[1] + b)))
        return slots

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
        if not self.compiled:
            r = reference(self, center, spin_axis, velocity, omega, radius, width)
            return WheelContact(r["force"], r["torque"], float(r["normal"]), float(r["sinkage"]))
        bottom = center[2] - radius
        if bottom > 0.005:  # above the undisturbed level: no contact possible
            return WheelContact(np.zeros(3), np.zeros(3), 0.0, 0.0)
        forward, left, box, half_len = _geometry(center, spin_axis, bottom, radius, width, h)
        i0, i1 = box[0], box[1]
        # The footprint's box of nodes: a view into one tile (most steps), else a copy written back.
        (ti0, tj0), (ti1, tj1) = i0 // TILE, i1 // TILE
        one_tile = ti0 == ti1 and tj0 == tj1
        if one_tile:
            a, b = i0 % TILE, i1 % TILE
            patch = self._tile((int(ti0), int(tj0)))[a[0] : b[0] + 1, a[1] : b[1] + 1]
        else:
            gi = np.repeat(np.arange(i0[0], i1[0] + 1), i1[1] - i0[1] + 1)
            gj = np.tile(np.arange(i0[1], i1[1] + 1), i1[0] - i0[0] + 1)
            patch = self.gather(gi, gj).reshape(i1[0] - i0[0] + 1, i1[1] - i0[1] + 1)
        out = np.zeros(8)
        _footprint(patch, int(i0[0]), int(i0[1]), h, center, forward, left, spin_axis, velocity, omega,
                   radius, width, half_len, p.elastic_k, p.k_c / width + p.k_phi, p.n, p.damping, p.cohesion,
                   np.tan(np.deg2rad(p.friction_angle_deg)), p.janosi_k, out)  # fmt: skip
        if not one_tile:
            self.scatter(gi, gj, patch.ravel())
        return WheelContact(force=out[0:3].copy(), torque=out[3:6].copy(), normal_force=float(out[6]),
                            sinkage=float(out[7]))  # fmt: skip


@numba.njit(cache=True)
def _geometry(
    center: np.ndarray, spin_axis: np.ndarray, bottom: float, radius: float, width: float, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The wheel's ground-plane forward and left axes (z = 0), the grid box of its footprint
    ([[i0, j0], [i1, j1]]) and the footprint's half length (the chord at 2 cm below the bottom)."""
    # forward = spin × up, left = up × forward.
    norm = np.sqrt(spin_axis[1] * spin_axis[1] + spin_axis[0] * spin_axis[0])
    forward = np.array([spin_axis[1] / norm, -spin_axis[0] / norm, 0.0])
    left = np.array([-forward[1], forward[0], 0.0])
    half_len = min(0.9 * radius, np.sqrt(max(2 * radius * (0.02 - bottom), 1e-6)))
    box = np.empty((2, 2), dtype=np.int64)
    for k in range(2):
        extent = abs(forward[k]) * half_len + abs(left[k]) * (width / 2)
        box[0, k] = int(np.floor((center[k] - extent) / h))
        box[1, k] = int(np.ceil((center[k] + extent) / h))
    return forward, left, box, half_len


@numba.njit(cache=True)
def _footprint(
    patch: np.ndarray, i0: int, j0: int, h: float, center: np.ndarray, forward: np.ndarray, left: np.ndarray,
    spin_axis: np.ndarray, velocity: np.ndarray, omega: np.ndarray, radius: float, width: float,
    half_len: float, elastic_k: float, yield_k: float, n: float, damping: float, cohesion: float,
    tan_phi: float, janosi_k: float, out: np.ndarray,
) -> None:  # fmt: skip
    """The soil's pressure and shear on the nodes of `patch` (node (i0 + a, j0 + b) at [a, b]) under the
    tyre, summed into out = (force xyz, torque xyz about the centre, normal force, sinkage); the
    plastic heights of yielding nodes are lowered in place."""
    half_width = width / 2
    ni, nj = patch.shape
    count = 0
    dxs = np.empty(ni * nj)
    dzs = np.empty(ni * nj)
    sigmas = np.empty(ni * nj)
    for a in range(ni):
        for b in range(nj):
            rx = (i0 + a) * h - center[0]
            ry = (j0 + b) * h - center[1]
            dx = rx * forward[0] + ry * forward[1]
            dy = rx * left[0] + ry * left[1]
            if not (abs(dx) < half_len and abs(dy) < half_width):
                continue
            dz = np.sqrt(radius * radius - dx * dx)
            z_wheel = center[2] - dz
            z_plastic = patch[a, b]
            if not z_wheel < z_plastic:
                continue
            sinkage = max(-z_wheel, 0.0)
            sigma = elastic_k * (z_plastic - z_wheel)
            yield_stress = yield_k * sinkage**n
            if sigma > yield_stress:
                sigma = yield_stress
                patch[a, b] = z_wheel + sigma / elastic_k
            # Tyre-surface point (dx·forward − dz·up) relative to the centre; damping on its speed into
            # the soil along the rim's outward normal (the spin moves the point along the rim only).
            ox, oy = dx * forward[0], dx * forward[1]
            v_in = (velocity[0] * ox + velocity[1] * oy - velocity[2] * dz) / radius
            sigma = max(sigma + damping * max(v_in, 0.0), 0.0)
            dxs[count], dzs[count], sigmas[count] = dx, dz, sigma
            out[7] = max(out[7], sinkage)
            count += 1
    if count == 0:
        return
    # Shear from the slip velocity of the contact (tangential to the ground).
    sx = velocity[0] + omega[1] * (-radius)
    sy = velocity[1] - omega[0] * (-radius)
    slip_speed = np.sqrt(sx * sx + sy * sy)
    travel = velocity[0] * forward[0] + velocity[1] * forward[1] + velocity[2] * forward[2]
    spin = omega[0] * spin_axis[0] + omega[1] * spin_axis[1] + omega[2] * spin_axis[2]
    roll_speed = max(abs(travel), abs(spin) * radius, 0.5)
    direction = 1.0 if travel >= 0 else -1.0
    edge = dxs[0]
    for k in range(count):
        edge = max(edge, dxs[k]) if direction > 0 else min(edge, dxs[k])
    ux, uy = (sx / slip_speed, sy / slip_speed) if slip_speed > 1e-9 else (0.0, 0.0)
    area = h * h
    for k in range(count):
        dx, dz, sigma = dxs[k], dzs[k], sigmas[k]
        ox, oy, oz = dx * forward[0], dx * forward[1], -dz
        j = slip_speed * (direction * edge - direction * dx) / roll_speed + 1e-9
        tau = (cohesion + sigma * tan_phi) * (1 - np.exp(-j / janosi_k))
        # The node's pressure acts on the rim element above its area h², h²/cos θ (cos θ = dz/R),
        # along the rim's inward normal −offset/R: its vertical part is σ·h², its horizontal part
        # the compaction resistance σ·h²·tan θ.
        fn = sigma * area / dz
        fx = -fn * ox - tau * area * ux
        fy = -fn * oy - tau * area * uy
        fz = -fn * oz
        out[0] += fx
        out[1] += fy
        out[2] += fz
        out[3] += oy * fz - oz * fy
        out[4] += oz * fx - ox * fz
        out[5] += ox * fy - oy * fx
        out[6] += fz


@numba.njit(cache=True)
def _boxes(centres, axes, radius, width, h):
    """Per wheel, the grid box of its footprint ([[i0, j0], [i1, j1]]; i0 > i1 where the wheel is above
    the undisturbed level, as `SoilGrid.wheel` skips it) and the first and last tile (i, j) that box
    touches ((0, 0) and (-1, -1) where it has none). Shapes: (n, 2, 2) each."""
    n = centres.shape[0]
    boxes = np.empty((n, 2, 2), dtype=np.int64)
    key = np.empty((n, 2, 2), dtype=np.int64)
    for k in range(n):
        bottom = centres[k, 2] - radius
        if bottom > 0.005:
            boxes[k, 0, 0], boxes[k, 1, 0] = 1, 0
        else:
            _, _, box, _ = _geometry(centres[k], axes[k], bottom, radius, width, h)
            boxes[k] = box
        if boxes[k, 0, 0] > boxes[k, 1, 0]:
            key[k, 0, :] = 0
            key[k, 1, :] = -1
        else:
            key[k] = boxes[k] // TILE
    return boxes, key


@numba.njit(cache=True)
def _wheels(
    pool, slots, boxes, kinematics, radius, width, c, bodies, xfrc, force_sum, normal_sum, sinkage_max
):
    """`SoilGrid.wheels`' compiled part: per wheel the footprint's heights gathered from the tiles
    `slots` names, `_footprint`, the heights written back and the forces applied."""
    h = c[0]
    for k in range(boxes.shape[0]):
        b = bodies[k]
        out = np.zeros(8)
        if boxes[k, 0, 0] <= boxes[k, 1, 0]:
            centre, axis, velocity, omega = (
                kinematics[0, k],
                kinematics[1, k],
                kinematics[2, k],
                kinematics[3, k],
            )
            forward, left, box, half_len = _geometry(centre, axis, centre[2] - radius, radius, width, h)
            i0, j0 = box[0, 0], box[0, 1]
            ni, nj = box[1, 0] - i0 + 1, box[1, 1] - j0 + 1
            ti0, tj0 = i0 // TILE, j0 // TILE
            patch = np.empty((ni, nj))
            for a in range(ni):
                for bb in range(nj):
                    i, j = i0 + a, j0 + bb
                    patch[a, bb] = pool[slots[k, i // TILE - ti0, j // TILE - tj0], i % TILE, j % TILE]
            _footprint(patch, i0, j0, h, centre, forward, left, axis, velocity, omega, radius, width, half_len,
                       c[1], c[2] / width + c[3], c[4], c[5], c[6], c[7], c[8], out)  # fmt: skip
            for a in range(ni):
                for bb in range(nj):
                    i, j = i0 + a, j0 + bb
                    pool[slots[k, i // TILE - ti0, j // TILE - tj0], i % TILE, j % TILE] = patch[a, bb]
        for i in range(3):
            xfrc[b, i] = out[i]
            xfrc[b, 3 + i] = out[3 + i]
            force_sum[k, i] += out[i]
        normal_sum[k] += out[6]
        sinkage_max[k] = max(sinkage_max[k], out[7])
