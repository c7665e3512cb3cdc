"""Derived output `reacher_fk`: the reacher's fingertip (x, y) by forward kinematics, from Pinocchio.

Pinocchio reads `abstractor_reacher.model.reacher_xml()` (the `base` wrapper makes its MJCF loader
place the arm at z = 0.01 m as MuJoCo does). From its model this module takes, for each revolute
joint, its placement (R_j, p_j) in the parent joint's frame and its unit axis a_j, and the placement
(R_tip, p_tip) of the fingertip BODY frame in the last joint's frame. `ChainKinematics` evaluates the
serial chain on batches in torch (any dtype and device):

    T_j = T_{j−1} · (R_j, p_j) · (Rot(a_j, q_j), 0),   tip = T_n · p_tip,
    Rot(a, θ) = I + sin θ [a]× + (1 − cos θ) [a]×²   (Rodrigues).

The built-in `arm_fk` cannot be pointed at this model: its only param is `arm: "tracked_arm"` and its
joints, links and Pinocchio model are fixed to `plugins.tracked.arm` (and its `ArmKinematics` to 4
joints), so the example brings its own.
"""

from __future__ import annotations

import functools
import os
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.derived import Derived
from abstractor_reacher.model import JOINTS, TIP_BODY, reacher_xml

OUTPUTS = ("x", "y")


@dataclass(frozen=True)
class Chain:
    """The constants of a serial chain of revolute joints ending at the fingertip, from Pinocchio.

    Attributes:
        rotation: Each joint's placement rotation in its parent joint's frame. Shape: (n, 3, 3).
        translation: Each joint's placement translation (m). Shape: (n, 3).
        axis: Each joint's unit axis in its own frame. Shape: (n, 3).
        tip: The fingertip's origin in the last joint's frame (m). Shape: (3,).
    """

    rotation: np.ndarray
    translation: np.ndarray
    axis: np.ndarray
    tip: np.ndarray


@functools.cache
def pinocchio_model() -> Any:
    """Pinocchio's model of the reacher (built once; joints in `JOINTS` order)."""
    pin = reg.import_module("pinocchio", "pin")
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "reacher.xml")
        with open(path, "w", encoding="utf-8") as handle:
            handle.write(reacher_xml())
        model = pin.buildModelFromMJCF(path)
    names = tuple(model.names[i] for i in range(1, model.njoints))
    if names != JOINTS or model.nq != len(JOINTS):
        raise RuntimeError(f"reacher_fk: Pinocchio read joints {names} (nq = {model.nq}), expected {JOINTS}")
    return model


def tip_frame_id(model: Any) -> int:
    """Index of the fingertip's BODY frame in Pinocchio's model."""
    pin = reg.import_module("pinocchio", "pin")
    for k, frame in enumerate(model.frames):
        if frame.name == TIP_BODY and frame.type == pin.FrameType.BODY:
            return k
    raise RuntimeError(f"reacher_fk: Pinocchio's model has no BODY frame '{TIP_BODY}'")


@functools.cache
def reacher_chain() -> Chain:
    """The chain constants of the reacher, read from Pinocchio's model.

    Raises:
        RuntimeError: a joint is not revolute, the joints are not a chain, or the fingertip is not
            on the last joint.
    """
    pin = reg.import_module("pinocchio", "pin")
    model = pinocchio_model()
    data = model.createData()
    pin.forwardKinematics(model, data, np.zeros(model.nq))
    n = len(JOINTS)
    rotation, translation, axis = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
    for j in range(n):
        if model.parents[j + 1] != j:
            raise RuntimeError(f"reacher_fk: joint '{JOINTS[j]}' does not follow the previous one")
        motion = np.asarray(data.joints[j + 1].S).reshape(6)  # (linear, angular) of a 1-DOF joint
        if model.joints[j + 1].nq != 1 or np.linalg.norm(motion[:3]) > 1e-12:
            raise RuntimeError(f"reacher_fk: joint '{JOINTS[j]}' is not revolute")
        placement = model.jointPlacements[j + 1]
        rotation[j], translation[j] = placement.rotation, placement.translation
        axis[j] = motion[3:] / np.linalg.norm(motion[3:])
    frame = model.frames[tip_frame_id(model)]
    if frame.parentJoint != n:
        raise RuntimeError(f"reacher_fk: the fingertip is not moved by the last joint '{JOINTS[-1]}'")
    return Chain(rotation, translation, axis, np.asarray(frame.placement.translation, dtype=float))


