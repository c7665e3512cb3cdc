"""The `se3_pose` derived output: a 6-DoF pose integrated from body-frame linear and angular velocities.

For floating bases (legged robots, aerial vehicles, boats) whose reduced state holds the body's own
velocities v (m/s) and ω (rad/s), both expressed in the body frame. Per step, from the pose (p, q)
and the velocities of the previous state (v₀, ω₀) and of the next one (v₁, ω₁):

- attitude: q ← q ⊗ exp(dt·ω̄/2) with ω̄ = (ω₀ + ω₁)/2, the exact rotation of a constant body rate
  over the step (then renormalized);
- position: p ← p + dt·(R(q₀)·v₀ + R(q₁)·v₁)/2, the trapezoid of the world-frame velocities.

Right after `reset` the previous velocities are unknown and the first step uses the next state's
alone (ω̄ = ω₁; p ← p + dt·R(q₁)·v₁), as `planar_pose` does on every step. A reset that gives a row
the pose it already has (the envs a partial reset leaves alone) keeps that row's previous velocities.

Both are second order in dt: sampled at 100 Hz, a body tumbling at up to 5 rad/s under random
wrenches stays within 0.05 % of the distance travelled and 0.05° of MuJoCo's pose over 10 s (at
10-18 rad/s, 0.1-0.8 % and 0.1-1.5°; `tests/plugins/test_se3_pose.py`).

Quaternions are scalar first, (qw, qx, qy, qz), world from body, as MuJoCo writes `xquat`; the
integrated one is kept in the hemisphere of the previous one, so each output is continuous in time.
"""

from __future__ import annotations

import torch
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.derived import Derived

INPUTS = ("vx", "vy", "vz", "wx", "wy", "wz")
OUTPUTS = ("x", "y", "z", "qw", "qx", "qy", "qz")


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a ⊗ b of scalar-first quaternions. Shapes: (..., 4) each."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )


def quat_exp(rotation: torch.Tensor) -> torch.Tensor:
    """The unit quaternion of a rotation vector θ·n (rad): (cos θ/2, sin θ/2·n). Shape: (..., 3) → (..., 4)."""
    angle = torch.linalg.vector_norm(rotation, dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(θ/2)/θ, with its limit 1/2 − θ²/48 near zero (no division by a vanishing angle).
    small = angle < 1e-6
    ratio = torch.where(small, 0.5 - angle**2 / 48.0, torch.sin(half) / torch.where(small, 1.0, angle))
    return torch.cat((torch.cos(half), ratio * rotation), dim=-1)


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """R(q)·v for scalar-first unit quaternions. Shapes: (..., 4), (..., 3) → (..., 3)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * torch.linalg.cross(u, v)
    return v + w * t + torch.linalg.cross(u, t)


@reg.derived.register("se3_pose", params=reg.NoParams)
class SE3Pose(Derived):
    """Position (x, y, z) and attitude quaternion (qw, qx, qy, qz) integrated from body-frame velocities.

    Inputs, in order: ``vx``, ``vy``, ``vz`` (body-frame linear velocity, m/s) and ``wx``, ``wy``,
    ``wz`` (body-frame angular velocity, rad/s) of the next state. Outputs, in order: ``x``, ``y``,
    ``z`` (world frame, m), ``qw``, ``qx``, ``qy``, ``qz`` (world from body, scalar first). Takes no params.

    Args:
        params: `NoParams`.
        dt: Seconds between consecutive states.
    """

    def __init__(self, params: BaseModel, dt: float) -> None:
        super().__init__(params, dt)
        self._pose: torch.Tensor | None = None
        self._previous: torch.Tensor | None = None  # the inputs of the last step
        self._known: torch.Tensor | None = None  # rows whose previous inputs count (not just reset)

    def inputs(self) -> tuple[str, ...]:
        return INPUTS

    def outputs(self) -> tuple[str, ...]:
        return OUTPUTS

    def reset(self, initial: torch.Tensor) -> None:
        """Start from the pose `initial` (x, y, z, qw, qx, qy, qz); the quaternion is normalized, and an
        all-zero one (the zeros envs are built with) is the identity attitude. Shape: (batch, 7).

        Raises:
            ValueError: `initial` is not of shape (batch, 7).
        """
        if initial.ndim != 2 or initial.shape[1] != len(OUTPUTS):
            raise ValueError(f"se3_pose: initial pose must have shape (batch, 7), got {tuple(initial.shape)}")
        quat = initial[:, 3:]
        norm = torch.linalg.vector_norm(quat, dim=1, keepdim=True)
        identity = torch.zeros_like(quat)
        identity[:, 0] = 1.0
        quat = torch.where(norm > 0, quat / torch.where(norm > 0, norm, 1.0), identity)
        pose = torch.cat((initial[:, :3], quat), dim=1)
        if self._pose is not None and self._known is not None and self._pose.shape == pose.shape:
            kept = (initial == self._pose.to(initial)).all(dim=1).to(self._known.device)
            self._known = self._known & kept
        else:
            self._known = None
        self._pose = pose

    def step(self, z: torch.Tensor) -> torch.Tensor:
        """Advance the pose by one state.

        Args:
            z: (vx, vy, vz, wx, wy, wz) of the next state, body frame. Shape: (batch, 6).

        Returns:
            The pose after this state, with `z`'s dtype and device. Shape: (batch, 7).

        Raises:
            RuntimeError: `reset` was not called first.
            ValueError: `z` does not have shape (batch, 6) with the batch of `reset`.
        """
        if self._pose is None:
            raise RuntimeError("se3_pose: call reset(initial) before step(z)")
        if z.ndim != 2 or z.shape[1] != len(INPUTS) or z.shape[0] != self._pose.shape[0]:
            raise ValueError(f"se3_pose: z must have shape ({self._pose.shape[0]}, 6), got {tuple(z.shape)}")
        pose = self._pose.to(dtype=z.dtype, device=z.device)
        position, q0 = pose[:, :3], pose[:, 3:]
        v1, w1 = z[:, :3], z[:, 3:]
        if self._previous is None or self._known is None:
            previous, known = z, torch.zeros(len(z), 1, dtype=torch.bool, device=z.device)
        else:
            previous = self._previous.to(dtype=z.dtype, device=z.device)
            known = self._known.to(z.device)[:, None]
        rate = torch.where(known, 0.5 * (previous[:, 3:] + w1), w1)
        q1 = quat_multiply(q0, quat_exp(self.dt * rate))
        q1 = q1 / torch.linalg.vector_norm(q1, dim=1, keepdim=True)
        q1 = torch.where((q1 * q0).sum(dim=1, keepdim=True) < 0, -q1, q1)  # continuous in time
        velocity = quat_rotate(q1, v1)
        velocity = torch.where(known, 0.5 * (velocity + quat_rotate(q0, previous[:, :3])), velocity)
        self._pose = torch.cat((position + self.dt * velocity, q1), dim=1)
        self._previous = z.clone()
        self._known = torch.ones(len(z), dtype=torch.bool, device=z.device)
        return self._pose
