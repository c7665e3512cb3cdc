"""`ReachSim`: the tracked vehicle's arm reaching, the vehicle fixed at its ride height (the `reach` mode
of `mujoco.tracked`).

The arm tracks joint targets through PD position actuators (τ = clip(KP·(q_cmd − q) − KD·q̇,
±TORQUE_LIMIT), the damping integrated implicitly). A step ends the episode (terminated) at the first
penetrating contact of an arm geom or when a joint comes within `LIMIT_MARGIN` of its limit.
"""

from __future__ import annotations

import numpy as np

from plugins.tracked import arm
from plugins.tracked.signals import N_DRIVER
from plugins.tracked.sim import TrackedSim

LIMIT_MARGIN = 1e-3  # rad: an arm joint this close to its limit ends the episode


class ReachSim(TrackedSim):
    """The arm under PD joint targets on the parked vehicle; the driver's commands are ignored."""

    def _mode_ids(self) -> None:
        m, mj = self.model, self.mj
        obj = mj.mjtObj
        joints = [mj.mj_name2id(m, obj.mjOBJ_JOINT, joint) for joint in arm.JOINTS]
        self.arm_qpos = m.jnt_qposadr[joints]
        self.arm_dofs = m.jnt_dofadr[joints]
        self.actuators = [mj.mj_name2id(m, obj.mjOBJ_ACTUATOR, f"pd_{joint}") for joint in arm.JOINTS]

    def _rest(self) -> None:
        self.data.qpos[self.arm_qpos] = arm.HOME

    def _substep(self, command: np.ndarray, powered: bool) -> None:
        self.data.ctrl[self.actuators] = command[N_DRIVER:]
        self.mj.mj_step(self.model, self.data)
        self._check_arm()

    def _mode_signals(self) -> tuple[np.ndarray, ...]:
        d = self.data
        return (
            np.zeros(2),
            np.zeros(2),
            d.qpos[self.arm_qpos],
            d.qvel[self.arm_dofs],
            d.actuator_force[self.actuators],
        )

    def _check_arm(self) -> None:
        """Count penetrating arm contacts and note the first contact and the first joint at a limit."""
        m, d, mj = self.model, self.data, self.mj
        if d.ncon:
            geoms = d.contact.geom[: d.ncon]
            hits = np.flatnonzero((d.contact.dist[: d.ncon] < 0) & self.is_arm_geom[geoms].any(axis=1))
            self.contacts = max(self.contacts, len(hits))
            if len(hits) and not self.first_contact:
                g1, g2 = geoms[hits[0]]
                name = lambda g: mj.mj_id2name(m, mj.mjtObj.mjOBJ_GEOM, int(g)) or f"geom{g}"  # noqa: E731
                self.first_contact = f"contact: {name(g1)}-{name(g2)}"
        if not self.first_limit:
            q = d.qpos[self.arm_qpos]
            near = (q <= arm.LOWER + LIMIT_MARGIN) | (q >= arm.UPPER - LIMIT_MARGIN)
            if near.any():
                self.first_limit = f"joint limit: {arm.JOINTS[int(np.flatnonzero(near)[0])]}"
