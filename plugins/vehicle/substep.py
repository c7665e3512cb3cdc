"""The vehicle's per-physics-step work outside MuJoCo, compiled with numba.

`VehicleSim._substep` calls `controls` before `mj_step1` (the driveline's step, brakes, steering,
the spring's cubic part, aerodynamic drag, the drive torques into the actuators) and `after_step1`
after it (each wheel's centre, spin axis and velocities, as ``mj_objectVelocity(mjOBJ_BODY)`` gives
them, and, on rigid ground, the TMeasy forces of `plugins.vehicle.tyres`, written into
``xfrc_applied``): one compiled call on each side of `mj_step1`. They write MuJoCo's arrays in place and do what the plain-numpy step of
`VehicleSim` (kept as `VehicleSim.compiled = False`, the tests' reference) does, in the same order.
On rigid ground `rigid_steps` runs a whole sample's physics steps in one compiled call, MuJoCo's
`mj_step1` and `mj_step2` included (called through ctypes on the library the `mujoco` package
loaded): the same operations in the same order, so the same numbers, without one Python round trip
per physics step.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path
from typing import Any

import numba
import numpy as np

from plugins.vehicle.driveline import shafts_step
from plugins.vehicle.tyres import _step


@numba.njit(cache=True)
def ackermann(center: float, wheelbase: float, track: float) -> tuple[float, float]:
    """Left and right road-wheel angles for a bicycle-model angle `center` (rad)."""
    if abs(center) < 1e-6:
        return center, center
    radius = wheelbase / math.tan(abs(center))
    inner = math.atan(wheelbase / (radius - track / 2))
    outer = math.atan(wheelbase / (radius + track / 2))
    if center > 0:  # turning left, the left wheel is the inner one
        return inner, outer
    return -outer, -inner


SPIN, DRIVE, STEER, SUSP_DOF, SUSP_QPOS, CHASSIS = 0, 4, 8, 10, 14, 18
"""Offsets in the kernels' index array: spin dofs (4), drive actuators (4), steering actuators (2),
suspension dofs (4) and qpos addresses (4), the chassis body (1)."""
MAX_BRAKE, MAX_STEER, STEER_RATE, WHEELBASE, TRACK, DRAG, DT = range(7)
"""Indices in the kernels' constants array; DRAG is ½ ρ C_d A."""


@numba.njit(cache=True)
def controls(
    command, powered, steer, state, tables, lengths, shafts, qpos, qvel, ctrl, qfrc, xfrc, frictionloss, index,
    constants, susp_ref, k3, omega, wheel_torque,
):  # fmt: skip
    """Everything before `mj_step1` of one physics step; whether the gear changed.

    Reads the wheel spins into `omega`, steps the driveline (`plugins.vehicle.driveline.shafts_step`,
    on its `state`) when `powered`, and sets the drive and steering actuators, the brakes (dry friction
    on the spin joints), the spring's cubic part and the aerodynamic drag. `steer` (1,) is the
    rate-limited bicycle angle, advanced in place.
    """
    steering, throttle, braking = command[0], command[1], command[2]
    gear = state[0]
    for k in range(4):
        omega[k] = qvel[index[SPIN + k]]
    drive = 0.0
    if powered:
        shafts_step(omega, throttle, state, tables, lengths, shafts)
        drive = state[9]
    max_brake = constants[MAX_BRAKE]
    for k in range(4):
        wheel_torque[k] = drive - max_brake * braking * math.tanh(omega[k] / 0.5)
        ctrl[index[DRIVE + k]] = drive
        # Brakes as dry friction on the spin joints: they hold the vehicle at rest without chatter.
        frictionloss[index[SPIN + k]] = max_brake * braking + 1.0
    rate = constants[STEER_RATE] * constants[DT]
    steer[0] += min(max(steering * constants[MAX_STEER] - steer[0], -rate), rate)
    left, right = ackermann(steer[0], constants[WHEELBASE], constants[TRACK])
    ctrl[index[STEER]], ctrl[index[STEER + 1]] = left, right
    qfrc[:] = 0.0
    for k in range(4):
        compression = qpos[index[SUSP_QPOS + k]] - susp_ref[k]
        qfrc[index[SUSP_DOF + k]] = -k3[k] * compression**3
    xfrc[:, :] = 0.0
    speed = math.sqrt(qvel[0] * qvel[0] + qvel[1] * qvel[1] + qvel[2] * qvel[2])
    for i in range(3):
        xfrc[index[CHASSIS], i] = -constants[DRAG] * speed * qvel[i]
    return state[0] != gear


