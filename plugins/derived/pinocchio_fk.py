"""The `pinocchio_fk` derived output: points (and optionally orientations) of any fixed-base arm by
forward kinematics of the joint angles in the state, from a URDF or MJCF file the spec names.

Pinocchio reads the file once; `abstractor.contracts.kinematics.KinematicTree` evaluates the tree on
batches in torch (any dtype, any device). The plugin's inputs are the model's joints in Pinocchio's
order (minus those `fixed` holds at a value); the spec maps each to a state channel. With
`floating_base` the model's root moves: the inputs start with its world pose (``base.x`` … ``base.qz``),
which the spec maps to the outputs of an earlier derived entry, e.g. `se3_pose` integrating the base's
velocities (``base.x: pose.x`` and so on), and the points come out in the world frame. Each point is a
frame of the model (a URDF link or an MJCF body; sites too, but see the Pinocchio gotcha in
`abstractor.contracts.kinematics`) plus an offset in that frame. With one point its outputs are
``x, y, z`` (then ``qw, qx, qy, qz`` with `orientation`); with several, ``<point>.x`` and so on, in
the order the points are declared. Positions are in the model's root frame.

Example (the tracked vehicle's arm, `specs/arm.yaml`)::

    derived:
      ee:
        plugin: pinocchio_fk
        params:
          model: package://plugins.tracked/assets/tracked_arm.xml
          points: {tool: {frame: end_effector, offset: [0.18, 0.0, 0.0]}}
        inputs: {shoulder_yaw: shoulder_yaw, shoulder_pitch: shoulder_pitch, ...}
"""

from __future__ import annotations

import functools

import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator

from abstractor import registry as reg
from abstractor.contracts.derived import Derived
from abstractor.contracts.kinematics import (
    KinematicTree,
    load_model,
    model_digest,
    point_positions,
    resolve_model_path,
    rotation_to_quaternion,
)
from abstractor.errors import UsageError
from plugins.derived.se3_pose import quat_multiply, quat_rotate

BASE_INPUTS = ("base.x", "base.y", "base.z", "base.qw", "base.qx", "base.qy", "base.qz")
"""The base pose inputs of a `floating_base` model, before its joints."""


class PointParams(BaseModel):
    """One point of the model."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    frame: str = Field(description="The frame it is fixed to: a URDF link or an MJCF body (or site).")
    offset: tuple[float, float, float] = Field(
        default=(0.0, 0.0, 0.0), description="Its position in that frame (m)."
    )


class PinocchioFkParams(BaseModel):
    """Params of `pinocchio_fk`."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    model: str = Field(
        description=(
            "The URDF (.urdf) or MJCF (.xml) file: package://<python package>/<path>, "
            "python://<module>:<function> (a function returning the model's XML text, e.g. a backend's "
            "generated MJCF), or a path relative to the working directory. Its first body should sit in a "
            "root body at the origin (Pinocchio 4.1 ignores a top-level body's pos)."
        )
    )
    points: dict[str, PointParams] = Field(
        min_length=1, description="The points output, by name, in order: each a frame and an offset in it."
    )
    orientation: bool = Field(
        default=False, description="Also output each point's frame orientation (qw, qx, qy, qz)."
    )
    fixed: dict[str, float] = Field(
        default_factory=dict, description="Joints held at a value (rad or m) instead of read from the state."
    )
    floating_base: bool = Field(
        default=False,
        description="The model's root is a moving base whose world pose comes first among the inputs "
        "(``base.x, base.y, base.z, base.qw, base.qx, base.qy, base.qz``: position, then the world-from-base "
        "quaternion, scalar first, e.g. an `se3_pose` entry's outputs); the points are then in the world frame.",
    )

    @field_validator("model")
    @classmethod
    def _exists(cls, value: str) -> str:
        resolve_model_path(value)
        return value


@functools.cache
def _tree(path: str, digest: str, frames: tuple[str, ...]) -> KinematicTree:
    del digest  # part of the cache key only: an edited file is read again
    return KinematicTree(load_model(path), frames)


