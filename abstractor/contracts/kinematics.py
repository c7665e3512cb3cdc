"""Batched forward kinematics of any fixed-base kinematic tree, with the constants read by Pinocchio.

Pinocchio loads a URDF or an MJCF file (`load_model`); `KinematicTree` takes from its model, for each
joint, its parent joint, its placement (R_j, p_j) in the parent joint's frame and its unit axis a_j
(revolute or prismatic, one degree of freedom each), and for each requested frame the joint that moves
it and its placement in that joint's frame. It then evaluates the tree on batches in torch (any
floating dtype, any device; the only Python loop runs over the joints):

    T_j = T_parent(j) · (R_j, p_j) · M_j(q_j),
    M_j = (Rot(a_j, q_j), 0) for a revolute joint,  (I, a_j q_j) for a prismatic one,
    Rot(a, θ) = I + sin θ [a]× + (1 − cos θ) [a]×²   (Rodrigues),

and a frame's pose is its joint's pose composed with the frame's fixed placement. A point is a frame's
origin plus an offset in that frame. Every pose is in the model's root frame.

Gotcha (Pinocchio 4.1): its MJCF loader ignores the `pos` of a top-level body and misplaces sites of
bodies nested two or more fixed bodies below a joint, so a model file should wrap its first body in a
root body at the origin, and a point is best named as a BODY frame (a URDF link, an MJCF body) plus an
offset, which it places correctly. Compare with MuJoCo's sites in a test (`tests/test_kinematics.py`).
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.resources
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from abstractor import registry as reg
from abstractor.errors import UsageError

PACKAGE_SCHEME = "package://"
PYTHON_SCHEME = "python://"


def _generated(model: str) -> Path:
    """The file of a ``python://module:function`` model: the function's text, written once per content."""
    import tempfile
    import xml.etree.ElementTree as ET

    target = model[len(PYTHON_SCHEME) :]
    module_name, _, function_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise UsageError(f"model '{model}': cannot import module '{module_name}' ({error})") from error
    function = getattr(module, function_name, None)
    if not callable(function):
        raise UsageError(f"model '{model}': module '{module_name}' has no function '{function_name}'")
    text = function()
    if not isinstance(text, str):
        raise UsageError(
            f"model '{model}': {target}() returned {type(text).__name__}, not the model's XML text"
        )
    try:
        root = ET.fromstring(text).tag
    except ET.ParseError as error:
        raise UsageError(f"model '{model}': {target}() returned text that is not XML ({error})") from error
    suffix = ".urdf" if root == "robot" else ".xml"
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / "abstractor-models" / f"{function_name}-{digest}{suffix}"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_suffix(f".{os.getpid()}.partial")
        partial.write_text(text, encoding="utf-8")
        partial.replace(path)
    return path


def resolve_model_path(model: str, base: str | Path | None = None) -> Path:
    """The file a model reference names.

    Args:
        model: ``package://<python package>/<path inside it>`` (ROS's convention, resolved with
            importlib.resources); ``python://<module>:<function>``, a function returning the model's
            URDF or MJCF text (a model a backend generates; written to a temporary file once per
            content); an absolute path; or a path relative to `base`.
        base: Folder a relative path is relative to; default the working directory.

    Raises:
        UsageError: the package or the file does not exist.
    """
    if model.startswith(PYTHON_SCHEME):
        return _generated(model)
    if model.startswith(PACKAGE_SCHEME):
        package, _, inner = model[len(PACKAGE_SCHEME) :].partition("/")
        try:
            root = importlib.resources.files(package)
        except ModuleNotFoundError as error:
            raise UsageError(f"model '{model}': no Python package '{package}' is installed") from error
        path = Path(str(root.joinpath(inner)))
    else:
        path = Path(model)
        if not path.is_absolute():
            path = Path(base or Path.cwd()) / path
    if not path.is_file():
        raise UsageError(f"model '{model}': no such file ({path})")
    return path