@numba.njit(cache=True)
def wheel_states(xpos, xmat, xipos, cvel, subtree_com, rootid, wheels, centres, axes, linvel, angvel):
    """Each wheel's centre, spin axis (its body's y), linear velocity at its centre of mass and angular
    velocity, world frame, into the (4, 3) outputs."""
    for k in range(4):
        b = wheels[k]
        root = rootid[b]
        for i in range(3):
            centres[k, i] = xpos[b, i]
            axes[k, i] = xmat[b, 3 * i + 1]
            angvel[k, i] = cvel[b, i]
        # The com-based velocity moved from the root subtree's centre of mass to the body's.
        dx = xipos[b, 0] - subtree_com[root, 0]
        dy = xipos[b, 1] - subtree_com[root, 1]
        dz = xipos[b, 2] - subtree_com[root, 2]
        wx, wy, wz = cvel[b, 0], cvel[b, 1], cvel[b, 2]
        linvel[k, 0] = cvel[b, 3] - (dy * wz - dz * wy)
        linvel[k, 1] = cvel[b, 4] - (dz * wx - dx * wz)
        linvel[k, 2] = cvel[b, 5] - (dx * wy - dy * wx)


@numba.njit(cache=True)
def after_step1(
    xpos, xmat, xipos, cvel, subtree_com, rootid, wheels, kinematics, rigid, omega, mu, table, xe, ye,
    deflection, slip, ground, heights, xfrc, force_sum, normal_sum,
):  # fmt: skip
    """Everything between `mj_step1` and `mj_step2`: the wheels' states into `kinematics` (centres,
    axes, linear and angular velocities; `wheel_states`) and, on `rigid` ground, the tyres' forces into
    ``xfrc_applied``, the tread state (`xe`, `ye`), deflections and slips updated in place and the
    sample's force and normal-force sums grown. `ground`: dt, the height grid's size and spacing."""
    centres, axes, linvel, angvel = kinematics[0], kinematics[1], kinematics[2], kinematics[3]
    wheel_states(xpos, xmat, xipos, cvel, subtree_com, rootid, wheels, centres, axes, linvel, angvel)
    if not rigid:
        return
    force, torque, fz, _, d, s, xo, yo = _step(
        centres, axes, linvel, angvel, omega, mu, table, xe, ye, ground[0], heights, ground[1], ground[2]
    )
    for k in range(4):
        b = wheels[k]
        for i in range(3):
            xfrc[b, i] = force[k, i]
            xfrc[b, 3 + i] = torque[k, i]
            force_sum[k, i] += force[k, i]
        normal_sum[k] += fz[k]
        xe[k], ye[k], deflection[k] = xo[k], yo[k], d[k]
        slip[k, 0], slip[k, 1] = s[k, 0], s[k, 1]


@numba.njit(cache=True)
def rigid_steps(
    n, step1, step2, model, data, command, steer, state, tables, lengths, shafts, qpos, qvel, ctrl, qfrc, xfrc,
    frictionloss, index, constants, susp_ref, k3, omega, wheel_torque, armature, mean_shaft, gear_armature,
    xpos, xmat, xipos, cvel, subtree_com, rootid, wheels, kinematics, mu, table, xe, ye, deflection, slip,
    ground, heights, force_sum, normal_sum,
):  # fmt: skip
    """`n` powered physics steps on rigid ground in one call: `controls`, the engaged gear's armature on
    the mean shaft when it shifted, MuJoCo's `mj_step1` (`step1`, a ctypes function of the model and
    data addresses), `after_step1`, `mj_step2`: the per-step sequence of `VehicleSim._substep`."""
    for _ in range(n):
        if controls(command, True, steer, state, tables, lengths, shafts, qpos, qvel, ctrl, qfrc, xfrc,
                    frictionloss, index, constants, susp_ref, k3, omega, wheel_torque):  # fmt: skip
            armature[mean_shaft] = gear_armature[int(state[0])]
        step1(model, data)
        after_step1(xpos, xmat, xipos, cvel, subtree_com, rootid, wheels, kinematics, True, omega, mu, table,
                    xe, ye, deflection, slip, ground, heights, xfrc, force_sum, normal_sum)  # fmt: skip
        step2(model, data)


def mujoco_steps() -> tuple[Any, Any] | None:
    """MuJoCo's `mj_step1` and `mj_step2` as ctypes functions of (model, data) addresses, from the
    library the `mujoco` package loaded; None where it cannot be found (then the steps stay in Python)."""
    import mujoco

    found = sorted(Path(mujoco.__file__).parent.glob("libmujoco.so*"))
    if not found:
        return None
    library = ctypes.CDLL(str(found[-1]))
    functions = []
    for name in ("mj_step1", "mj_step2"):
        function = getattr(library, name)
        function.argtypes, function.restype = [ctypes.c_uint64, ctypes.c_uint64], None
        functions.append(function)
    return functions[0], functions[1]


