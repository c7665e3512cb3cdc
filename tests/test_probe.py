"""`abstractor probe`: the constant-command battery of the HMMWV smoke NRD against the simulator."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.data import dataset_path
from abstractor.dynamics.train import train_dir
from abstractor.probe import action_levels, battery, probe_dir
from abstractor.spec import load_spec
from tests.conftest import ROOT, script

SPEC = ROOT / "specs" / "hmmwv.yaml"
PNG = b"\x89PNG\r\n\x1a\n"


def test_levels_go_from_the_default_to_each_end_of_the_range() -> None:
    assert action_levels(-1.0, 1.0, 0.0, 2) == [-1.0, -0.5, 0.5, 1.0]
    assert action_levels(0.0, 1.0, 0.0, 2) == [0.5, 1.0]
    assert action_levels(0.0, 1.0, 0.0, 1) == [1.0]


def test_battery_is_every_channel_alone_then_every_pair() -> None:
    grid = {"a": [1.0], "b": [-1.0, 1.0], "c": [0.5]}
    probes = battery(grid)
    assert probes[:4] == [{"a": 1.0}, {"b": -1.0}, {"b": 1.0}, {"c": 0.5}]
    pairs = [p for p in probes if len(p) == 2]
    assert {tuple(p) for p in pairs} == {("a", "b"), ("a", "c"), ("b", "c")}
    assert len(pairs) == 2 + 1 + 2


@pytest.fixture(scope="module")
def probed(hmmwv_smoke_run: tuple[Path, str], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The flat regime probed at one level per side for 0.5 s, on a copy of the smoke run's data and NRD."""
    source, _ = hmmwv_smoke_run
    spec = load_spec(SPEC, "smoke")
    runs = tmp_path_factory.mktemp("probe-runs")
    for stage in (dataset_path(spec, source).parent, train_dir(spec, source)):
        shutil.copytree(stage, runs / "hmmwv" / stage.name)
    json_path = runs / "elsewhere" / "probe.json"
    args = ["probe", str(SPEC), "-p", "smoke", "--runs", str(runs), "--regime", "flat", "--levels", "1",
            "--seconds", "0.5", "--json", str(json_path), "--top", "5"]  # fmt: skip
    result = CliRunner().invoke(app, args, env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    return {
        "output": result.stdout,
        "data": json.loads(json_path.read_text()),
        "dir": probe_dir(spec, runs),
        "json": json_path,
    }


def test_the_battery_holds_every_channel_and_every_pair_from_rest_and_moving(probed: dict[str, Any]) -> None:
    data = probed["data"]
    actions = list(data["actions"])
    assert actions == ["steering", "throttle", "braking"]
    levels = {name: data["actions"][name]["levels"] for name in actions}
    assert levels == {"steering": [-1.0, 1.0], "throttle": [1.0], "braking": [1.0]}
    expected = [{name: v} for name in actions for v in levels[name]]
    expected += [{a: u, b: v} for a, b in itertools.combinations(actions, 2)
                 for u, v in itertools.product(levels[a], levels[b])]  # fmt: skip
    held = sorted((p["start"], sorted(p["command"].items())) for p in data["probes"])
    assert held == sorted((start, sorted(c.items())) for start in ("rest", "moving") for c in expected)
    pairs = {tuple(sorted(p["command"])) for p in data["probes"] if len(p["command"]) == 2}
    assert pairs == {tuple(sorted(pair)) for pair in itertools.combinations(actions, 2)}
    assert {p["regime"] for p in data["probes"]} == {"flat"}


def test_probes_are_ranked_by_position_error(probed: dict[str, Any]) -> None:
    probes = probed["data"]["probes"]
    errors = [p["position_error"] for p in probes]
    assert errors == sorted(errors, reverse=True) and errors[0] > errors[-1]
    assert [p["rank"] for p in probes] == list(range(1, len(probes) + 1))
    for p in probes:
        assert p["path_nrd"][-1] != p["path_sim"][-1]
        final = sum((u - v) ** 2 for u, v in zip(p["path_nrd"][-1], p["path_sim"][-1], strict=True)) ** 0.5
        assert final == pytest.approx(p["position_error"], abs=1e-3)
    # The table shows the worst first, --top of them.
    rows = [line for line in probed["output"].splitlines() if line.startswith("│")]
    assert len(rows) == 5 and probes[0]["label"] in rows[0] and f"{errors[0]:.3f}" in rows[0]


def test_the_simulator_moves_under_throttle_and_stays_under_the_brake(probed: dict[str, Any]) -> None:
    data = probed["data"]
    by = {(p["start"], p["label"]): p for p in data["probes"]}
    # Half a second of full throttle from rest, through the torque converter from idle: about 0.3 m.
    assert by["rest", "throttle=1"]["distance"] > 0.2
    assert by["rest", "braking=1"]["distance"] < 0.05
    assert by["moving", "braking=1"]["distance"] > 5 * by["rest", "braking=1"]["distance"]
    assert all(p["sim_status"] == "ok" and p["steps"] == 50 for p in data["probes"])
    # The simulator reaches the recorded moving state by replaying the episode's commands.
    assert data["starts"]["flat"]["moving"]["replay_error_std"] < 1e-3
    assert data["seconds"] == 0.5 and data["positions"] == ["pose.x", "pose.y"]


def test_it_writes_the_json_and_both_pngs(probed: dict[str, Any]) -> None:
    out = probed["dir"]
    for name in ("probe.png", "coverage.png"):
        assert (out / name).read_bytes().startswith(PNG), name
        assert f"wrote {out / name}" in probed["output"].replace("\n", "")
    assert not (out / "probe.json").exists()  # --json put it elsewhere
    assert not list(out.glob("*.tmp"))


def test_an_unknown_regime_is_one_sentence(tmp_path: Path) -> None:
    args = ["probe", str(SPEC), "-p", "smoke", "--runs", str(tmp_path), "--regime", "nowhere"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        "error: unknown regime 'nowhere'; the spec has the regimes flat, soft, bumpy"
    ]
    assert not list(tmp_path.iterdir())  # nothing collected or trained


def test_a_spec_without_a_model_is_one_sentence(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["probe", str(ROOT / "tests" / "specs" / "good" / "toy.yaml"),
                                      "--runs", str(tmp_path)])  # fmt: skip
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        "error: spec 'toy' has no model section, so there is no NRD to probe"
    ]


