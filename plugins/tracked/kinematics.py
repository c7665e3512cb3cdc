"""The tracked vehicle's arm kinematics, built by `abstractor.contracts.kinematics` from the shipped MJCF.

`assets/tracked_arm.xml` is `plugins.tracked.arm.arm_only_xml()` as a file (a test keeps them equal);
the arm spec's `pinocchio_fk` entry, the `fk_box_clearance` shield and the `arm_reach` task all read
their forward kinematics from it. Frames: the link BODY frames of `LINKS`, in order; the tool centre
point is `TOOL_POS` in the `TOOL_LINK` frame. All poses are in the arm-base frame (x forward, z up).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch

from abstractor.contracts.kinematics import KinematicTree, tree_from_file
from plugins.tracked.arm import JOINTS, LINKS, TOOL_LINK, TOOL_POS

MODEL = "package://plugins.tracked/assets/tracked_arm.xml"
"""The arm's MJCF, as a `pinocchio_fk` model reference."""
LINK_NAMES = tuple(link.name for link in LINKS)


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
    """Batched torch forward kinematics of the arm's links and tool (joints in `JOINTS` order).

    Args:
        tree: The kinematic tree of the link frames; default the one read from `MODEL`.
    """

    def __init__(self, tree: KinematicTree | None = None) -> None:
        self.tree = tree or tree_from_file(MODEL, LINK_NAMES, joints=JOINTS)
        self._tool_link = LINK_NAMES.index(TOOL_LINK)
        self._tool = torch.tensor(TOOL_POS, dtype=torch.float64)

    def __call__(self, q: torch.Tensor) -> ArmPose:
        """Forward kinematics. q: joint angles (rad), (batch, 4) → `ArmPose` in `q`'s dtype and device."""
        if q.ndim != 2 or q.shape[1] != len(JOINTS):
            raise ValueError(
                f"arm kinematics: q must have shape (batch, {len(JOINTS)}), got {tuple(q.shape)}"
            )
        poses = self.tree(q)
        link = self._tool_link
        tool = poses.translation[:, link] + poses.rotation[:, link] @ self._tool.to(q.dtype).to(q.device)
        return ArmPose(tool, poses.rotation, poses.translation)

    def tool_position(self, q: torch.Tensor) -> torch.Tensor:
        """The tool centre point (m). q: (batch, 4) → (batch, 3)."""
        return self(q).tool


@functools.cache
def arm_kinematics() -> ArmKinematics:
    """The shared `ArmKinematics` of the tracked vehicle's arm."""
    return ArmKinematics()