def model_digest(path: Path) -> str:
    """sha256 of a model file's bytes (what a stage key should hold, not the path)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


@functools.cache
def _load(path: str, digest: str) -> Any:
    pin = reg.import_module("pinocchio", "pin")
    suffix = Path(path).suffix.lower()
    try:
        if suffix == ".urdf":
            return pin.buildModelFromUrdf(path)
        if suffix in (".xml", ".mjcf"):
            return pin.buildModelFromMJCF(path)
    except (RuntimeError, ValueError) as error:
        raise UsageError(f"Pinocchio could not read the model {path}: {error}") from error
    raise UsageError(f"model {path}: not a URDF (.urdf) or an MJCF (.xml, .mjcf) file")


def load_model(path: str | Path) -> Any:
    """Pinocchio's fixed-base model of a URDF or MJCF file (cached by path and content)."""
    resolved = Path(path).resolve()
    return _load(str(resolved), model_digest(resolved))


def _frame(model: Any, name: str) -> Any:
    """The frame called `name`: the BODY frame when several share the name (MJCF bodies and sites)."""
    pin = reg.import_module("pinocchio", "pin")
    matches = [f for f in model.frames if f.name == name]
    if not matches:
        names = sorted({f.name for f in model.frames if f.type == pin.FrameType.BODY})
        raise UsageError(f"the model has no frame '{name}' (its bodies: {', '.join(names)})")
    bodies = [f for f in matches if f.type == pin.FrameType.BODY]
    return (bodies or matches)[0]


@dataclass(frozen=True)
class TreeConstants:
    """A kinematic tree's constants, as Pinocchio reads them.

    Attributes:
        joints: Joint names in Pinocchio's order (its q order).
        parent: Index of each joint's parent joint, −1 for the root. Shape: (n,).
        rotation: Each joint's placement rotation in its parent joint's frame. Shape: (n, 3, 3).
        translation: Each joint's placement translation (m). Shape: (n, 3).
        axis: Each joint's unit axis in its own frame. Shape: (n, 3).
        prismatic: Whether each joint slides along its axis (else it turns about it). Shape: (n,).
        lower: Lower joint limits from the model (rad or m). Shape: (n,).
        upper: Upper joint limits. Shape: (n,).
        frames: Names of the frames evaluated, in order.
        frame_joint: Index of the joint moving each frame, −1 for a frame fixed to the root. Shape: (F,).
        frame_rotation: Each frame's rotation in its joint's frame. Shape: (F, 3, 3).
        frame_translation: Each frame's origin in its joint's frame (m). Shape: (F, 3).
    """

    joints: tuple[str, ...]
    parent: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    axis: np.ndarray
    prismatic: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    frames: tuple[str, ...]
    frame_joint: np.ndarray
    frame_rotation: np.ndarray
    frame_translation: np.ndarray


def tree_constants(model: Any, frames: Sequence[str]) -> TreeConstants:
    """Read a Pinocchio model's joints and the placements of `frames`.

    Raises:
        UsageError: a joint with more or less than one degree of freedom, or an unknown frame.
    """
    pin = reg.import_module("pinocchio", "pin")
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    n = model.njoints - 1
    names = tuple(model.names[j] for j in range(1, model.njoints))
    parent = np.empty(n, dtype=np.int64)
    rotation, translation, axis = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
    prismatic = np.zeros(n, dtype=bool)
    for j in range(n):
        joint = model.joints[j + 1]
        if joint.nq != 1 or joint.nv != 1:
            raise UsageError(
                f"joint '{names[j]}' has nq = {joint.nq}, nv = {joint.nv}; only one-degree-of-freedom "
                "revolute and prismatic joints are supported (make a continuous URDF joint revolute with limits)"
            )
        placement = model.jointPlacements[j + 1]
        parent[j] = model.parents[j + 1] - 1
        rotation[j], translation[j] = placement.rotation, placement.translation
        subspace = np.asarray(data.joints[j + 1].S).reshape(6)  # (linear, angular)
        linear, angular = subspace[:3], subspace[3:]
        if np.linalg.norm(angular) > 1e-12 and np.linalg.norm(linear) < 1e-12:
            axis[j] = angular / np.linalg.norm(angular)
        elif np.linalg.norm(linear) > 1e-12 and np.linalg.norm(angular) < 1e-12:
            axis[j], prismatic[j] = linear / np.linalg.norm(linear), True
        else:
            raise UsageError(f"joint '{names[j]}' is neither a revolute nor a prismatic joint")
    found = [_frame(model, name) for name in frames]
    return TreeConstants(
        joints=names,
        parent=parent,
        rotation=rotation,
        translation=translation,
        axis=axis,
        prismatic=prismatic,
        lower=np.asarray(model.lowerPositionLimit, dtype=float).copy(),
        upper=np.asarray(model.upperPositionLimit, dtype=float).copy(),
        frames=tuple(frames),
        frame_joint=np.array([f.parentJoint - 1 for f in found], dtype=np.int64),
        frame_rotation=np.stack([f.placement.rotation for f in found]) if found else np.empty((0, 3, 3)),
        frame_translation=np.stack([f.placement.translation for f in found]) if found else np.empty((0, 3)),
    )


