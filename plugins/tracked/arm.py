"""The 4-DOF arm of the tracked vehicle: one geometry table, used by the MuJoCo model, the Pinocchio
forward kinematics and the clearance shield alike.

The NRD paper's arm is an unpublished CAD import, so the numbers below are our own design for an
arm of its kind: shoulder yaw, shoulder pitch, elbow pitch and wrist pitch, then a fixed
end-effector with two fixed fingers. Frames: the arm-base frame sits at the mount with x forward,
z up (the chassis frame's axes); at q = 0 every link points along +x. The pitch joints turn about
−y, so a positive angle raises the link. Each link's collision box is axis-aligned in its own frame
(centre and half-extents), as the paper's box-SDF shield assumes.

The design (lengths from joint to joint):

- Mount: `plugins.tracked.m113.MOUNT`, (0.05, 0, 1.25) m in the chassis frame, on the hull roof 0.164 m
  behind its front edge (the hull box and the mount are defined there, once).
- Shoulder: the yaw joint at the base, a 0.24 x 0.24 x 0.35 m turret (52.5 kg); the shoulder pitch
  joint on top of it, 0.35 m above the roof.
- Biceps 0.9 m (15 kg), forearm (the "elbow" link) 1.2 m (13.5 kg), wrist 0.2 m (3 kg), end effector
  and fingers (2.1 kg); the tool-centre point is 0.38 m beyond the wrist joint, 2.48 m from the
  shoulder pitch joint when stretched.
- Joint limits: yaw ±2.0, shoulder pitch −1.3..1.4, elbow −2.4..0.4, wrist ±1.6 rad.
- Reach: the ground is 1.83 m below the arm base at the design ride height
  (`m113.ground_z_in_arm_base`). The biceps clears the hull's front edge down to about −0.97 rad of
  shoulder pitch (at yaw 0); hanging the forearm and the wrist straight down from there, the tool gets
  to 1.97 m below the base in front of the hull, 0.14 m below the ground, without touching the hull
  (a 0.9 m forearm would stop 0.18 m above the ground). Below −0.97 rad the biceps runs into the hull's
  front edge; folded back over the roof the forearm lands on it.
- No two links that move relative to each other can touch within the joint limits (the forearm,
  longer than the biceps, passes the shoulder when folded): the self-clearance stays above 0.14 m.
- HOME (0, 0.9, −1.9, −0.5): the biceps raised, the forearm pointing down-forward, the tool 1.23 m in
  front of the base and 0.33 m below the roof, 0.29 m clear of the hull box padded by the shield's
  0.2 m and 1.5 m above the ground.
- PD gains: with KP 4500 and 2500 N·m/rad on shoulder and elbow pitch, the arm sags at most about
  0.085 rad at the shoulder under its weight (stretched horizontally, 380 N·m). The damping gives
  damping ratios of about 0.6 to 0.7 with the arm stretched (yaw and shoulder-pitch inertia about
  63 kg·m²), higher as it folds, so a joint overshoots a target that stops by a few hundredths of a
  radian (with the yaw's former KD 200, ζ 0.28, by up to 0.3 rad, into its limit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

JOINTS = ("shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch")


@dataclass(frozen=True)
class Link:
    """One rigid link of the arm.

    Attributes:
        name: Body name in the MJCF.
        parent: Parent body name ("arm_base" for the first link).
        pos: Origin of this link's frame in the parent's frame (m).
        joint: Name of the hinge joint at the origin, or None for a link fixed to its parent.
        axis: Joint axis in this link's frame.
        mass: kg.
        box_center: Collision box centre in this link's frame (m).
        box_half: Collision box half-extents (m).
    """

    name: str
    parent: str
    pos: tuple[float, float, float]
    joint: str | None
    axis: tuple[float, float, float]
    mass: float
    box_center: tuple[float, float, float]
    box_half: tuple[float, float, float]


LINKS: tuple[Link, ...] = (
    Link("shoulder", "arm_base", (0.0, 0.0, 0.0), "shoulder_yaw", (0, 0, 1), 52.5, (0, 0, 0.175), (0.12, 0.12, 0.175)),
    Link("biceps", "shoulder", (0.0, 0.0, 0.35), "shoulder_pitch", (0, -1, 0), 15.0, (0.45, 0, 0), (0.45, 0.06, 0.06)),
    Link("elbow", "biceps", (0.9, 0.0, 0.0), "elbow_pitch", (0, -1, 0), 13.5, (0.6, 0, 0), (0.6, 0.05, 0.05)),
    Link("wrist", "elbow", (1.2, 0.0, 0.0), "wrist_pitch", (0, -1, 0), 3.0, (0.1, 0, 0), (0.1, 0.045, 0.045)),
    Link("end_effector", "wrist", (0.2, 0.0, 0.0), None, (0, 0, 1), 1.5, (0.05, 0, 0), (0.05, 0.07, 0.03)),
    Link("finger_left", "end_effector", (0.1, 0.05, 0.0), None, (0, 0, 1), 0.3, (0.06, 0, 0), (0.06, 0.012, 0.02)),
    Link("finger_right", "end_effector", (0.1, -0.05, 0.0), None, (0, 0, 1), 0.3, (0.06, 0, 0), (0.06, 0.012, 0.02)),
)  # fmt: skip

TOOL_LINK = "end_effector"
TOOL_POS = (0.18, 0.0, 0.0)  # the tool-centre point, between the fingertips, in the end-effector frame

LOWER = np.array([-2.0, -1.3, -2.4, -1.6])  # joint limits (rad)
UPPER = np.array([2.0, 1.4, 0.4, 1.6])
HOME = np.array([0.0, 0.9, -1.9, -0.5])  # tool in front of the hull, below the roof line, above the ground
KP = np.array([3000.0, 4500.0, 2500.0, 300.0])  # PD impedance towards q_cmd (N·m/rad)
KD = np.array([600.0, 700.0, 250.0, 20.0])  # (N·m·s/rad)
TORQUE_LIMIT = np.array([1500.0, 2500.0, 1200.0, 200.0])  # (N·m)
JOINT_DAMPING = 2.0  # passive viscous friction of every joint (N·m·s/rad)


def _inertia(mass: float, half: tuple[float, float, float]) -> tuple[float, float, float]:
    """Diagonal inertia of a solid box of half-extents `half` about its centre."""
    x, y, z = (2 * h for h in half)
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12)


def _fmt(values: tuple[float, ...] | np.ndarray) -> str:
    """Numbers for the MJCF, exactly (the shortest repr that reads back as the same float)."""
    return " ".join(repr(float(v)) for v in values)


def _rotation(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by `angle` about unit `axis`."""
    half = angle / 2
    return np.array([np.cos(half), *(np.sin(half) * np.asarray(axis, dtype=float))])


