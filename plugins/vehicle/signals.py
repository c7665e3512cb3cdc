"""The signals of backend `mujoco.vehicle` (`plugins.vehicle.backend`)."""

from __future__ import annotations

from abstractor.contracts.backend import Signal, SignalCatalog

CORNERS = ("fl", "fr", "rl", "rr")


def _catalog() -> SignalCatalog:
    s: list[Signal] = []
    for axis in "xyz":
        s.append(Signal(f"chassis.pos.{axis}", "m", f"chassis-frame origin position {axis}, world frame"))
    s.append(Signal("chassis.roll", "rad", "roll angle (ZYX Euler of the chassis)"))
    s.append(Signal("chassis.pitch", "rad", "pitch angle (ZYX Euler of the chassis)"))
    s.append(Signal("chassis.yaw", "rad", "yaw angle about world z (ZYX Euler)", circular=True))
    for axis in "xyz":
        s.append(Signal(f"chassis.vel_body.{axis}", "m/s", f"chassis-origin velocity {axis}, chassis frame"))
    for axis in "xyz":
        s.append(Signal(f"chassis.vel_world.{axis}", "m/s", f"chassis-origin velocity {axis}, world frame"))
    for axis in "xyz":
        s.append(
            Signal(f"chassis.ang_vel_body.{axis}", "rad/s", f"chassis angular velocity {axis}, chassis frame")
        )
    for c in CORNERS:
        w = f"wheel.{c}"
        s += [
            Signal(
                f"{w}.normal_force", "N", f"{c} tyre normal force (ground on tyre, along the ground normal)"
            ),
            Signal(f"{w}.omega", "rad/s", f"{c} wheel spin rate (positive rolling forward)"),
            Signal(
                f"{w}.slip_long",
                "1",
                f"{c} longitudinal slip (ωR − vx)/max(|vx|, |ωR|, 0.5 m/s), wheel frame; R the TMeasy dynamic "
                "rolling radius on rigid ground, the unloaded radius on soil",
            ),
            Signal(
                f"{w}.slip_angle", "rad", f"{c} slip angle atan2(vy, |vx|) of the wheel centre, wheel frame"
            ),
            Signal(
                f"{w}.sinkage", "m", f"{c} deepest tyre point below the undisturbed soil level (0 on rigid)"
            ),
            Signal(f"{w}.force_long", "N", f"{c} ground force on the tyre along the wheel heading"),
            Signal(f"{w}.force_lat", "N", f"{c} ground force on the tyre along the wheel's left axis"),
            Signal(f"{w}.torque", "N*m", f"{c} drive minus brake torque commanded at the wheel"),
            Signal(f"{w}.susp_travel", "m", f"{c} suspension compression from design ride height"),
        ]
    s.append(Signal("steering.fl.angle", "rad", "front-left road-wheel steer angle (positive left)"))
    s.append(Signal("steering.fr.angle", "rad", "front-right road-wheel steer angle (positive left)"))
    s.append(Signal("engine.speed", "rad/s", "engine crankshaft speed"))
    s.append(Signal("engine.gear", "1", "engaged forward gear, 1-3 (shafts gearbox)"))
    s.append(Signal("terrain.patch_id", "1", "bumpy-terrain patch id of the episode (-1 off bumpy)"))
    s.append(Signal("driver.steering", "1", "steering command, +1 full left", "command", bounds=(-1.0, 1.0)))
    s.append(Signal("driver.throttle", "1", "throttle pedal", "command", bounds=(0.0, 1.0)))
    s.append(Signal("driver.braking", "1", "brake pedal", "command", bounds=(0.0, 1.0)))
    return SignalCatalog(tuple(s))


CATALOG = _catalog()