class FramePoses(NamedTuple):
    """Poses of a batch of configurations' frames, in the root frame.

    Attributes:
        rotation: Each frame's rotation (columns: its axes). Shape: (batch, F, 3, 3).
        translation: Each frame's origin (m). Shape: (batch, F, 3).
    """

    rotation: torch.Tensor
    translation: torch.Tensor


class KinematicTree:
    """Batched torch forward kinematics of a Pinocchio model's frames.

    Args:
        model: A Pinocchio model (`load_model`).
        frames: The frames to evaluate, by name.
        joints: The joint order of `q` (names of the model's joints, all of them); default the model's.
    """

    def __init__(self, model: Any, frames: Sequence[str], joints: Sequence[str] | None = None) -> None:
        self.constants = tree_constants(model, frames)
        c = self.constants
        order = tuple(joints) if joints is not None else c.joints
        if sorted(order) != sorted(c.joints):
            raise UsageError(f"joints {list(order)} are not the model's joints {list(c.joints)}")
        self.joints = order
        self._columns = torch.tensor([order.index(name) for name in c.joints])
        axis = torch.as_tensor(c.axis, dtype=torch.float64)
        cross = torch.zeros(len(c.joints), 3, 3, dtype=torch.float64)
        cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
        cross = cross - cross.transpose(1, 2)
        revolute = torch.as_tensor(~c.prismatic, dtype=torch.float64)[:, None, None]
        self._constants64 = {
            "cross": cross * revolute,
            "cross2": cross @ cross * revolute,
            "slide": axis * torch.as_tensor(c.prismatic, dtype=torch.float64)[:, None],
            "rotation": torch.as_tensor(c.rotation, dtype=torch.float64),
            "translation": torch.as_tensor(c.translation, dtype=torch.float64),
            "frame_rotation": torch.as_tensor(c.frame_rotation, dtype=torch.float64),
            "frame_translation": torch.as_tensor(c.frame_translation, dtype=torch.float64),
        }
        self._cache: dict[tuple[torch.dtype, torch.device], dict[str, torch.Tensor]] = {}

    @property
    def frames(self) -> tuple[str, ...]:
        return self.constants.frames

    def tensors(self, dtype: torch.dtype, device: torch.device) -> dict[str, torch.Tensor]:
        """The constants as tensors of `dtype` on `device` (cached)."""
        key = (dtype, device)
        if key not in self._cache:
            self._cache[key] = {k: v.to(dtype=dtype, device=device) for k, v in self._constants64.items()}
        return self._cache[key]

    def joint_poses(self, q: torch.Tensor) -> FramePoses:
        """Every joint's frame. q: (batch, n) in `joints` order → poses of shape (batch, n, …)."""
        c = self.constants
        if q.ndim != 2 or q.shape[1] != len(c.joints):
            raise ValueError(f"q must have shape (batch, {len(c.joints)}), got {tuple(q.shape)}")
        t = self.tensors(q.dtype, q.device)
        q = q[:, self._columns.to(q.device)]
        sin, cos = torch.sin(q)[:, :, None, None], torch.cos(q)[:, :, None, None]
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        motion_rotation = eye + sin * t["cross"] + (1 - cos) * t["cross2"]  # (batch, n, 3, 3)
        motion_translation = q[:, :, None] * t["slide"]  # (batch, n, 3)
        rotations: list[torch.Tensor] = []
        translations: list[torch.Tensor] = []
        for j in range(len(c.joints)):
            local_rotation = t["rotation"][j] @ motion_rotation[:, j]
            local_translation = t["translation"][j] + motion_translation[:, j] @ t["rotation"][j].T
            if c.parent[j] < 0:
                rotations.append(local_rotation)
                translations.append(local_translation)
            else:
                parent_rotation = rotations[c.parent[j]]
                rotations.append(parent_rotation @ local_rotation)
                translations.append(
                    translations[c.parent[j]] + (parent_rotation @ local_translation[..., None])[..., 0]
                )
        return FramePoses(torch.stack(rotations, dim=1), torch.stack(translations, dim=1))

    def __call__(self, q: torch.Tensor) -> FramePoses:
        """The requested frames' poses. q: (batch, n) in `joints` order → shapes (batch, F, 3, 3), (batch, F, 3)."""
        c = self.constants
        joints = self.joint_poses(q)
        t = self.tensors(q.dtype, q.device)
        batch = q.shape[0]
        eye = torch.eye(3, dtype=q.dtype, device=q.device).expand(batch, 1, 3, 3)
        zero = torch.zeros(batch, 1, 3, dtype=q.dtype, device=q.device)
        rotation = torch.cat([eye, joints.rotation], dim=1)  # index 0: the root
        translation = torch.cat([zero, joints.translation], dim=1)
        index = torch.as_tensor(c.frame_joint + 1, device=q.device)
        parent_rotation = rotation[:, index]
        frame_rotation = parent_rotation @ t["frame_rotation"]
        frame_translation = (
            translation[:, index] + (parent_rotation @ t["frame_translation"][..., None])[..., 0]
        )
        return FramePoses(frame_rotation, frame_translation)