def test_another_training_directory_is_probed_into_its_own_folder(probed: dict[str, Any]) -> None:
    runs = probed["dir"].parent.parent
    spec = load_spec(SPEC, "smoke")
    nrd = runs / "copied-nrd"
    shutil.copytree(train_dir(spec, runs), nrd)
    args = ["probe", str(SPEC), "-p", "smoke", "--runs", str(runs), "--regime", "flat", "--levels", "1",
            "--seconds", "0.5", "--nrd", str(nrd)]  # fmt: skip
    result = CliRunner().invoke(app, args, env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    data = json.loads((nrd / "probe" / "probe.json").read_text())
    # The same NRD, so the same probes and errors as the spec's own directory gave.
    assert [p["position_error"] for p in data["probes"]] == [
        p["position_error"] for p in probed["data"]["probes"]
    ]
    (nrd / "selection.json").unlink()
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        f"error: {nrd} is not a finished NRD training directory (it has no selection.json)"
    ]


def test_the_ranking_is_recorded_without_paths_and_tabled(
    probed: dict[str, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    record, tables = script("record_results"), script("results_tables")
    monkeypatch.chdir(ROOT)
    runs = tmp_path / "runs"  # a copy: the module's probe folder stays as the other tests expect it
    shutil.copytree(probed["dir"].parent.parent, runs)
    source = probe_dir(load_spec(SPEC, "smoke"), runs) / "probe.json"  # where it goes without --json
    shutil.copy(probed["json"], source)

    def record_into(out: Path) -> int:
        return int(
            record.main(
                ["specs/hmmwv.yaml", "-p", "smoke", "--probe", "--runs", str(runs), "--out", str(out)]
            )
        )

    out = tmp_path / "results"
    assert record_into(out) == 0
    saved = json.loads((out / "hmmwv" / "smoke" / "probe.json").read_text())
    assert saved["provenance"]["command"] == (
        "abstractor probe specs/hmmwv.yaml -p smoke --seconds 0.5 --levels 1 --regime flat"
    )
    assert [p["label"] for p in saved["probes"]] == [p["label"] for p in probed["data"]["probes"]]
    assert all("path_sim" not in p and "path_nrd" not in p for p in saved["probes"])
    lines = tables.hmmwv_probe(tables.Results(out, ["smoke"]))
    rows = [line for line in lines if line.startswith("| smoke |")]
    assert [row.split(" | ")[1] for row in rows] == ["1", "2", "3", "4", "5"]
    rest = next(
        p for p in saved["probes"] if tables._presses(p, "throttle", "braking") and p["start"] == "rest"
    )
    assert f"from rest: rank {rest['rank']} (flat, {rest['label']}: " in lines[-1]
    # A ranking of another training directory (`--nrd`) is refused in one sentence; nothing is written.
    capsys.readouterr()
    data = json.loads(source.read_text())
    source.write_text(
        json.dumps({**data, "checkpoint": "runs/hmmwv/refine-x/round-1/nrd/epoch-0001.safetensors"})
    )
    assert record_into(tmp_path / "other") == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("record_results: ") and "not the current NRD nrd-" in err and "\n" not in err
    assert not (tmp_path / "other").exists()
