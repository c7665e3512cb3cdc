"""The `arm_fk` derived output: the tool position of the tracked vehicle's 4-DOF arm by forward kinematics.

The kinematic constants come from Pinocchio, which loads `plugins.tracked.arm.arm_only_xml()`: for
each revolute joint its placement in the parent joint's frame and its axis, and for each link (the
BODY frames) its placement in the frame of the joint that moves it. `ArmKinematics` evaluates the
chain on batches in torch (float32 or float64, any device; the only Python loops run over the 4
joints and the 7 links):

    R_j = R_parent(j) · R_place(j) · Rot(a_j, q_j),   t_j = t_parent(j) + R_parent(j) · t_place(j),
    Rot(a, θ) = I + sin θ [a]× + (1 − cos θ) [a]×²   (Rodrigues),

and a link frame is its joint's frame composed with the link's fixed placement. The tool centre point
is `TOOL_POS` in the `TOOL_LINK` frame. All poses are in the arm-base frame (x forward, z up).

Pinocchio 4.1.0's MJCF loader misplaces sites of bodies nested two or more fixed bodies below a joint
(the finger sites land 0.2 m short; see stack-of-tasks/pinocchio PR #2934), so the link frames are
read from the BODY frames, which it places correctly, and the tool from its link's BODY frame.
"""

from __future__ import annotations

import functools
import os
import tempfile
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from abstractor import registry as reg
from abstractor.contracts.derived import Derived
from plugins.tracked.arm import JOINTS, LINKS, TOOL_LINK, TOOL_POS, arm_only_xml

OUTPUTS = ("x", "y", "z")
LINK_NAMES = tuple(link.name for link in LINKS)


@dataclass(frozen=True)
class ArmGeometry:
    """The kinematic constants of the arm, as Pinocchio reads them from the MJCF.

    Attributes:
        joint_parent: Index of each joint's parent joint, −1 for the arm base. Shape: (4,).
        joint_rotation: Each joint's placement rotation in its parent joint frame. Shape: (4, 3, 3).
        joint_translation: Each joint's placement translation in its parent joint frame (m). Shape: (4, 3).
        joint_axis: Each joint's unit rotation axis in its own frame. Shape: (4, 3).
        link_joint: Index of the joint that moves each link of `LINKS`. Shape: (7,).
        link_rotation: Each link frame's rotation in its joint frame. Shape: (7, 3, 3).
        link_translation: Each link frame's origin in its joint frame (m). Shape: (7, 3).
        tool_link: Index into `LINKS` of the link carrying the tool centre point.
        tool_position: The tool centre point in that link's frame (m). Shape: (3,).
    """

    joint_parent: np.ndarray
    joint_rotation: np.ndarray
    joint_translation: np.ndarray
    joint_axis: np.ndarray
    link_joint: np.ndarray
    link_rotation: np.ndarray
    link_translation: np.ndarray
    tool_link: int
    tool_position: np.ndarray


@functools.cache
def pinocchio_model() -> Any:
    """The Pinocchio model of `arm_only_xml()` (built once; nq = 4, joints in `JOINTS` order)."""
    pin = reg.import_module("pinocchio", "pin")
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "tracked_arm.xml")
        with open(path, "w", encoding="utf-8") as handle:
            handle.write(arm_only_xml())
        model = pin.buildModelFromMJCF(path)
    names = tuple(model.names[i] for i in range(1, model.njoints))
    if names != JOINTS or model.nq != len(JOINTS):
        raise RuntimeError(f"arm_fk: Pinocchio read joints {names} (nq = {model.nq}), expected {JOINTS}")
    return model


def _body_frame(model: Any, name: str) -> Any:
    """The BODY frame called `name` (site frames share the link names)."""
    pin = reg.import_module("pinocchio", "pin")
    for frame in model.frames:
        if frame.name == name and frame.type == pin.FrameType.BODY:
            return frame
    raise RuntimeError(f"arm_fk: Pinocchio's model of the arm has no BODY frame '{name}'")