def tree_from_file(
    model: str | Path,
    frames: Sequence[str],
    joints: Sequence[str] | None = None,
    base: str | Path | None = None,
) -> KinematicTree:
    """`KinematicTree` of a model file (`resolve_model_path` rules for `model`)."""
    return KinematicTree(load_model(resolve_model_path(str(model), base)), frames, joints)


def rotation_to_quaternion(rotation: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (w, x, y, z), w ≥ 0, of rotation matrices (…, 3, 3) → (…, 4).

    Shepperd's method: the largest of the four squared components picks the branch, so every branch
    divides by a number of at least 1/2.
    """
    m = rotation
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    candidates = torch.stack(
        [
            torch.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - trace, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - trace, m[..., 1, 2] + m[..., 2, 1]], -1),
            torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - trace], -1),
        ],
        dim=-2,
    )  # fmt: skip
    diagonal = torch.stack(
        [1 + trace, 1 + 2 * m[..., 0, 0] - trace, 1 + 2 * m[..., 1, 1] - trace, 1 + 2 * m[..., 2, 2] - trace],
        -1,
    )
    best = diagonal.argmax(dim=-1, keepdim=True)
    chosen = torch.gather(candidates, -2, best[..., None].expand(*best.shape, 4)).squeeze(-2)
    quaternion = chosen / torch.linalg.vector_norm(chosen, dim=-1, keepdim=True)
    return quaternion * torch.where(quaternion[..., :1] < 0, -1.0, 1.0).to(quaternion.dtype)


def point_positions(poses: FramePoses, offsets: torch.Tensor | Sequence[Sequence[float]]) -> torch.Tensor:
    """Frame origins plus per-frame offsets in the frame. offsets: (F, 3) → positions (batch, F, 3)."""
    table = torch.as_tensor(
        np.asarray(offsets, dtype=float) if not isinstance(offsets, torch.Tensor) else offsets
    )
    table = table.to(dtype=poses.translation.dtype, device=poses.translation.device)
    return poses.translation + (poses.rotation @ table[..., None])[..., 0]
