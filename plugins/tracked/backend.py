"""Backend `mujoco.tracked`: an M113-class tracked vehicle with a 4-DOF arm on flat ground.

Two regime modes, two simulators: in "drive" (`plugins.tracked.drive.DriveSim`) the vehicle
skid-steers on its road-wheel track model and the arm is fixed at HOME; in "reach"
(`plugins.tracked.reach.ReachSim`) the vehicle is fixed at its ride height and the arm tracks joint
targets through PD position actuators, a step ending the episode at the first penetrating arm contact
or a joint at its limit. Every step reports unstable on a non-finite or huge state or a rollover
(`plugins.tracked.sim.TrackedSim`).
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
    version = "6"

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
