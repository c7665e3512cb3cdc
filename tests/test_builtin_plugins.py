"""Every built-in plugin passes its kind's contract suite (the suite is generated per plugin)."""

from __future__ import annotations

from typing import Any

from typer.testing import CliRunner

from abstractor import registry as reg
from abstractor.cli.main import app
from abstractor.testing import contract_for
from plugins.tracked.arm import LOWER, UPPER
from plugins.tracked.backend import COMMANDS as TRACKED_COMMANDS
from plugins.tracked.kinematics import MODEL, shield_params, task_params
from tests.conftest import ROOT
from tests.plugins.test_vehicle_maneuvers import DRIVER

BUILTINS = [info for kind in reg.KINDS for info in reg.registry(kind) if info.origin == "built-in"]


def in_spec(name: str, *overrides: str) -> dict[str, Any]:
    """Task and learner suites run in a shipped spec's smoke environment, the settling time shortened."""
    return {
        "spec": ROOT / "specs" / name,
        "profile": "smoke",
        "overrides": ("backend.params.settle_s=0.2", *overrides),
    }


# Plugins whose default params are too heavy for the contract run set lighter ones here; the task,
# shield and learner suites get the environment or setpoint bounds they run in.
TINY_PPO = {
    "iterations": 2,
    "num_steps_per_env": 4,
    "actor_hidden": [16],
    "critic_hidden": [16],
    "num_mini_batches": 1,
}
CONTRACT_SETTINGS: dict[str, dict[str, Any]] = {
    "vehicle_maneuvers": {"commands": DRIVER},
    "mujoco.vehicle": {"params": {"settle_s": 0.2}, "steps": 10},
    "mujoco.tracked": {"params": {"settle_s": 0.2}, "steps": 10},
    "tracked_maneuvers": {"commands": TRACKED_COMMANDS},
    "arm_targets": {"commands": TRACKED_COMMANDS},
    "trajectory_tracking": in_spec("hmmwv.yaml"),
    "planar_goal_reach": in_spec("tracked_vehicle.yaml", "task.params.reference_s=1.0"),
    "arm_reach": {**in_spec("arm.yaml"), "params": task_params()},
    "fk_box_clearance": {"params": shield_params(), "low": tuple(LOWER), "high": tuple(UPPER)},
    "pinocchio_fk": {
        "params": {"model": MODEL, "points": {"tool": {"frame": "end_effector", "offset": [0.18, 0, 0]}}}
    },
    "rsl_rl.ppo": {**in_spec("arm.yaml"), "train_params": TINY_PPO},
}

for _info in BUILTINS:
    _suite = contract_for(_info.kind)
    _name = "Test_" + _info.kind + "_" + _info.name.replace(".", "_")
    globals()[_name] = type(
        _name, (_suite,), {"plugin_name": _info.name, **CONTRACT_SETTINGS.get(_info.name, {})}
    )


def test_builtins_are_marked_built_in() -> None:
    for info in BUILTINS:
        assert info.obj.__module__.startswith("plugins"), info


def test_plugins_show_prints_a_backends_regime_params() -> None:
    result = CliRunner().invoke(app, ["plugins", "show", "mujoco.vehicle"])
    assert result.exit_code == 0, result.output
    params, regime, catalog = (result.output.index(title) for title in
                               ("params", "regime params (regimes.*.backend)", "signal catalog"))  # fmt: skip
    assert params < regime < catalog
    for name in ("terrain", "bump_amplitude", "soft_soil"):
        assert name in result.output[regime:catalog], name
    assert "settle_s" in result.output[params:regime] and "<class" not in result.output