@reg.derived.register("pinocchio_fk", params=PinocchioFkParams)
class PinocchioFk(Derived):
    """Positions (and optionally orientations) of declared points of a URDF or MJCF arm, by Pinocchio FK.

    Stateless: each step maps the configuration it is given; `reset` only checks its argument and `dt`
    is unused.

    Args:
        params: `PinocchioFkParams`.
        dt: Seconds between consecutive states (unused).
    """

    def __init__(self, params: BaseModel, dt: float) -> None:
        super().__init__(params, dt)
        assert isinstance(params, PinocchioFkParams)
        path = resolve_model_path(params.model)
        frames = tuple(point.frame for point in params.points.values())
        self.tree = _tree(str(path.resolve()), model_digest(path), frames)
        joints = self.tree.constants.joints
        unknown = sorted(set(params.fixed) - set(joints))
        if unknown:
            raise UsageError(
                f"pinocchio_fk: fixed joints {unknown} are not joints of {params.model} ({', '.join(joints)})"
            )
        self._joints = tuple(name for name in joints if name not in params.fixed)
        self._inputs = (*(BASE_INPUTS if params.floating_base else ()), *self._joints)
        self._fixed = [(joints.index(name), value) for name, value in params.fixed.items()]
        self._offsets = torch.tensor([point.offset for point in params.points.values()], dtype=torch.float64)
        components = ("x", "y", "z", *(("qw", "qx", "qy", "qz") if params.orientation else ()))
        names = list(params.points)
        self._outputs = (
            components if len(names) == 1 else tuple(f"{point}.{c}" for point in names for c in components)
        )

    def inputs(self) -> tuple[str, ...]:
        return self._inputs

    def outputs(self) -> tuple[str, ...]:
        return self._outputs

    def reset(self, initial: torch.Tensor) -> None:
        """Accept the initial outputs (ignored: the map is stateless). Shape: (batch, n_outputs).

        Raises:
            ValueError: `initial` is not of shape (batch, n_outputs).
        """
        if initial.ndim != 2 or initial.shape[1] != len(self._outputs):
            raise ValueError(
                f"pinocchio_fk: initial must have shape (batch, {len(self._outputs)}), got {tuple(initial.shape)}"
            )

    def configuration(self, z: torch.Tensor) -> torch.Tensor:
        """The full joint vector in the model's order, the fixed joints filled in. z: the joint inputs (no base pose), (batch, n)."""
        if not self._fixed:
            return z
        q = torch.zeros(z.shape[0], len(self.tree.constants.joints), dtype=z.dtype, device=z.device)
        free = [k for k, name in enumerate(self.tree.constants.joints) if name in self._joints]
        q[:, free] = z
        for column, value in self._fixed:
            q[:, column] = value
        return q

    def step(self, z: torch.Tensor) -> torch.Tensor:
        """The points of the configuration `z`.

        Args:
            z: The inputs in the order of `inputs()`: with `floating_base` the base pose (m, quaternion),
                then the joint values (rad or m). Shape: (batch, n_inputs).

        Returns:
            The outputs, in `z`'s dtype and on its device. Shape: (batch, n_outputs).
        """
        if z.ndim != 2 or z.shape[1] != len(self._inputs):
            raise ValueError(
                f"pinocchio_fk: z must have shape (batch, {len(self._inputs)}), got {tuple(z.shape)}"
            )
        params = self.params
        assert isinstance(params, PinocchioFkParams)
        base = len(BASE_INPUTS) if params.floating_base else 0
        poses = self.tree(self.configuration(z[:, base:]))
        positions = point_positions(poses, self._offsets)  # (batch, P, 3), in the model's root frame
        quaternions = rotation_to_quaternion(poses.rotation) if params.orientation else None
        if params.floating_base:  # world = base pose ∘ root-frame pose
            where, attitude = z[:, None, :3], z[:, None, 3:7]
            attitude = attitude / torch.linalg.vector_norm(attitude, dim=-1, keepdim=True).clamp_min(1e-12)
            positions = where + quat_rotate(attitude.expand(-1, positions.shape[1], -1), positions)
            if quaternions is not None:
                quaternions = quat_multiply(attitude.expand_as(quaternions), quaternions)
        if quaternions is not None:
            positions = torch.cat([positions, quaternions], dim=-1)
        return positions.reshape(z.shape[0], -1)
