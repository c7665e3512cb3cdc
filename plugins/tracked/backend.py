"""Backend `mujoco.tracked`: an M113-class tracked vehicle with a 4-DOF arm on flat ground.

Two regime modes. In "drive" the vehicle skid-steers on its road-wheel track model (see
`plugins.tracked.mjcf`: five suspended road wheels per side, coupled into one belt, with a
track-ground shear law applied per physics step) and the arm is fixed at HOME; in "reach" the vehicle
is fixed at its ride height and the arm tracks joint targets through PD position actuators
(τ = clip(KP·(q_cmd − q) − KD·q̇, ±TORQUE_LIMIT), the damping integrated implicitly). A reach step
ends the episode (terminated) at the first penetrating contact of an arm geom or when a joint comes
within 1e-3 rad of its limit; every step reports unstable on a non-finite or huge state or a rollover.

Driveline (Chrono's SimpleTrackDriveline with a power-limited engine map): per physics step each
sprocket gets T = throttle · min(T_max, P_side / |ω_sprocket|), faded out at the governor speed
(`M113.side_drive_torque`); steering s > 0 turns left: the inner (left) sprocket torque is scaled by
(1 − |s|) and, for |s| > 0.5, the inner track is also braked with 2·(|s| − 0.5) of the maximum brake
torque. The brake pedal brakes both sprockets with up to 10 000 N·m each. Brakes are dry friction on
the road-wheel spin joints (MuJoCo frictionloss, which holds the vehicle at rest without chatter);
rolling resistance (load-proportional, smoothed Coulomb) and aerodynamic drag are applied forces.
"""

from __future__ import annotations

from dataclasses import asdict

from pydantic import BaseModel

from abstractor.contracts.backend import Backend, SignalCatalog, StepInfo  # noqa: F401 - StepInfo re-exported
from abstractor.contracts.mujoco_sim import mujoco_fingerprint
from abstractor.registry import backends
from plugins.tracked import mjcf
from plugins.tracked.drive import DriveSim
from plugins.tracked.m113 import M113
from plugins.tracked.params import TrackedParams, TrackedRegime
from plugins.tracked.reach import ReachSim
from plugins.tracked.signals import CATALOG, COMMANDS  # noqa: F401 - COMMANDS re-exported
from plugins.tracked.sim import TrackedSim


@backends.register("mujoco.tracked", params=TrackedParams)
class TrackedBackend(Backend):
    """M113-class skid-steered tracked vehicle with a 4-DOF arm, in MuJoCo on flat ground: a `DriveSim`
    (`plugins.tracked.drive`) or a `ReachSim` (`plugins.tracked.reach`) per regime mode."""

    regime_params = TrackedRegime
    version = "3"

    def catalog(self) -> SignalCatalog:
        return CATALOG

    def fingerprint(self, regime: BaseModel) -> str:
        assert isinstance(regime, TrackedRegime) and isinstance(self.params, TrackedParams)
        physics = {
            "params": self.params.model_dump(),
            "regime": regime.model_dump(),
            "vehicle": asdict(M113()),
        }
        return mujoco_fingerprint(mjcf.tracked_xml(M113(), regime.mode, self.params.physics_dt), physics)

    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> TrackedSim:
        assert isinstance(regime, TrackedRegime) and isinstance(self.params, TrackedParams)
        simulator = DriveSim if regime.mode == "drive" else ReachSim
        return simulator(self.params, regime, seed, sample_dt)