@functools.cache
def arm_geometry() -> ArmGeometry:
    """The arm's kinematic constants, extracted from the Pinocchio model."""
    model = pinocchio_model()
    data = model.createData()
    pin = reg.import_module("pinocchio", "pin")
    pin.forwardKinematics(model, data, np.zeros(len(JOINTS)))
    n = len(JOINTS)
    parent = np.empty(n, dtype=np.int64)
    rotation = np.empty((n, 3, 3))
    translation = np.empty((n, 3))
    axis = np.empty((n, 3))
    for j in range(n):
        placement = model.jointPlacements[j + 1]
        parent[j] = model.parents[j + 1] - 1
        rotation[j] = placement.rotation
        translation[j] = placement.translation
        subspace = np.asarray(data.joints[j + 1].S).reshape(6)  # (linear, angular) of a revolute joint
        if model.joints[j + 1].nq != 1 or np.linalg.norm(subspace[:3]) > 1e-12:
            raise RuntimeError(f"arm_fk: joint '{JOINTS[j]}' is not a revolute joint")
        axis[j] = subspace[3:] / np.linalg.norm(subspace[3:])
    link_joint = np.empty(len(LINKS), dtype=np.int64)
    link_rotation = np.empty((len(LINKS), 3, 3))
    link_translation = np.empty((len(LINKS), 3))
    for k, link in enumerate(LINKS):
        frame = _body_frame(model, link.name)
        link_joint[k] = frame.parentJoint - 1
        if link_joint[k] < 0:
            raise RuntimeError(f"arm_fk: link '{link.name}' is not moved by any joint")
        link_rotation[k] = frame.placement.rotation
        link_translation[k] = frame.placement.translation
    return ArmGeometry(
        joint_parent=parent,
        joint_rotation=rotation,
        joint_translation=translation,
        joint_axis=axis,
        link_joint=link_joint,
        link_rotation=link_rotation,
        link_translation=link_translation,
        tool_link=LINK_NAMES.index(TOOL_LINK),
        tool_position=np.asarray(TOOL_POS, dtype=float),
    )


def pinocchio_tool_positions(q: np.ndarray) -> np.ndarray:
    """Tool positions by Pinocchio (forwardKinematics + updateFramePlacements of the "tool" frame).

    A per-configuration reference for tests; not batched.

    Args:
        q: Joint angles in `JOINTS` order (rad). Shape: (batch, 4) or (4,).

    Returns:
        Tool positions in the arm-base frame (m), float64. Shape: (batch, 3) or (3,).
    """
    pin = reg.import_module("pinocchio", "pin")
    model = pinocchio_model()
    data = model.createData()
    tool = model.getFrameId("tool")
    q = np.asarray(q, dtype=np.float64)
    rows = q.reshape(-1, len(JOINTS))
    out = np.empty((rows.shape[0], 3))
    for i, row in enumerate(rows):
        pin.forwardKinematics(model, data, row)
        pin.updateFramePlacements(model, data)
        out[i] = data.oMf[tool].translation
    return out.reshape((*q.shape[:-1], 3))


class ArmPose(NamedTuple):
    """Forward kinematics of a batch of configurations, in the arm-base frame.

    Attributes:
        tool: Tool centre point (m). Shape: (batch, 3).
        rotation: Rotation of every link frame of `LINKS` (columns: the link's axes). Shape: (batch, 7, 3, 3).
        translation: Origin of every link frame (m). Shape: (batch, 7, 3).
    """

    tool: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor


