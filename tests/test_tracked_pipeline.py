"""`abstractor run` end to end at the smoke profiles of the tracked-vehicle specs (CI runs both)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.env.transfer import transfer_dir
from abstractor.spec import load_spec
from tests.conftest import ROOT


def run_smoke(spec_name: str, runs: str) -> str:
    spec = ROOT / "specs" / spec_name
    result = CliRunner().invoke(app, ["run", str(spec), "-p", "smoke", "--runs-dir", runs])
    assert result.exit_code == 0, result.output
    return result.stdout


def test_tracked_vehicle_smoke_run(tmp_path: pytest.TempPathFactory) -> None:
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
    # The constant-command probe of the trained NRD against the simulator.
    probe = [sys.executable, str(ROOT / "scripts" / "probe_commands.py"), str(ROOT / "specs" / "tracked_vehicle.yaml"),
             "-p", "smoke", "--runs-dir", str(tmp_path), "--seconds", "1"]  # fmt: skip
    done = subprocess.run([*probe, "--probe", "steering=1,throttle=0.6,braking=1"], capture_output=True, text=True,
                          env={**os.environ, "COLUMNS": "120"}, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "simulator" in done.stdout and "NRD" in done.stdout and "pose at the end" in done.stdout
    for channel in ("vx", "vy", "wz"):
        assert f"│ {channel} " in done.stdout
    bad = subprocess.run([*probe, "--probe", "gas=1"], capture_output=True, text=True, check=False)
    assert bad.returncode != 0 and "expected name=value" in bad.stdout + bad.stderr


def test_arm_smoke_run(tmp_path: pytest.TempPathFactory) -> None:
    output = run_smoke("arm.yaml", str(tmp_path))
    assert "closed-loop transfer" in output
    spec = load_spec(ROOT / "specs" / "arm.yaml", "smoke")
    transfer = json.loads((transfer_dir(spec, tmp_path) / "transfer.json").read_text())
    battery = next(iter(transfer["batteries"].values()))
    assert len(battery["episodes"]) == 3
    row = battery["summary"]["reach"]
    # Contacts are MuJoCo's own count (the backend's arm.contacts signal), not only the shield's.
    assert {"goals", "successes", "contacts", "limit_violations"} <= set(row)
    assert row["goals"] == 3
