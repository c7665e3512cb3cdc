"""TMeasy tyres on rigid ground (flat or a height field): contact geometry, forces, and their
application to the MuJoCo wheel bodies.

MuJoCo does not collide the tyres with the ground (their contact bits are off, as on soil): this
module finds the contact and `plugins.vehicle.tmeasy` gives the forces, so none is counted twice.

Contact geometry (Rill's, for a thin disc): with the wheel centre C, its spin axis a (unit) and the
ground normal n under C, the heading is e_x = (a × n)/|a × n|, the disc's downward radius direction
e_z = e_x × a, and the undeformed disc's lowest point P0 = C − r0·e_z. The ground is probed below P0
(height z_g, normal n'); the tyre deflection is δ = (z_g − P0_z)·n'_z ≥ 0 and the contact point
P = P0 + (z_g − P0_z)·ẑ lies on the ground. The track-plane axes are e_x and e_y = n' × e_x.

Velocities: the contact point's transport velocity (the wheel's motion without its own spin Ω about
a) is v_P = v_C + (ω − Ω a) × (P − C); vx = v_P·e_x and vy = v_P·e_y feed the slips, Ω the rolling
speed, δ̇ = −v_P·n' the damping. The force F = Fx e_x + Fy e_y + Fz n' acts at P; the rolling
resistance torque My acts about a. Both go into ``xfrc_applied`` of the wheel body (which acts at
the body's centre of mass, here C).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from plugins.vehicle.tmeasy import CZ, DZ, R0, TMeasyParams, dynamic_radius, forces, vertical_force


class HeightField:
    """Rigid ground: bilinear interpolation of a regular height grid centred at the origin (rows
    along y); `flat_ground()` is the plane z = 0.

    Args:
        heights: Heights (m). Shape: (n, n).
        size: Side length of the square grid (m).
    """

    def __init__(self, heights: np.ndarray, size: float) -> None:
        self.heights = np.asarray(heights, dtype=np.float64)
        self.n = self.heights.shape[0]
        self.size = size
        self.step = size / (self.n - 1)

    def probe(self, x: float, y: float) -> tuple[float, np.ndarray]:
        u = (x + self.size / 2) / self.step
        v = (y + self.size / 2) / self.step
        j = min(max(math.floor(u), 0), self.n - 2)
        i = min(max(math.floor(v), 0), self.n - 2)
        fu, fv = u - j, v - i
        h = self.heights
        h00, h01, h10, h11 = h[i, j], h[i, j + 1], h[i + 1, j], h[i + 1, j + 1]
        z = (1 - fv) * ((1 - fu) * h00 + fu * h01) + fv * ((1 - fu) * h10 + fu * h11)
        dzdx = ((1 - fv) * (h01 - h00) + fv * (h11 - h10)) / self.step
        dzdy = ((1 - fu) * (h10 - h00) + fu * (h11 - h01)) / self.step
        normal = np.array([-dzdx, -dzdy, 1.0])
        return float(z), normal / np.linalg.norm(normal)


def flat_ground() -> HeightField:
    """The flat plane z = 0, as a 2 x 2 grid far larger than any episode's range."""
    return HeightField(np.zeros((2, 2)), 1e7)


