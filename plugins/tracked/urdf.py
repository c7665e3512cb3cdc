"""A URDF of the tracked vehicle's arm (`assets/tracked_arm.urdf`), written from `plugins.tracked.arm.LINKS`.

Kept apart from `arm.py` so that the backend's source, which is pinned to its version, does not change
with it.
"""

from __future__ import annotations

from plugins.tracked.arm import LINKS, LOWER, TOOL_LINK, TOOL_POS, TORQUE_LIMIT, UPPER, _fmt, _inertia


def arm_urdf() -> str:
    """A URDF of the same arm alone (`assets/tracked_arm.urdf`): the links of `LINKS` and a `tool` link.

    Each jointed link becomes a revolute joint with the MJCF's axis and limits, each fixed link a
    fixed joint, and the tool centre point a fixed `tool` link at `TOOL_POS` in the end effector.
    """
    lines = ['<?xml version="1.0"?>', '<robot name="tracked_arm">', '  <link name="arm_base"/>']
    index = 0
    for link in LINKS:
        ixx, iyy, izz = _inertia(link.mass, link.box_half)
        lines += [
            f'  <link name="{link.name}">',
            f'    <inertial><origin xyz="{_fmt(link.box_center)}"/><mass value="{link.mass}"/>'
            f'<inertia ixx="{ixx!r}" ixy="0" ixz="0" iyy="{iyy!r}" iyz="0" izz="{izz!r}"/></inertial>',
            "  </link>",
        ]
        frame = f'<parent link="{link.parent}"/><child link="{link.name}"/><origin xyz="{_fmt(link.pos)}" rpy="0 0 0"/>'
        if link.joint is None:
            lines.append(f'  <joint name="{link.name}_fixed" type="fixed">{frame}</joint>')
        else:
            lines.append(
                f'  <joint name="{link.joint}" type="revolute">{frame}<axis xyz="{_fmt(link.axis)}"/>'
                f'<limit lower="{float(LOWER[index])!r}" upper="{float(UPPER[index])!r}" effort="{float(TORQUE_LIMIT[index])!r}" velocity="3"/></joint>'
            )
            index += 1
    lines += [
        '  <link name="tool"/>',
        f'  <joint name="tool_fixed" type="fixed"><parent link="{TOOL_LINK}"/><child link="tool"/>'
        f'<origin xyz="{_fmt(TOOL_POS)}" rpy="0 0 0"/></joint>',
        "</robot>",
    ]
    return "\n".join(lines) + "\n"
