"""The `mujoco.tracked` backend's signal catalog: what a sample holds, in order, and the commands."""

from __future__ import annotations

import numpy as np

from abstractor.contracts.backend import Signal, SignalCatalog
from plugins.tracked import arm, mjcf

N_DRIVER = 3
"""The driver commands (steering, throttle, braking) come first among the commands."""


def _catalog() -> SignalCatalog:
    s: list[Signal] = []
    for axis in "xyz":
        s.append(
            Signal(
                f"chassis.pos.{axis}", "m", f"chassis-frame origin (sprocket-axis height) {axis}, world frame"
            )
        )
    s.append(Signal("chassis.roll", "rad", "roll angle (ZYX Euler of the chassis frame in the world frame)"))
    s.append(
        Signal("chassis.pitch", "rad", "pitch angle (ZYX Euler of the chassis frame in the world frame)")
    )
    s.append(Signal("chassis.yaw", "rad", "yaw angle about world z (ZYX Euler)", circular=True))
    for axis in "xyz":
        s.append(
            Signal(f"chassis.vel_body.{axis}", "m/s", f"chassis-frame origin velocity {axis}, chassis frame")
        )
    for axis in "xyz":
        s.append(
            Signal(f"chassis.ang_vel_body.{axis}", "rad/s", f"chassis angular velocity {axis}, chassis frame")
        )
    for side in mjcf.SIDES:
        s.append(
            Signal(
                f"track.{side}.omega",
                "rad/s",
                f"{side} sprocket speed (positive driving forward), chassis frame",
            )
        )
    for side in mjcf.SIDES:
        s.append(
            Signal(
                f"track.{side}.torque",
                "N*m",
                f"{side} sprocket drive minus brake torque (positive forward), mean over the sample",
            )
        )
    for joint in arm.JOINTS:
        s.append(Signal(f"arm.q.{joint}", "rad", f"{joint} joint angle (HOME in drive mode)"))
    for joint in arm.JOINTS:
        s.append(Signal(f"arm.qd.{joint}", "rad/s", f"{joint} joint speed (0 in drive mode)"))
    for joint in arm.JOINTS:
        s.append(
            Signal(f"arm.tau.{joint}", "N*m", f"{joint} PD actuator torque after its limit (0 in drive mode)")
        )
    for axis in "xyz":
        s.append(
            Signal(f"arm.tool.{axis}", "m", f"tool-centre point {axis}, arm-base frame (x forward, z up)")
        )
    s.append(
        Signal(
            "arm.contacts", "1", "most simultaneous penetrating arm contacts during the sample (0 in drive)"
        )
    )
    s.append(
        Signal("driver.steering", "1", "skid-steer command, +1 full left", "command", bounds=(-1.0, 1.0))
    )
    s.append(Signal("driver.throttle", "1", "throttle pedal", "command", bounds=(0.0, 1.0)))
    s.append(Signal("driver.braking", "1", "brake pedal", "command", bounds=(0.0, 1.0)))
    for i, joint in enumerate(arm.JOINTS):
        s.append(
            Signal(
                f"arm.q_cmd.{joint}",
                "rad",
                f"{joint} PD target (ignored in drive mode)",
                "command",
                bounds=(float(arm.LOWER[i]), float(arm.UPPER[i])),
            )
        )
    return SignalCatalog(tuple(s))


CATALOG = _catalog()
COMMANDS = CATALOG.of_kind("command")
COMMAND_LOW = np.array([sig.bounds[0] for sig in COMMANDS if sig.bounds is not None])
COMMAND_HIGH = np.array([sig.bounds[1] for sig in COMMANDS if sig.bounds is not None])
