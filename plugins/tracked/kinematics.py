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
from plugins.tracked.m113 import ground_z_in_arm_base, hull_in_arm_base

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


def shield_params(**overrides: object) -> dict[str, object]:
    """`fk_box_clearance` params of this arm on the M113 hull (what `specs/arm.yaml` writes out), as a dict.

    The vehicle box is the hull and the ground the flat ground at the design ride height, both in the
    arm-base frame (`m113.hull_in_arm_base`, `m113.ground_z_in_arm_base`).
    """
    low, high = hull_in_arm_base()
    return {
        "model": MODEL,
        "mounted_links": ["shoulder"],
        "proximal_links": ["biceps"],
        "vehicle_box_min": [float(v) for v in low],
        "vehicle_box_max": [float(v) for v in high],
        "ground_z": float(ground_z_in_arm_base()),
        **overrides,
    }


def task_params(**overrides: object) -> dict[str, object]:
    """`arm_reach` params of this arm (the channels and model `specs/arm.yaml` writes out), as a dict."""
    return {
        "q": list(JOINTS),
        "qd": [f"{joint}_rate" for joint in JOINTS],
        "setpoint": [f"{joint}_cmd" for joint in JOINTS],
        "model": MODEL,
        "tool_frame": TOOL_LINK,
        "tool_offset": list(TOOL_POS),
        "max_delta": [0.05, 0.04, 0.04, 0.04],
        **overrides,
    }