MUJOCO_STEPS = mujoco_steps()


def rigid_step_args(sim: Any, steps: tuple[Any, Any], command: np.ndarray) -> tuple[Any, ...]:
    """`rigid_steps`' arguments after `n` for a `plugins.vehicle.backend.VehicleSim` `sim` (looked up
    per call: the tyres' and driveline's arrays are replaced on reset)."""
    line, tyres, v = sim.driveline, sim.tyres, sim.views
    return (
        *steps, sim.model._address, sim.data._address, command, sim.steer, line.state, line.tables,
        line.lengths, line.constants, v.qpos, v.qvel, v.ctrl, v.qfrc_applied, v.xfrc_applied,
        v.dof_frictionloss, sim.kernel_index, sim.kernel_constants, sim.susp_ref, sim.k3, sim.omega,
        sim.wheel_torque, sim.model.dof_armature, sim.mean_shaft, sim.gear_armature, v.xpos, v.xmat, v.xipos,
        v.cvel, v.subtree_com, v.body_rootid, sim.kernel_wheels, sim.kinematics, sim.mu_scale, tyres.table,
        tyres.xe, tyres.ye, tyres.deflection, tyres.slip, sim.kernel_ground, tyres.ground.heights,
        sim.force_sum, sim.normal_sum,
    )  # fmt: skip


@numba.njit(cache=True)
def ground_frames(axes, frames):
    """Each wheel's heading on level ground (spin axis × ẑ, normalized) and its left (ẑ × heading) into
    ``frames[:, 0]`` and ``frames[:, 1]``."""
    for k in range(4):
        fx, fy = axes[k, 1], -axes[k, 0]
        norm = math.sqrt(fx * fx + fy * fy)
        frames[k, 0, 0], frames[k, 0, 1] = fx / norm, fy / norm
        frames[k, 1, 0], frames[k, 1, 1] = -frames[k, 0, 1], frames[k, 0, 0]


@numba.njit(cache=True)
def wheel_signals(
    xpos, xmat, xipos, cvel, subtree_com, rootid, wheels, qvel, qpos, spin_dofs, susp_qpos, radius,
    normal_sum, force_sum, count, sinkage_max, wheel_torque, out,
):  # fmt: skip
    """The nine signals of each wheel (`plugins.vehicle.signals`' order: normal force, spin, slip,
    slip angle, sinkage, longitudinal and lateral force, drive torque, suspension travel) into `out`
    (4 x 9). Forces are the sample's means (`count` physics steps); the slip's rolling radius is
    `radius` per wheel; the heading is level (spin axis × ẑ)."""
    kin = np.zeros((4, 4, 3))
    wheel_states(xpos, xmat, xipos, cvel, subtree_com, rootid, wheels, kin[0], kin[1], kin[2], kin[3])
    frames = np.zeros((4, 3, 3))
    ground_frames(kin[1], frames)
    n = max(count, 1)
    for k in range(4):
        f, left, v = frames[k, 0], frames[k, 1], kin[2, k]
        vx = v[0] * f[0] + v[1] * f[1] + v[2] * f[2]
        vy = v[0] * left[0] + v[1] * left[1] + v[2] * left[2]
        omega = qvel[spin_dofs[k]]
        roll_speed = omega * radius[k]
        fx, fy, fz = force_sum[k, 0] / n, force_sum[k, 1] / n, force_sum[k, 2] / n
        out[9 * k + 0] = normal_sum[k] / n
        out[9 * k + 1] = omega
        out[9 * k + 2] = (roll_speed - vx) / max(max(abs(vx), abs(roll_speed)), 0.5)
        out[9 * k + 3] = math.atan2(vy, abs(vx) + 1e-3)
        out[9 * k + 4] = sinkage_max[k]
        out[9 * k + 5] = fx * f[0] + fy * f[1] + fz * f[2]
        out[9 * k + 6] = fx * left[0] + fy * left[1] + fz * left[2]
        out[9 * k + 7] = wheel_torque[k]
        out[9 * k + 8] = qpos[susp_qpos[k]]


class Views:
    """The MuJoCo arrays the compiled step reads and writes, looked up once (they alias the model's and
    the data's buffers, which never move)."""

    def __init__(self, model: Any, data: Any) -> None:
        for name in ("qpos", "qvel", "ctrl", "qfrc_applied", "xfrc_applied", "xpos", "xquat", "xmat", "xipos",
                     "cvel", "subtree_com"):  # fmt: skip
            setattr(self, name, getattr(data, name))
        self.dof_frictionloss = model.dof_frictionloss
        self.body_rootid = model.body_rootid

    def __getattr__(self, name: str) -> Any:  # for mypy: the attributes set above
        raise AttributeError(name)
