"""The one-step error in the trajectory output's units (the paper's arm end-effector RMSE), checked by hand."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.evaluate import one_step_derived_rmse
from abstractor.dynamics.train import train_dir
from abstractor.registry import NoParams
from abstractor.spec import load_spec
from abstractor.stages import ensure_prepared
from tests.conftest import ROOT

SPEC = ROOT / "specs" / "hmmwv.yaml"


class StandStill(DynamicsModel):
    """Predicts a zero normalized residual everywhere: the next state is the state plus the mean delta."""

    def __init__(self, n_state: int, n_action: int, n_context: int) -> None:
        super().__init__(NoParams(), n_state, n_action, n_context)

    @property
    def context_length(self) -> int:
        return 8

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return torch.zeros(*tokens.shape[:2], self.n_state)


def test_one_step_pose_rmse_by_hand(hmmwv_smoke_run: tuple[Path, str]) -> None:
    runs, _ = hmmwv_smoke_run
    spec = load_spec(SPEC, "smoke")
    prep = ensure_prepared(spec, runs, train_dir(spec, runs))
    p = prep.projection
    model = StandStill(p.n_state, p.n_action, p.n_context)
    got = one_step_derived_rmse(spec, model, p, prep.normalization, prep.eval_episodes)
    assert set(got) == set(prep.eval_episodes) and all(v > 0 for v in got.values())
    vx, vy, wz = (p.state_names.index(n) for n in ("vx", "vy", "wz"))
    mean = prep.normalization.arrays()["delta_mean"].astype(
        np.float64
    )  # the float32 statistics the model uses
    dt = spec.sample_dt
    for regime, ep in prep.eval_episodes.items():
        errors = []
        for k in range(len(ep.ids)):
            z = ep.z[k, : int(ep.length[k])].double().numpy()
            pose = np.zeros((len(z), 3))  # planar_pose from zeros along the recorded states
            for t in range(len(z)):
                prev = pose[t - 1] if t else np.zeros(3)
                yaw = prev[2] + dt * z[t, wz]
                pose[t] = [prev[0] + dt * (np.cos(yaw) * z[t, vx] - np.sin(yaw) * z[t, vy]),
                           prev[1] + dt * (np.sin(yaw) * z[t, vx] + np.cos(yaw) * z[t, vy]), yaw]  # fmt: skip
            for start in range(0, len(z) - 8, 8):
                for t in range(start, start + 8):
                    nxt = z[t] + mean  # the model's next state
                    yaw = pose[t, 2] + dt * nxt[wz]
                    x = pose[t, 0] + dt * (np.cos(yaw) * nxt[vx] - np.sin(yaw) * nxt[vy])
                    y = pose[t, 1] + dt * (np.sin(yaw) * nxt[vx] + np.cos(yaw) * nxt[vy])
                    errors.append((x - pose[t + 1, 0]) ** 2 + (y - pose[t + 1, 1]) ** 2)
        assert got[regime] == pytest.approx(np.sqrt(np.mean(errors)), rel=1e-9, abs=0)


def test_evaluate_prints_and_writes_it(hmmwv_smoke_run: tuple[Path, str], tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    args = ["evaluate", str(SPEC), "-p", "smoke", "--runs-dir", str(hmmwv_smoke_run[0]), "--json", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "one-step pose position RMSE (teacher-forced): flat" in " ".join(result.output.split())
    rows = json.loads(out.read_text())["results"]["the spec's evaluation episodes"]
    assert all(0 < row["one_step_position_rmse"] < 0.1 for row in rows.values())
