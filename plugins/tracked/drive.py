"""`DriveSim`: the tracked vehicle driving, its arm fixed at HOME (the `drive` mode of `mujoco.tracked`).

The vehicle skid-steers on its road-wheel track model (see `plugins.tracked.mjcf`: five suspended road
wheels per side, coupled into one belt, with a track-ground shear law applied per physics step).

Driveline (Chrono's SimpleTrackDriveline with a power-limited engine map): per physics step each
sprocket gets T = throttle · min(T_max, P_side / |ω_sprocket|), faded out at the governor speed
(`M113.side_drive_torque`); steering s > 0 turns left: the inner (left) sprocket torque is scaled by
(1 − |s|) and, for |s| > 0.5, the inner track is also braked with 2·(|s| − 0.5) of the maximum brake
torque. The brake pedal brakes both sprockets with up to 10 000 N·m each. Brakes are dry friction on
the road-wheel spin joints (MuJoCo frictionloss, which holds the vehicle at rest without chatter);
rolling resistance (load-proportional, smoothed Coulomb) and aerodynamic drag are applied forces.
"""

from __future__ import annotations

import numpy as np

from plugins.tracked import arm, mjcf
from plugins.tracked.m113 import G
from plugins.tracked.signals import N_DRIVER
from plugins.tracked.sim import TrackedSim


