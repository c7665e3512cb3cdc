"""`scripts/record_results.py` and `scripts/results_tables.py` on a real HMMWV smoke run, and the
repository's own README.md against its results/ (what CI guards)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.pipeline import stage_dirs
from abstractor.spec import load_spec
from tests.conftest import ROOT, script

SPEC = "specs/hmmwv.yaml"
BLOCKS = ("hmmwv-transfer", "hmmwv-nrd", "tracked-transfer", "throughput", "stage-times")


record = script("record_results")
tables = script("results_tables")


@pytest.fixture
def runs(hmmwv_smoke_run: tuple[Path, str]) -> Path:
    """The HMMWV smoke profile run end to end (shared by the session, tests/conftest.py)."""
    return hmmwv_smoke_run[0]


@pytest.fixture
def recorded(runs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """That run recorded into a fresh results directory (with the repository's paper.json)."""
    monkeypatch.chdir(ROOT)
    out = tmp_path / "results"
    out.mkdir()
    shutil.copy(ROOT / "results" / "paper.json", out / "paper.json")
    assert record.main([SPEC, "-p", "smoke", "--runs", str(runs), "--out", str(out)]) == 0
    return out


def _readme(path: Path) -> Path:
    path.write_text(
        "# a README\n\nSome text.\n"
        + "".join(f"\n<!-- results: {name} -->\n<!-- /results: {name} -->\n" for name in BLOCKS)
    )
    return path


def _tables(readme: Path, results: Path, *extra: str) -> int:
    return int(
        tables.main(["--readme", str(readme), "--results", str(results), "--profiles", "smoke", *extra])
    )


def test_record_writes_small_files_with_provenance(runs: Path, recorded: Path) -> None:
    spec = load_spec(ROOT / SPEC, "smoke")
    target = recorded / "hmmwv" / "smoke"
    assert sorted(p.name for p in target.iterdir()) == [
        "learn.json",
        "nrd.json",
        "stages.json",
        "transfer.json",
    ]
    dirs = stage_dirs(spec, runs)
    for path in target.iterdir():
        assert path.stat().st_size < 200_000, path
        prov = json.loads(path.read_text())["provenance"]
        assert prov["command"] == "abstractor run specs/hmmwv.yaml -p smoke"
        assert prov["recorded_by"].startswith("python scripts/record_results.py specs/hmmwv.yaml -p smoke")
        assert prov["keys"]["train"] == dirs["train"].name.removeprefix("nrd-")
        assert prov["keys"]["learn"] == dirs["learn"].name.removeprefix("policy-")
        assert prov["keys"]["transfer"] == dirs["transfer"].name.removeprefix("transfer-")
        assert len(prov["commit"]) == 40 and isinstance(prov["dirty"], bool)
        assert prov["machine"]["cores"] >= 1 and prov["machine"]["torch"]
    transfer = json.loads((target / "transfer.json").read_text())
    original = json.loads((dirs["transfer"] / "transfer.json").read_text())
    battery = transfer["batteries"]["references"]
    assert battery["summary"] == original["batteries"]["references"]["summary"]
    assert all("path" not in e and "reference" not in e and "xy_rmse" in e for e in battery["episodes"])
    nrd = json.loads((target / "nrd.json").read_text())
    selection = json.loads((dirs["train"] / "selection.json").read_text())
    assert nrd["selection"] == selection and nrd["selected"]["epoch"] == selection["selected_epoch"]
    assert set(nrd["selected"]["err_per_distance"]) == {"flat", "soft"}
    learn = json.loads((target / "learn.json").read_text())
    assert spec.learner is not None
    assert learn["iterations"] == spec.learner.params["iterations"] and learn["diverged_fraction"] == 0.0


def test_check_passes_then_fails_on_a_hand_edit_and_on_a_changed_artifact(
    recorded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    readme = _readme(tmp_path / "README.md")
    assert _tables(readme, recorded, "--check") == 1  # empty blocks differ
    assert _tables(readme, recorded) == 0
    text = readme.read_text()
    assert "| smoke | flat |" in text and "| smoke | 2/2 | flat | 2 s |" in text
    assert _tables(readme, recorded) == 0 and readme.read_text() == text  # deterministic
    capsys.readouterr()
    assert _tables(readme, recorded, "--check") == 0

    line = next(x for x in text.splitlines() if x.startswith("| smoke | soft |"))
    edited = text.replace(line, line.replace("| smoke | soft |", "| smoke | soft | 0.001 |", 1))
    readme.write_text(edited)
    assert _tables(readme, recorded, "--check") == 1
    out = capsys.readouterr().out
    assert (
        f"{readme} block 'hmmwv-transfer' differs from what {recorded}/ gives; run scripts/results_tables.py"
        in out
    )
    assert "hmmwv-nrd" not in out and readme.read_text() == edited  # --check changes nothing
    assert _tables(readme, recorded) == 0 and readme.read_text() == text

    path = recorded / "hmmwv" / "smoke" / "transfer.json"
    data = json.loads(path.read_text())
    data["batteries"]["references"]["summary"]["bumpy"]["median_xy_rmse"] += 0.01
    path.write_text(json.dumps(data))
    capsys.readouterr()
    assert _tables(readme, recorded, "--check") == 1
    assert "block 'hmmwv-transfer' differs" in capsys.readouterr().out
    assert _tables(readme, recorded) == 0
    assert _tables(readme, recorded, "--check") == 0


def test_blocks_without_artifacts_name_the_commands(tmp_path: Path) -> None:
    readme = _readme(tmp_path / "README.md")
    empty = tmp_path / "results"
    empty.mkdir()
    assert _tables(readme, empty) == 0
    text = readme.read_text()
    assert (
        "Not recorded yet: run `abstractor run specs/hmmwv.yaml -p smoke` then "
        "`python scripts/record_results.py specs/hmmwv.yaml -p smoke`." in text
    )
    assert "|" not in text
    assert _tables(readme, empty, "--check") == 0


def test_a_missing_stage_is_a_sentence_and_writes_nothing(
    runs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(ROOT)
    partial = tmp_path / "runs"
    shutil.copytree(runs, partial)
    shutil.rmtree(stage_dirs(load_spec(ROOT / SPEC, "smoke"), partial)["transfer"])
    out = tmp_path / "results"
    assert record.main([SPEC, "-p", "smoke", "--runs", str(partial), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        "record_results: the transfer stage of specs/hmmwv.yaml (profile smoke) is not finished"
    )
    assert err.endswith("run `abstractor run specs/hmmwv.yaml -p smoke` first") and "\n" not in err
    assert not out.exists() or not any(out.rglob("*"))


def test_a_bench_is_recorded_and_rendered(runs: Path, recorded: Path, tmp_path: Path) -> None:
    bench = tmp_path / "bench.json"
    args = ["bench", str(ROOT / SPEC), "-p", "smoke", "--runs-dir", str(runs), "--json", str(bench), "--batch",
            "8", "--context", "8", "--seconds", "0.05", "--envs", "8", "--backend-seconds", "0.05"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert record.main([SPEC, "-p", "smoke", "--bench", str(bench), "--out", str(recorded)]) == 0
    saved = json.loads((recorded / "hmmwv" / "bench.json").read_text())
    assert saved["provenance"]["command"] == f"abstractor bench specs/hmmwv.yaml -p smoke --json {bench}"
    readme = _readme(tmp_path / "README.md")
    assert _tables(readme, recorded) == 0
    body = (
        readme.read_text()
        .split("<!-- results: throughput -->\n")[1]
        .split("<!-- /results: throughput -->")[0]
    )
    assert body.startswith("| spec | profile | device | matmul peak (GFLOP/s) |")
    assert "| hmmwv | smoke | cpu" in body and "| hmmwv | flat |" in body and "175,000" in body
    m = saved["ensemble"]
    assert (
        f"| hmmwv | {m['members']} | 8 | {m['single']['dynamics_steps_per_s']:,.0f} | "
        f"{m['ensemble']['dynamics_steps_per_s']:,.0f} | {m['ratio']:.3f} | {m['ratio_to_ideal']:.2f} |"
    ) in body


def test_repository_readme_matches_its_results() -> None:
    """What CI runs: every result block of README.md is what results/ gives."""
    done = subprocess.run([sys.executable, "scripts/results_tables.py", "--check"], cwd=ROOT,
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr


def test_an_evaluation_is_recorded_and_the_one_step_rmse_rendered(
    runs: Path, recorded: Path, tmp_path: Path
) -> None:
    evaluation = tmp_path / "evaluate.json"
    args = ["evaluate", str(ROOT / SPEC), "-p", "smoke", "--runs-dir", str(runs), "--json", str(evaluation)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert record.main([SPEC, "-p", "smoke", "--evaluate", str(evaluation), "--out", str(recorded)]) == 0
    saved = json.loads((recorded / "hmmwv" / "smoke" / "evaluate.json").read_text())
    assert (
        saved["provenance"]["command"] == f"abstractor evaluate specs/hmmwv.yaml -p smoke --json {evaluation}"
    )
    rows = next(iter(saved["results"].values()))
    assert rows["flat"]["one_step_position_rmse"] > 0
    # Another NRD's evaluation is refused, naming the current one; nothing is written.
    stale = tmp_path / "stale.json"
    stale.write_text(
        json.dumps({**saved, "checkpoint": "runs/hmmwv/nrd-0000000000000000/epoch-0001.safetensors"})
    )
    assert record.main([SPEC, "-p", "smoke", "--evaluate", str(stale), "--out", str(tmp_path / "other")]) == 1
    assert not (tmp_path / "other").exists()
    # The arm's NRD block shows the line (the HMMWV files stand in for the arm's here).
    (recorded / "arm" / "smoke").mkdir(parents=True)
    for name in ("evaluate.json", "nrd.json"):
        shutil.copy(recorded / "hmmwv" / "smoke" / name, recorded / "arm" / "smoke" / name)
    readme = tmp_path / "README.md"
    readme.write_text("# a README\n\n<!-- results: arm-nrd -->\n<!-- /results: arm-nrd -->\n")
    assert _tables(readme, recorded) == 0
    body = readme.read_text().split("<!-- results: arm-nrd -->\n")[1].split("<!-- /results: arm-nrd -->")[0]
    assert (
        "One-step end-effector RMSE, teacher-forced on the spec's evaluation episodes (smoke): flat " in body
    )
    assert "(paper: 1.2 mm)." in body