def pinocchio_tip(q: np.ndarray) -> np.ndarray:
    """The fingertip (x, y, z) by Pinocchio itself, per configuration (a reference for tests).

    Args:
        q: Joint angles (rad). Shape: (batch, 2).

    Returns:
        Fingertip positions in the base frame (m). Shape: (batch, 3).
    """
    pin = reg.import_module("pinocchio", "pin")
    model = pinocchio_model()
    data = model.createData()
    frame = tip_frame_id(model)
    out = np.empty((len(q), 3))
    for i, row in enumerate(np.asarray(q, dtype=np.float64)):
        pin.forwardKinematics(model, data, row)
        pin.updateFramePlacements(model, data)
        out[i] = data.oMf[frame].translation
    return out


class ChainKinematics:
    """Batched torch forward kinematics of a `Chain` (Rodrigues rotations about its joint axes)."""

    def __init__(self, chain: Chain) -> None:
        self.chain = chain
        axis = torch.as_tensor(chain.axis, dtype=torch.float64)
        cross = torch.zeros(len(axis), 3, 3, dtype=torch.float64)
        cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
        cross = cross - cross.transpose(1, 2)
        self._constants = {
            "cross": cross,
            "cross2": cross @ cross,
            "rotation": torch.as_tensor(chain.rotation, dtype=torch.float64),
            "translation": torch.as_tensor(chain.translation, dtype=torch.float64),
            "tip": torch.as_tensor(chain.tip, dtype=torch.float64),
        }
        self._cast: dict[tuple[torch.dtype, torch.device], dict[str, torch.Tensor]] = {}

    def _on(self, dtype: torch.dtype, device: torch.device) -> dict[str, torch.Tensor]:
        key = (dtype, device)
        if key not in self._cast:
            self._cast[key] = {k: v.to(dtype=dtype, device=device) for k, v in self._constants.items()}
        return self._cast[key]

    def tip(self, q: torch.Tensor) -> torch.Tensor:
        """The fingertip (x, y, z) in the base frame (m). q: (batch, n) → (batch, 3), in q's dtype/device.

        Raises:
            ValueError: `q` is not of shape (batch, n joints).
        """
        n = len(self.chain.axis)
        if q.ndim != 2 or q.shape[1] != n:
            raise ValueError(f"reacher_fk: q must have shape (batch, {n}), got {tuple(q.shape)}")
        c = self._on(q.dtype, q.device)
        sin, cos = torch.sin(q)[:, :, None, None], torch.cos(q)[:, :, None, None]
        motion = torch.eye(3, dtype=q.dtype, device=q.device) + sin * c["cross"] + (1 - cos) * c["cross2"]
        rotation = torch.eye(3, dtype=q.dtype, device=q.device).expand(q.shape[0], 3, 3)
        position = torch.zeros(q.shape[0], 3, dtype=q.dtype, device=q.device)
        for j in range(n):
            position = position + rotation @ c["translation"][j]
            rotation = rotation @ c["rotation"][j] @ motion[:, j]
        return position + rotation @ c["tip"]


@functools.cache
def reacher_kinematics() -> ChainKinematics:
    """The shared `ChainKinematics` of the reacher."""
    return ChainKinematics(reacher_chain())


@reg.derived.register("reacher_fk", params=reg.NoParams)
class ReacherFk(Derived):
    """Fingertip position (x, y) of gymnasium's reacher by forward kinematics (Pinocchio constants, torch).

    Inputs, in order: ``joint0``, ``joint1`` (rad). Outputs, in order: ``x``, ``y``, the fingertip in
    the base frame (m; it moves in the plane z = 0.01 m). Stateless: each step maps the state it is
    given, so `reset` only checks its argument and `dt` is unused.
    """

    def __init__(self, params: BaseModel, dt: float) -> None:
        super().__init__(params, dt)
        self.kinematics = reacher_kinematics()

    def inputs(self) -> tuple[str, ...]:
        return JOINTS

    def outputs(self) -> tuple[str, ...]:
        return OUTPUTS

    def reset(self, initial: torch.Tensor) -> None:
        """Accept the initial outputs (ignored: the map is stateless). Shape: (batch, 2).

        Raises:
            ValueError: `initial` is not of shape (batch, 2).
        """
        if initial.ndim != 2 or initial.shape[1] != len(OUTPUTS):
            raise ValueError(f"reacher_fk: initial must have shape (batch, 2), got {tuple(initial.shape)}")

    def step(self, z: torch.Tensor) -> torch.Tensor:
        """The fingertip (x, y) of the configurations `z` (rad). Shape: (batch, 2) → (batch, 2)."""
        return self.kinematics.tip(z)[:, :2]
