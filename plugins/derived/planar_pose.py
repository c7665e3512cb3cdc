"""The `planar_pose` derived output: a planar pose (x, y, yaw) integrated from body-frame velocities.

The integration is semi-implicit, as in the NRD checkpoint-selection rollout: per step the heading is
advanced first with the yaw rate of the predicted next state, ψ ← ψ + dt·ω̂z, and the position is then
advanced with the body-frame velocity rotated by the updated heading,
(x, y) ← (x, y) + dt·R(ψ)·(v̂x, v̂y), where R(ψ) = [[cos ψ, −sin ψ], [sin ψ, cos ψ]].

`PlanarPose` steps this one state at a time (for open-loop model rollouts); `integrate_planar_pose`
computes the same poses for whole trajectories at once with cumulative sums.
"""

from __future__ import annotations

import torch
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.derived import Derived

INPUTS = ("vx", "vy", "yaw_rate")
OUTPUTS = ("x", "y", "yaw")


@reg.derived.register("planar_pose", params=reg.NoParams)
class PlanarPose(Derived):
    """Planar pose (x, y, yaw) integrated semi-implicitly from body-frame vx, vy (m/s) and yaw rate (rad/s).

    Inputs, in order: ``vx``, ``vy`` (body-frame velocities, m/s) and ``yaw_rate`` (rad/s), taken from
    the predicted next state. Outputs, in order: ``x``, ``y`` (world frame, m) and ``yaw`` (rad, not
    wrapped, so it stays continuous over many turns). Takes no params.

    Args:
        params: `NoParams`.
        dt: Seconds between consecutive states.
    """

    def __init__(self, params: BaseModel, dt: float) -> None:
        super().__init__(params, dt)
        self._pose: torch.Tensor | None = None

    def inputs(self) -> tuple[str, ...]:
        return INPUTS

    def outputs(self) -> tuple[str, ...]:
        return OUTPUTS

    def reset(self, initial: torch.Tensor) -> None:
        """Start from the pose `initial` (x, y, yaw). Shape: (batch, 3).

        Raises:
            ValueError: `initial` is not of shape (batch, 3).
        """
        if initial.ndim != 2 or initial.shape[1] != len(OUTPUTS):
            raise ValueError(
                f"planar_pose: initial pose must have shape (batch, 3), got {tuple(initial.shape)}"
            )
        self._pose = initial.clone()

    def step(self, z: torch.Tensor) -> torch.Tensor:
        """Advance the pose by one state.

        Args:
            z: (vx, vy, yaw_rate) of the next state. Shape: (batch, 3).

        Returns:
            The pose (x, y, yaw) after this state, with `z`'s dtype and device (the pose kept since
            `reset` is cast to them). Shape: (batch, 3).

        Raises:
            RuntimeError: `reset` was not called first.
            ValueError: `z` does not have shape (batch, 3) with the batch of `reset`.
        """
        if self._pose is None:
            raise RuntimeError("planar_pose: call reset(initial) before step(z)")
        if z.ndim != 2 or z.shape[1] != len(INPUTS) or z.shape[0] != self._pose.shape[0]:
            raise ValueError(
                f"planar_pose: z must have shape ({self._pose.shape[0]}, 3), got {tuple(z.shape)}"
            )
        pose = self._pose.to(dtype=z.dtype, device=z.device)
        vx, vy, yaw_rate = z.unbind(dim=1)
        yaw = pose[:, 2] + self.dt * yaw_rate
        cos, sin = torch.cos(yaw), torch.sin(yaw)
        x = pose[:, 0] + self.dt * (cos * vx - sin * vy)
        y = pose[:, 1] + self.dt * (sin * vx + cos * vy)
        self._pose = torch.stack((x, y, yaw), dim=1)
        return self._pose


def integrate_planar_pose(
    vx: torch.Tensor,
    vy: torch.Tensor,
    yaw_rate: torch.Tensor,
    dt: float,
    x0: torch.Tensor | float = 0.0,
    y0: torch.Tensor | float = 0.0,
    yaw0: torch.Tensor | float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Integrate whole trajectories semi-implicitly; the same poses as stepping `PlanarPose`.

    The heading is a cumulative sum of dt·ω̂z from `yaw0`; the position is a cumulative sum of the
    body-frame velocities rotated by the heading after each step. Entry t is the pose after the state
    at t, i.e. what `PlanarPose.step` returns for it (equal up to floating-point summation order).

    Args:
        vx: Body-frame forward velocity in m/s. Shape: (batch, time).
        vy: Body-frame lateral velocity in m/s. Shape: (batch, time).
        yaw_rate: Yaw rate in rad/s. Shape: (batch, time).
        dt: Seconds between consecutive states.
        x0: Initial x in m. Shape: (batch,) or a scalar.
        y0: Initial y in m. Shape: (batch,) or a scalar.
        yaw0: Initial yaw in rad. Shape: (batch,) or a scalar.

    Returns:
        (x, y, yaw), each of shape (batch, time), in the dtype and on the device of `vx`.

    Raises:
        ValueError: `vx`, `vy` and `yaw_rate` differ in shape or have no time axis.
    """
    if not (vx.shape == vy.shape == yaw_rate.shape) or vx.ndim < 1:
        raise ValueError(
            "integrate_planar_pose: vx, vy and yaw_rate must share a (batch, time) shape, got "
            f"{tuple(vx.shape)}, {tuple(vy.shape)}, {tuple(yaw_rate.shape)}"
        )
    x_start, y_start, yaw_start = (
        torch.as_tensor(v, dtype=vx.dtype, device=vx.device).expand(vx.shape[:-1]).unsqueeze(-1)
        for v in (x0, y0, yaw0)
    )
    yaw = _cumsum_from(yaw_start, dt * yaw_rate.to(vx))
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    vy = vy.to(vx)
    x = _cumsum_from(x_start, dt * (cos * vx - sin * vy))
    y = _cumsum_from(y_start, dt * (sin * vx + cos * vy))
    return x, y, yaw


def _cumsum_from(start: torch.Tensor, increments: torch.Tensor) -> torch.Tensor:
    """start + running sums of `increments`, added in the order stepping adds them. Shape: (..., time)."""
    return torch.cumsum(torch.cat((start, increments), dim=-1), dim=-1)[..., 1:]