def arm_bodies(fixed_q: np.ndarray | None = None, collide: bool = True, indent: str = "") -> str:
    """MJCF bodies of the arm, to be placed inside the arm-base body.

    Args:
        fixed_q: When given, no joints: each jointed link is turned to this configuration and fixed
            (the arm as mounted mass, drive mode).
        collide: Give the links collision boxes (contype 2, colliding with the hull and the ground).
        indent: Prefix of every line.
    """
    lines: list[str] = []
    depth = {"arm_base": 0}
    open_bodies: list[str] = []
    index = 0
    for link in LINKS:
        while open_bodies and open_bodies[-1] != link.parent:
            open_bodies.pop()
            lines.append(indent + "  " * len(open_bodies) + "</body>")
        pad = indent + "  " * len(open_bodies)
        quat = ""
        if link.joint is not None and fixed_q is not None:
            quat = f' quat="{_fmt(_rotation(link.axis, float(fixed_q[index])))}"'
        lines.append(f'{pad}<body name="{link.name}" pos="{_fmt(link.pos)}"{quat}>')
        if link.joint is not None:
            if fixed_q is None:
                lines.append(
                    f'{pad}  <joint name="{link.joint}" type="hinge" axis="{_fmt(link.axis)}" '
                    f'range="{LOWER[index]:.9g} {UPPER[index]:.9g}" limited="true" damping="{JOINT_DAMPING}"/>'
                )
            index += 1
        inertia = _inertia(link.mass, link.box_half)
        lines.append(
            f'{pad}  <inertial pos="{_fmt(link.box_center)}" mass="{link.mass}" diaginertia="{_fmt(inertia)}"/>'
        )
        contact = 'contype="2" conaffinity="1"' if collide else 'contype="0" conaffinity="0"'
        lines.append(
            f'{pad}  <geom name="{link.name}_box" type="box" pos="{_fmt(link.box_center)}" size="{_fmt(link.box_half)}" '
            f'{contact} mass="0" rgba="0.85 0.55 0.1 1"/>'
        )
        lines.append(f'{pad}  <site name="{link.name}" pos="0 0 0" size="0.01"/>')
        if link.name == TOOL_LINK:
            lines.append(f'{pad}  <site name="tool" pos="{_fmt(TOOL_POS)}" size="0.015" rgba="1 0 0 1"/>')
        depth[link.name] = len(open_bodies) + 1
        open_bodies.append(link.name)
    while open_bodies:
        open_bodies.pop()
        lines.append(indent + "  " * len(open_bodies) + "</body>")
    return "\n".join(lines)


def rigid_groups() -> list[set[str]]:
    """Sets of links welded together (fixed joints): they never move relative to each other."""
    groups: dict[str, set[str]] = {}
    for link in LINKS:
        if link.joint is None and link.parent in groups:
            groups[link.parent].add(link.name)
            groups[link.name] = groups[link.parent]
        else:
            groups[link.name] = {link.name}
    unique: list[set[str]] = []
    for group in groups.values():
        if group not in unique:
            unique.append(group)
    return unique


def adjacent_pairs() -> set[frozenset[str]]:
    """Pairs excluded from self-collision: links joined directly, and any two links welded together."""
    pairs = {frozenset((link.name, link.parent)) for link in LINKS if link.parent != "arm_base"}
    for group in rigid_groups():
        pairs |= {frozenset((a, b)) for a in group for b in group if a != b}
    return pairs


def arm_only_xml() -> str:
    """An MJCF of the arm alone on a fixed base at the origin (for Pinocchio and FK tests).

    The arm base is wrapped in a root body at the origin: Pinocchio's MJCF loader ignores the `pos`
    of a top-level body.
    """
    return f"""<mujoco model="tracked_arm">
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="root" pos="0 0 0">
      <body name="arm_base" pos="0 0 0">
{arm_bodies(indent="        ")}
      </body>
    </body>
  </worldbody>
</mujoco>
"""