class TyreContact:
    """The four tyres' TMeasy forces on rigid ground, with their relaxation state.

    Args:
        ground: What the tyres roll on.
        params: The tyre (the same for the four wheels).
        dt: The physics step; the tread deflections relax over it.
    """

    compiled = True
    """False: `step` runs `step_reference` (plain numpy; the tests' reference)."""

    def __init__(self, ground: HeightField, params: TMeasyParams, dt: float) -> None:
        self.ground, self.dt = ground, dt
        self.table = params.table(4)
        self.r0 = float(self.table[0, R0])
        self.reset()

    def reset(self) -> None:
        """Tread deflections at zero (a tyre at rest carries no tangential force)."""
        self.xe = np.zeros(4)
        self.ye = np.zeros(4)
        self.slip = np.zeros((4, 2))
        self.deflection = np.zeros(4)

    def geometry(
        self, centre: np.ndarray, axis: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """(contact point P, e_x, e_y, ground normal n', deflection δ) of one wheel."""
        _, n = self.ground.probe(float(centre[0]), float(centre[1]))
        ex = np.cross(axis, n)
        ex /= np.linalg.norm(ex)
        ez = np.cross(ex, axis)
        low = centre - self.r0 * ez
        z, normal = self.ground.probe(float(low[0]), float(low[1]))
        deflection = max(0.0, (z - low[2]) * normal[2])
        point = low.copy()
        point[2] = z
        return point, ex, np.cross(normal, ex), normal, deflection

    def step(
        self,
        centres: np.ndarray,
        axes: np.ndarray,
        linvel: np.ndarray,
        angvel: np.ndarray,
        spin: np.ndarray,
        mu_scale: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Forces of the four tyres for this physics step; arguments and results as `step_reference`."""
        if not self.compiled:
            return self.step_reference(centres, axes, linvel, angvel, spin, mu_scale)
        g = self.ground
        force, torque, fz, points, self.deflection, self.slip, self.xe, self.ye = _step(
            centres, axes, linvel, angvel, spin, mu_scale, self.table, self.xe, self.ye, self.dt,
            g.heights, g.size, g.step,
        )  # fmt: skip
        return force, torque, fz, points

    def step_reference(
        self,
        centres: np.ndarray,
        axes: np.ndarray,
        linvel: np.ndarray,
        angvel: np.ndarray,
        spin: np.ndarray,
        mu_scale: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Forces of the four tyres for this physics step (the relaxation state advances).

        Args:
            centres, axes, linvel, angvel: World position, spin axis, linear and angular velocity of
                each wheel centre. Shape: (4, 3).
            spin: Each wheel's spin rate Ω about its axis (rad/s). Shape: (4,).
            mu_scale: Friction relative to the tyre's μ0 per wheel. Shape: (4,).

        Returns:
            (force (4, 3) at the wheel centre, torque (4, 3) about it, normal force (4,), contact
            point (4, 3)), world frame.
        """
        fz, vx, vy = np.zeros(4), np.zeros(4), np.zeros(4)
        frames = []
        for k in range(4):
            point, ex, ey, normal, deflection = self.geometry(centres[k], axes[k])
            v = linvel[k] + np.cross(angvel[k] - spin[k] * axes[k], point - centres[k])
            vx[k], vy[k] = v @ ex, v @ ey
            rate = np.array([-(v @ normal)])
            fz[k] = vertical_force(self.table[k : k + 1], np.array([deflection]), rate)[0]
            self.deflection[k] = deflection
            frames.append((point, ex, ey, normal))
        rd = dynamic_radius(self.table, self.deflection)
        fx, fy, my, sx, sy, self.xe, self.ye = forces(
            self.table, fz, vx, vy, spin, rd, mu_scale, self.xe, self.ye, self.dt
        )
        self.slip = np.stack([sx, sy], axis=1)
        force, torque, points = np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 3))
        for k, (point, ex, ey, normal) in enumerate(frames):
            force[k] = fx[k] * ex + fy[k] * ey + fz[k] * normal
            torque[k] = np.cross(point - centres[k], force[k]) + my[k] * axes[k]
            points[k] = point
        return force, torque, fz, points


@numba.njit(cache=True)
def _probe(
    heights: np.ndarray, size: float, step: float, x: float, y: float
) -> tuple[float, float, float, float]:
    n = heights.shape[0]
    u = (x + size / 2) / step
    v = (y + size / 2) / step
    j = min(max(math.floor(u), 0), n - 2)
    i = min(max(math.floor(v), 0), n - 2)
    fu, fv = u - j, v - i
    h00, h01, h10, h11 = heights[i, j], heights[i, j + 1], heights[i + 1, j], heights[i + 1, j + 1]
    z = (1 - fv) * ((1 - fu) * h00 + fu * h01) + fv * ((1 - fu) * h10 + fu * h11)
    nx = -((1 - fv) * (h01 - h00) + fv * (h11 - h10)) / step
    ny = -((1 - fu) * (h10 - h00) + fu * (h11 - h01)) / step
    norm = math.sqrt(nx * nx + ny * ny + 1.0)
    return z, nx / norm, ny / norm, 1.0 / norm


@numba.njit(cache=True)
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@numba.njit(cache=True)
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@numba.njit(cache=True)
def _step(centres, axes, linvel, angvel, spin, mu, table, xe, ye, dt, heights, size, step):
    """`TyreContact.step_reference` for four wheels, compiled."""
    fz, vx, vy, deflection = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4)
    frames = np.zeros((4, 4, 3))  # point, e_x, e_y, normal
    for k in range(4):
        c, a = centres[k], axes[k]
        _, n0, n1, n2 = _probe(heights, size, step, c[0], c[1])
        ex = _cross(a, np.array([n0, n1, n2]))
        ex /= math.sqrt(_dot(ex, ex))
        low = c - table[k, R0] * _cross(ex, a)
        z, m0, m1, m2 = _probe(heights, size, step, low[0], low[1])
        normal = np.array([m0, m1, m2])
        d = max(0.0, (z - low[2]) * m2)
        point = low.copy()
        point[2] = z
        v = linvel[k] + _cross(angvel[k] - spin[k] * a, point - c)
        ey = _cross(normal, ex)
        vx[k], vy[k] = _dot(v, ex), _dot(v, ey)
        if d > 0.0:
            fz[k] = max(0.0, table[k, CZ] * d - table[k, DZ] * _dot(v, normal))
        deflection[k] = d
        frames[k, 0], frames[k, 1], frames[k, 2], frames[k, 3] = point, ex, ey, normal
    rd = table[:, R0] - deflection / 3.0
    fx, fy, my, sx, sy, xo, yo = forces(table, fz, vx, vy, spin, rd, mu, xe, ye, dt)
    force, torque = np.zeros((4, 3)), np.zeros((4, 3))
    for k in range(4):
        force[k] = fx[k] * frames[k, 1] + fy[k] * frames[k, 2] + fz[k] * frames[k, 3]
        torque[k] = _cross(frames[k, 0] - centres[k], force[k]) + my[k] * axes[k]
    slip = np.stack((sx, sy), axis=1)
    return force, torque, fz, frames[:, 0].copy(), deflection, slip, xo, yo