class ArmKinematics:
    """Batched torch forward kinematics of the arm (Rodrigues rotations about the Pinocchio joint axes).

    Args:
        geometry: The kinematic constants; default `arm_geometry()`.
    """

    def __init__(self, geometry: ArmGeometry | None = None) -> None:
        self.geometry = geometry or arm_geometry()
        g = self.geometry
        axis = torch.as_tensor(g.joint_axis, dtype=torch.float64)
        cross = torch.zeros(len(JOINTS), 3, 3, dtype=torch.float64)
        cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
        cross = cross - cross.transpose(1, 2)
        self._constants64 = {
            "cross": cross,
            "cross2": cross @ cross,
            "joint_rotation": torch.as_tensor(g.joint_rotation, dtype=torch.float64),
            "joint_translation": torch.as_tensor(g.joint_translation, dtype=torch.float64),
            "link_rotation": torch.as_tensor(g.link_rotation, dtype=torch.float64),
            "link_translation": torch.as_tensor(g.link_translation, dtype=torch.float64),
            "tool_position": torch.as_tensor(g.tool_position, dtype=torch.float64),
        }
        self._cache: dict[tuple[torch.dtype, torch.device], dict[str, torch.Tensor]] = {}

    def constants(self, dtype: torch.dtype, device: torch.device) -> dict[str, torch.Tensor]:
        """The kinematic constants as tensors of `dtype` on `device` (cached; the link-joint index is int64)."""
        key = (dtype, device)
        if key not in self._cache:
            moved = {k: v.to(dtype=dtype, device=device) for k, v in self._constants64.items()}
            moved["link_joint"] = torch.as_tensor(self.geometry.link_joint, device=device)  # int64
            self._cache[key] = moved
        return self._cache[key]

    def __call__(self, q: torch.Tensor) -> ArmPose:
        """Forward kinematics.

        Args:
            q: Joint angles in `JOINTS` order (rad), floating point. Shape: (batch, 4).

        Returns:
            The tool position and every link frame's pose, in `q`'s dtype and on its device.

        Raises:
            ValueError: `q` is not of shape (batch, 4).
        """
        if q.ndim != 2 or q.shape[1] != len(JOINTS):
            raise ValueError(f"arm_fk: q must have shape (batch, {len(JOINTS)}), got {tuple(q.shape)}")
        g = self.geometry
        c = self.constants(q.dtype, q.device)
        sin, cos = torch.sin(q)[:, :, None, None], torch.cos(q)[:, :, None, None]
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        motion = eye + sin * c["cross"] + (1 - cos) * c["cross2"]  # (batch, 4, 3, 3)
        rotations: list[torch.Tensor] = []
        translations: list[torch.Tensor] = []
        for j in range(len(JOINTS)):
            placement_rotation = c["joint_rotation"][j]
            placement_translation = c["joint_translation"][j]
            if g.joint_parent[j] < 0:
                rotation = placement_rotation @ motion[:, j]
                translation = placement_translation.expand(q.shape[0], 3)
            else:
                parent_rotation = rotations[g.joint_parent[j]]
                rotation = parent_rotation @ placement_rotation @ motion[:, j]
                translation = translations[g.joint_parent[j]] + parent_rotation @ placement_translation
            rotations.append(rotation)
            translations.append(translation)
        joint_rotation = torch.stack(rotations, dim=1)  # (batch, 4, 3, 3)
        joint_translation = torch.stack(translations, dim=1)  # (batch, 4, 3)
        index = c["link_joint"]
        parent_rotation = joint_rotation[:, index]  # (batch, 7, 3, 3)
        link_rotation = parent_rotation @ c["link_rotation"]
        link_translation = (
            joint_translation[:, index] + (parent_rotation @ c["link_translation"][..., None])[..., 0]
        )
        tool = link_translation[:, g.tool_link] + link_rotation[:, g.tool_link] @ c["tool_position"]
        return ArmPose(tool, link_rotation, link_translation)

    def tool_position(self, q: torch.Tensor) -> torch.Tensor:
        """The tool centre point (m). q: (batch, 4) → (batch, 3)."""
        return self(q).tool


@functools.cache
def arm_kinematics() -> ArmKinematics:
    """The shared `ArmKinematics` of the tracked vehicle's arm."""
    return ArmKinematics()


class ArmFkParams(BaseModel):
    """Params of `arm_fk`."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    arm: Literal["tracked_arm"] = Field(
        default="tracked_arm", description="Which arm: the tracked vehicle's 4-DOF arm (plugins.tracked.arm)."
    )
    point: Literal["tool"] = Field(
        default="tool", description="Which point: the tool centre point between the fingertips."
    )


@reg.derived.register("arm_fk", params=ArmFkParams)
class ArmFk(Derived):
    """Tool position (x, y, z) of the tracked vehicle's 4-DOF arm, by forward kinematics of its joint angles.

    Inputs, in order: ``shoulder_yaw``, ``shoulder_pitch``, ``elbow_pitch``, ``wrist_pitch`` (rad).
    Outputs, in order: ``x``, ``y``, ``z``: the tool centre point in the arm-base frame (m). Stateless:
    each step maps the state it is given; `reset` only checks its argument and `dt` is unused.

    Args:
        params: `ArmFkParams`.
        dt: Seconds between consecutive states (unused).
    """

    def __init__(self, params: BaseModel, dt: float) -> None:
        super().__init__(params, dt)
        self.kinematics = arm_kinematics()

    def inputs(self) -> tuple[str, ...]:
        return JOINTS

    def outputs(self) -> tuple[str, ...]:
        return OUTPUTS

    def reset(self, initial: torch.Tensor) -> None:
        """Accept the initial outputs (ignored: the map is stateless). Shape: (batch, 3).

        Raises:
            ValueError: `initial` is not of shape (batch, 3).
        """
        if initial.ndim != 2 or initial.shape[1] != len(OUTPUTS):
            raise ValueError(f"arm_fk: initial must have shape (batch, 3), got {tuple(initial.shape)}")

    def step(self, z: torch.Tensor) -> torch.Tensor:
        """The tool position of the configuration `z`.

        Args:
            z: Joint angles in the order of `inputs()` (rad). Shape: (batch, 4).

        Returns:
            Tool position in the arm-base frame (m), in `z`'s dtype and on its device. Shape: (batch, 3).

        Raises:
            ValueError: `z` is not of shape (batch, 4).
        """
        return self.kinematics.tool_position(z)