class DriveSim(TrackedSim):
    """The vehicle on its tracks under the driver's commands; the arm's commands are ignored."""

    def _mode_ids(self) -> None:
        m, mj = self.model, self.mj
        obj = mj.mjtObj
        names = [name[6:] for _, name, _, _ in mjcf.wheel_positions(self.spec)]
        spin = [mj.mj_name2id(m, obj.mjOBJ_JOINT, f"spin_{n}") for n in names]
        susp = [mj.mj_name2id(m, obj.mjOBJ_JOINT, f"susp_{n}") for n in names]
        self.spin_dofs = m.jnt_dofadr[spin]
        self.susp_dofs = m.jnt_dofadr[susp]
        self.susp_qpos = m.jnt_qposadr[susp]
        self.wheel_bodies = np.array(
            [mj.mj_name2id(m, obj.mjOBJ_BODY, name) for _, name, _, _ in mjcf.wheel_positions(self.spec)]
        )
        treads = [mj.mj_name2id(m, obj.mjOBJ_GEOM, f"tread_{n}") for n in names]
        self.tread_of_geom = np.full(m.ngeom, -1)
        self.tread_of_geom[treads] = np.arange(len(treads))
        self.normal = np.zeros(len(treads))
        # Side means of the wheel speeds, and sprocket torques to road-wheel torques (belt ratio,
        # spread over the side's five wheels).
        sides = np.repeat(np.eye(2), mjcf.WHEELS_PER_SIDE, axis=0)
        self.side_mean = sides.T / mjcf.WHEELS_PER_SIDE
        self.per_wheel = sides * self.spec.belt_ratio / mjcf.WHEELS_PER_SIDE
        # Side of every degree of freedom: 0 left spin, 1 right spin, -1 anything else.
        self.dof_side = np.full(m.nv, -1)
        self.dof_side[self.spin_dofs] = np.repeat([0, 1], mjcf.WHEELS_PER_SIDE)

    def _prepare(self) -> None:
        self._set_springrefs()

    def _set_springrefs(self) -> None:
        """Springrefs that carry the static sprung load with every wheel at its design position."""
        m, d, spec = self.model, self.data, self.spec
        self.mj.mj_forward(m, d)
        total = m.body_subtreemass[self.chassis]
        com_total = d.subtree_com[self.chassis] * total
        wheel_mass = m.body_mass[self.wheel_bodies]
        sprung = total - wheel_mass.sum()
        com = (com_total - wheel_mass @ d.xipos[self.wheel_bodies]) / sprung - d.xpos[self.chassis]
        xy = d.xpos[self.wheel_bodies, :2] - d.xpos[self.chassis, :2]
        loads = mjcf.level_loads(xy[:, 0], xy[:, 1], sprung * G, (float(com[0]), float(com[1])))
        self.springref = -loads / spec.wheel_rate
        m.qpos_spring[self.susp_qpos] = self.springref
        self.wheel_weight = wheel_mass * G

    def _rest(self) -> None:
        self.normal = np.zeros(len(self.wheel_bodies))

    def _ramp(self, scale: float) -> None:
        # The spring preload follows the weight: no bounce.
        self.model.qpos_spring[self.susp_qpos] = self.springref * scale

    def _substep(self, command: np.ndarray, powered: bool) -> None:
        self._drive_substep(command[:N_DRIVER], powered)

    def _mode_signals(self) -> tuple[np.ndarray, ...]:
        omega = self.side_mean @ self.data.qvel[self.spin_dofs] * self.spec.belt_ratio
        torque = self.torque_sum / max(self.torque_count, 1)
        return omega, torque, arm.HOME, np.zeros(4), np.zeros(4)

    def _side_torques(
        self, command: np.ndarray, omega: np.ndarray, powered: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """(drive, brake) torque magnitudes per sprocket (left, right) in N·m, the skid-steer driveline.

        Args:
            command: (steering, throttle, braking).
            omega: Sprocket speeds (rad/s). Shape: (2,).
        """
        steering, throttle, braking = (float(c) for c in command)
        spec = self.spec
        drive = [spec.side_drive_torque(throttle, float(w)) if powered else 0.0 for w in omega]
        brake = [braking * spec.max_brake_torque] * 2
        if steering != 0.0:
            inner = 0 if steering > 0 else 1  # turning left, the left track is the inner one
            drive[inner] *= 1.0 - abs(steering)
            steer_brake = min(max(2.0 * (abs(steering) - 0.5), 0.0), 1.0) * spec.max_brake_torque
            brake[inner] = max(brake[inner], steer_brake)
        return np.array(drive), np.array(brake)

    def _drive_substep(self, command: np.ndarray, powered: bool) -> None:
        m, d, spec, mj = self.model, self.data, self.spec, self.mj
        omega_wheel = d.qvel[self.spin_dofs]
        omega = self.side_mean @ omega_wheel * spec.belt_ratio
        drive, brake = self._side_torques(command, omega, powered)
        # The brake is dry friction, part of the constraints mj_step1 builds.
        m.dof_frictionloss[self.spin_dofs] = self.per_wheel @ brake
        mj.mj_step1(m, d)
        compression = d.qpos[self.susp_qpos] - self.springref
        load = np.maximum(compression * spec.wheel_rate, 0.0) + self.wheel_weight
        rolling = spec.rolling_resistance * load * spec.contact_radius * np.tanh(omega_wheel / 0.5)
        d.qfrc_applied[self.spin_dofs] = self.per_wheel @ drive - rolling
        d.xfrc_applied[self.wheel_bodies] = self._track_forces(omega_wheel)
        v = d.qvel[0:3]
        d.xfrc_applied[self.chassis, 0:3] = -0.5 * spec.air_density * spec.drag_area * np.linalg.norm(v) * v
        mj.mj_step2(m, d)
        self.normal = self._normal_forces()
        self.torque_sum += drive
        if brake.any():
            self.torque_sum += self._brake_torques() / spec.belt_ratio
        self.torque_count += 1

    def _track_forces(self, omega_wheel: np.ndarray) -> np.ndarray:
        """Track-ground shear force and its moment on each road wheel, at the wheel's COM. Shape: (10, 6).

        The contact point is the lowest point of the wheel's mid-plane circle; its velocity comes from
        the wheel's com-based velocity (MuJoCo's cvel, about the chassis subtree COM).
        """
        d, spec, w = self.data, self.spec, self.wheel_bodies
        centre = d.xipos[w]
        axis = d.xmat[w][:, [1, 4, 7]]
        down = axis[:, 2:3] * axis
        down[:, 2] -= 1.0
        down *= spec.contact_radius / np.sqrt((down * down).sum(axis=1, keepdims=True))
        spin, linear = d.cvel[w, :3], d.cvel[w, 3:]
        ground = linear + _cross(spin, centre - d.subtree_com[self.chassis])
        slip = ground + _cross(spin, down)
        slip[:, 2] = 0.0
        speed = np.maximum(np.hypot(ground[:, 0], ground[:, 1]), np.abs(omega_wheel) * spec.contact_radius)
        force = spec.shear_force(self.normal, slip, speed)
        return np.concatenate([force, _cross(down, force)], axis=1)

    def _normal_forces(self) -> np.ndarray:
        """Ground normal force on each road wheel in the last physics step (N). Shape: (10,)."""
        d = self.data
        n = d.ncon
        if n == 0:
            return np.zeros(len(self.wheel_bodies))
        wheel = self.tread_of_geom[d.contact.geom[:n]].max(axis=1)
        address = d.contact.efc_address[:n]
        use = (wheel >= 0) & (address >= 0)
        return np.bincount(wheel[use], weights=d.efc_force[address[use]], minlength=len(self.wheel_bodies))

    def _brake_torques(self) -> np.ndarray:
        """Dry-friction (brake) torque on each side's road wheels in the last physics step (N·m). Shape: (2,)."""
        d = self.data
        rows = d.efc_type[: d.nefc] == self.mj.mjtConstraint.mjCNSTR_FRICTION_DOF
        if not rows.any():
            return np.zeros(2)
        sides = self.dof_side[d.efc_id[: d.nefc][rows]]
        forces = d.efc_force[: d.nefc][rows]
        return np.array([forces[sides == 0].sum(), forces[sides == 1].sum()])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (n, 3) arrays (np.cross is several times slower on small arrays)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )
