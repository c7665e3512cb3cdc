"""`abstractor run` end to end at the smoke profiles of the tracked-vehicle specs (CI runs both)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.env.transfer import battery_shield, transfer_dir
from abstractor.errors import UsageError
from abstractor.spec import load_spec
from plugins.shields.fk_clearance import FkBoxClearance
from plugins.shields.fk_clearance_params import FkBoxClearanceParams
from plugins.tracked.arm import LOWER, UPPER
from tests.conftest import ROOT
from tests.test_export import export_and_check


def run_smoke(spec_name: str, runs: str) -> str:
    spec = ROOT / "specs" / spec_name
    result = CliRunner().invoke(app, ["run", str(spec), "-p", "smoke", "--runs-dir", runs])
    assert result.exit_code == 0, result.output
    return result.stdout


def test_tracked_vehicle_smoke_run(tmp_path: Path) -> None:
    output = run_smoke("tracked_vehicle.yaml", str(tmp_path))
    assert "closed-loop transfer, goals" in output and "closed-loop transfer, figure8" in output
    spec = load_spec(ROOT / "specs" / "tracked_vehicle.yaml", "smoke")
    transfer = json.loads((transfer_dir(spec, tmp_path) / "transfer.json").read_text())
    goals, figure8 = transfer["batteries"]["goals"], transfer["batteries"]["figure8"]
    assert len(goals["episodes"]) == 2 and goals["summary"]["flat"]["goals"] == 2
    assert len(figure8["episodes"]) == 1
    for episode in goals["episodes"]:
        # Closest approach and final distance: from the simulator's recorded path to the goal, computed here.
        (goal,) = episode["goals"]
        own = np.hypot(*(np.array(episode["path"]) - goal).T)
        assert episode["closest_approach"] == pytest.approx(own.min(), abs=1e-3)
        assert episode["final_distance"] == pytest.approx(own[-1], abs=1e-3)
        assert len(episode["path"]) == episode["steps"] + 1
    page = next(tmp_path.glob("tracked_vehicle/report-*/report.html")).read_text()
    assert "transfer_goals_paths.png" in page and "transfer_figure8_paths.png" in page
    # The constant-command probes of the trained NRD against the simulator.
    probe = ["probe", str(ROOT / "specs" / "tracked_vehicle.yaml"), "-p", "smoke", "--runs", str(tmp_path),
             "--levels", "1", "--seconds", "1"]  # fmt: skip
    done = CliRunner().invoke(app, probe)
    assert done.exit_code == 0, done.output
    (path,) = tmp_path.glob("tracked_vehicle/probe-*/probe.json")
    probes = json.loads(path.read_text())["probes"]
    assert {p["start"] for p in probes} == {"rest", "moving"}
    assert any(p["label"] == "throttle=1, braking=1" for p in probes)  # both pedals pressed together
    bad = CliRunner().invoke(app, [*probe, "--regime", "nowhere"])
    assert bad.exit_code == 2 and "unknown regime 'nowhere'" in bad.output
    # The policy and the NRD as ONNX, checked in onnxruntime (abstractor export runs --check itself).
    checked = export_and_check(ROOT / "specs" / "tracked_vehicle.yaml", tmp_path, tmp_path / "export")
    assert "FAIL" not in checked and "all fields agree" in checked


def test_arm_smoke_run(tmp_path: Path) -> None:
    output = run_smoke("arm.yaml", str(tmp_path))
    assert "closed-loop transfer, goals" in output and "closed-loop transfer, goals_hold" in output
    spec = load_spec(ROOT / "specs" / "arm.yaml", "smoke")
    transfer = json.loads((transfer_dir(spec, tmp_path) / "transfer.json").read_text())
    # The same policy on the same goals under the spec's rejection rule (project) and the paper's (hold).
    assert list(transfer["batteries"]) == ["goals", "goals_hold"]
    assert transfer["summary"] == transfer["batteries"]["goals"]["summary"]  # the first battery
    for name, fallback in (("goals", "project"), ("goals_hold", "hold")):
        battery = transfer["batteries"][name]
        assert len(battery["episodes"]) == 3
        row = battery["summary"]["reach"]
        # Contacts are MuJoCo's own count (the backend's arm.contacts signal), not only the shield's.
        assert {"goals", "successes", "success_rate", "contacts", "limit_violations"} <= set(row)
        assert {"rejections", "median_closest_distance", "median_time_to_success_s"} <= set(row)
        assert row["goals"] == 3
        assert battery["shield"]["plugin"] == "fk_box_clearance"
        assert battery["shield"]["params"]["fallback"] == fallback
    goals = [[e["goal"] for e in transfer["batteries"][name]["episodes"]] for name in ("goals", "goals_hold")]
    assert goals[0] == goals[1]
    # The incremental setpoint processing in the manifest reproduces the task's (before the shield).
    checked = export_and_check(ROOT / "specs" / "arm.yaml", tmp_path, tmp_path / "export")
    assert "FAIL" not in checked and "all fields agree" in checked
    manifest = json.loads((tmp_path / "export" / "manifest.json").read_text())
    assert manifest["policy"]["action_processing"]["mode"] == "incremental"
    assert manifest["policy"]["action_processing"]["shield"] == "fk_box_clearance"


def test_a_batterys_shield_overrides_change_the_shield_it_runs_with() -> None:
    spec = load_spec(ROOT / "specs" / "arm.yaml", "smoke")
    own, held = battery_shield(spec, "goals", {}), battery_shield(spec, "goals_hold", {"fallback": "hold"})
    assert isinstance(own, FkBoxClearance) and isinstance(held, FkBoxClearance)
    assert isinstance(own.params, FkBoxClearanceParams) and isinstance(held.params, FkBoxClearanceParams)
    assert own.params.fallback == "project" and held.params.fallback == "hold"
    assert own.params.model_dump(exclude={"fallback"}) == held.params.model_dump(exclude={"fallback"})
    # The rejection rule at work: on the same proposals the same rows are rejected; `hold` keeps the
    # current setpoint there, `project` moves some of them along the obstacle.
    rng = np.random.default_rng(3)
    low, high = torch.tensor(LOWER), torch.tensor(UPPER)
    current = low + torch.tensor(rng.uniform(size=(400, 4))) * (high - low)
    current = current[own.clearance(current) >= own.params.margin]
    proposed = current + torch.tensor(rng.normal(scale=0.5, size=current.shape))
    (projected, rejected), (kept, also) = own.filter(current, proposed), held.filter(current, proposed)
    assert torch.equal(rejected, also) and int(rejected.sum()) >= 10
    assert torch.equal(kept[rejected], current[rejected])
    assert ((projected[rejected] - current[rejected]).abs() > 1e-9).any(dim=1).sum() > 0
    # A bad override is a sentence naming the battery and the field, not a traceback.
    with pytest.raises(UsageError, match=r"battery 'goals_hold'.*fallback: Input should be 'hold'"):
        battery_shield(spec, "goals_hold", {"fallback": "teleport"})
    with pytest.raises(UsageError, match=r"battery 'x'.*fallbak: Extra inputs are not permitted"):
        battery_shield(spec, "x", {"fallbak": "hold"})
    with pytest.raises(UsageError, match="has no shield section"):
        battery_shield(spec.model_copy(update={"shield": None}), "goals_hold", {"fallback": "hold"})
