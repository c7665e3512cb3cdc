"""The reacher's plugins against abstractor's contract suites."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from abstractor_reacher.backend import COMMANDS

from abstractor.contracts.backend import SignalCatalog
from abstractor.testing import BackendContract, DerivedContract, ExcitationContract, TaskContract


class TestReacherBackend(BackendContract):
    plugin_name = "reacher.mujoco"
    params: ClassVar = {"random_start": True, "start_q1": 2.0}
    sample_dt = 0.02
    steps = 50


class TestReacherBackendZeroStart(BackendContract):
    plugin_name = "reacher.mujoco"
    params: ClassVar = {"random_start": False}
    sample_dt = 0.04


class TestReacherTorques(ExcitationContract):
    plugin_name = "reacher_torques"
    params: ClassVar = {"duration_s": 2.0}
    # The suite's generic catalog has no reacher motors: draw against the backend's own commands.
    commands: ClassVar[SignalCatalog] = COMMANDS
    sample_dt = 0.02


class TestReacherTorquesDoublets(TestReacherTorques):
    params: ClassVar = {"duration_s": 1.0, "families": ["doublets"], "max_ctrl": 1.0}


class TestReacherFk(DerivedContract):
    """The built-in `pinocchio_fk` on the reacher's generated MJCF."""

    plugin_name = "pinocchio_fk"
    params: ClassVar = {
        "model": "python://abstractor_reacher.model:reacher_xml",
        "points": {"tip": {"frame": "fingertip"}},
    }


class TestReacherReach(TaskContract):
    plugin_name = "reacher_reach"
    params: ClassVar = {"max_steps": 20, "goal_radius": [0.08, 0.15]}
    # The task runs in the reacher spec's environment: its simulator, started from recorded references.
    spec = Path(__file__).resolve().parents[1] / "specs" / "reacher.yaml"
    profile = "smoke"
