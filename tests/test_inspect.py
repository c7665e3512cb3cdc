"""`abstractor inspect` on the HMMWV smoke run's dataset, stage directories and run folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.data.reader import open_dataset
from abstractor.pipeline import stage_dirs
from abstractor.spec import load_spec
from tests.conftest import ROOT
from tests.test_runs_cli import refine_round

SPEC = ROOT / "specs" / "hmmwv.yaml"


def invoke(*args: object) -> object:
    return CliRunner().invoke(app, ["inspect", *(str(a) for a in args)], env={"COLUMNS": "200"})


@pytest.fixture
def smoke(hmmwv_smoke_run: tuple[Path, str]) -> dict[str, Path]:
    """The smoke run's stage directories (read only)."""
    return stage_dirs(load_spec(SPEC, "smoke"), hmmwv_smoke_run[0])


def test_inspect_dataset_tables_json_and_figures(smoke: dict[str, Path], tmp_path: Path) -> None:
    result = invoke(smoke["collect"], "--json", tmp_path / "data.json", "--plot", tmp_path / "figures")
    assert result.exit_code == 0, result.output
    out = result.output
    assert "episodes per regime and split" in out and "command-pair coverage" in out
    assert "driver.steering + driver.throttle" in out and "episode families" in out
    dataset = open_dataset(smoke["collect"] / "dataset.zarr")
    for regime in ("flat", "soft", "bumpy"):
        assert any(line.split("│")[1].strip() == regime for line in out.splitlines() if line.count("│") > 5)
    data = json.loads((tmp_path / "data.json").read_text())
    for regime in dataset.regimes:
        assert data["episodes"][regime] == {s: len(dataset.select(s, regime)) for s in ("train", "val")}
    assert data["discarded"] == {"bumpy": {}, "flat": {}, "soft": {}}
    # The steering + throttle pair, computed here from the episodes: steering more than 10 % of its
    # range [-1, 1] from 0, throttle more than 10 % of [0, 1] from 0.
    commands = np.concatenate([dataset.episode(r.id)[1] for r in dataset.episodes])
    steer, throttle = (
        commands[:, dataset.command_names.index(n)] for n in ("driver.steering", "driver.throttle")
    )
    both = float(np.mean((np.abs(steer) > 0.2) & (np.abs(throttle) > 0.1)))
    assert 0 < both < 1
    assert data["pairs_pressed"]["driver.steering + driver.throttle"] == pytest.approx(both)
    assert f"{100 * both:.3g}" in out
    assert data["commands"]["driver.throttle"]["max"] == pytest.approx(throttle.max())
    assert data["samples"] == len(commands)
    seconds = [(r.length - 1) * dataset.sample_dt for r in dataset.select(regime="flat")]
    assert data["durations_s"]["flat"]["max"] == pytest.approx(max(seconds))
    for name in ("coverage.png", "signals.png"):
        assert (tmp_path / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_inspect_stage_directories_and_the_run_folder(smoke: dict[str, Path], tmp_path: Path) -> None:
    result = invoke(smoke["train"], "--json", tmp_path / "nrd.json")
    assert result.exit_code == 0, result.output
    assert "selection.json" in result.output and "selected_score" in result.output
    assert "metrics.jsonl (2 lines)" in result.output and "epoch-0001.safetensors" in result.output
    nrd = json.loads((tmp_path / "nrd.json").read_text())
    assert nrd["metrics"]["selection"] == json.loads((smoke["train"] / "selection.json").read_text())
    last = (smoke["train"] / "metrics.jsonl").read_text().splitlines()[-1]
    assert nrd["metrics"]["last_epoch"] == json.loads(last)

    result = invoke(smoke["learn"], "--json", tmp_path / "policy.json")
    assert result.exit_code == 0, result.output
    assert "throughput.json" in result.output and "learner iterations logged: 2" in result.output
    policy = json.loads((tmp_path / "policy.json").read_text())
    assert policy["metrics"]["throughput"] == json.loads((smoke["learn"] / "throughput.json").read_text())

    result = invoke(smoke["transfer"], "--json", tmp_path / "transfer.json")
    assert result.exit_code == 0, result.output
    assert "transfer, references" in result.output and "inside the NRD" in result.output
    summary = json.loads((smoke["transfer"] / "transfer.json").read_text())["batteries"]["references"][
        "summary"
    ]
    shown = json.loads((tmp_path / "transfer.json").read_text())["metrics"]["batteries"]["references"]
    assert shown == summary

    result = invoke(smoke["train"].parent, "--json", tmp_path / "run.json")
    assert result.exit_code == 0, result.output
    stages = {d["stage"] for d in json.loads((tmp_path / "run.json").read_text())["stages"]}
    assert stages == {"data", "nrd", "policy", "transfer", "report", "recordings"}
    for path in smoke.values():
        assert path.name.split("-")[1] in result.output


def test_inspect_refine_rounds(hmmwv_smoke_run: tuple[Path, str], tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(hmmwv_smoke_run[0], runs, symlinks=True)
    refine, _ = refine_round(runs, "runs/hmmwv/nrd-1111111111111111/epoch-0001.safetensors")
    result = invoke(refine, "--json", tmp_path / "refine.json")
    assert result.exit_code == 0, result.output
    assert "refinement rounds (1)" in result.output and "flat median_xy_rmse" in result.output
    rounds = json.loads((tmp_path / "refine.json").read_text())["metrics"]["rounds"]
    record = json.loads((refine / "round-1" / "round.json").read_text())
    assert rounds[0]["flat median_xy_rmse"] == record["transfer"]["references"]["flat"]["median_xy_rmse"]


def test_inspect_errors_are_one_sentence(smoke: dict[str, Path], tmp_path: Path) -> None:
    incomplete = tmp_path / "data-0000000000000000"
    shutil.copytree(smoke["collect"], incomplete)
    meta = incomplete / "dataset.zarr" / "zarr.json"
    text = json.loads(meta.read_text())
    text["attributes"]["complete"] = False
    meta.write_text(json.dumps(text))
    (tmp_path / "note.txt").write_text("not a run\n")
    for args in (
        (tmp_path / "missing",),  # nothing there
        (tmp_path / "note.txt",),  # a file
        (smoke["train"].parent.parent,),  # a runs root, not a spec's folder
        (smoke["train"], "--plot", tmp_path / "figures"),  # figures of a dataset only
        (incomplete,),  # an incomplete dataset
    ):
        result = invoke(*args)
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert result.exit_code != 0, result.output
        assert "Traceback" not in result.output
        assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert not (tmp_path / "figures").exists()
