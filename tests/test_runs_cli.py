"""`abstractor runs list` and `abstractor runs clean` on a copy of the HMMWV smoke run."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.env.transfer import transfer_dir
from abstractor.pipeline import stage_dirs
from abstractor.refine import refine_dir
from abstractor.spec import load_spec
from tests.conftest import ROOT

SPEC = ROOT / "specs" / "hmmwv.yaml"
ENV = {"COLUMNS": "200"}


def invoke(*args: str, stdin: str | None = None) -> object:
    return CliRunner().invoke(app, [str(a) for a in args], input=stdin, env=ENV)


def age(path: Path, hours: float) -> None:
    """Set the modification time of `path` and everything below it `hours` back."""
    when = time.time() - hours * 3600
    for root, dirs, files in os.walk(path):
        for name in [*dirs, *files]:
            os.utime(Path(root) / name, (when, when), follow_symlinks=False)
    os.utime(path, (when, when))


@pytest.fixture
def runs(hmmwv_smoke_run: tuple[Path, str], tmp_path: Path) -> Path:
    """A copy of the session's smoke runs directory (the fixture's own is never changed)."""
    copy = tmp_path / "runs"
    shutil.copytree(hmmwv_smoke_run[0], copy, symlinks=True)
    return copy


def stale_copy(runs: Path, stage: str, key: str, hours: float = 2.0) -> Path:
    """A copy of the smoke profile's `stage` directory under another key, untouched for `hours`."""
    source = stage_dirs(load_spec(SPEC, "smoke"), runs)[stage]
    target = source.with_name(f"{source.name.rsplit('-', 1)[0]}-{key}")
    shutil.copytree(source, target)
    age(target, hours)
    return target


def refine_round(runs: Path, nrd_in: str) -> tuple[Path, Path]:
    """A finished refinement round of the smoke profile's current refinement, made of the run's own
    artifacts: its policy (a copy of the run's), its round.json (paths as `abstractor refine` writes them,
    relative to where it ran) and the transfer of its policy (a copy of the run's transfer)."""
    spec = load_spec(SPEC, "smoke")
    dirs = stage_dirs(spec, runs)
    refine = refine_dir(spec, runs)
    policy = refine / "round-1" / "policy"
    shutil.copytree(dirs["learn"], policy)
    recorded = f"runs/{spec.name}/{refine.name}/round-1"
    transfer = json.loads((dirs["transfer"] / "transfer.json").read_text())
    record = {
        "round": 1, "control": False, "policy_in": f"runs/{spec.name}/{dirs['learn'].name}",
        "policy": f"{recorded}/policy", "nrd_in": nrd_in, "nrd": f"{recorded}/nrd/epoch-0000.safetensors",
        "slice": f"{recorded}/slice/dataset.zarr", "before": {},
        "transfer": {name: b["summary"] for name, b in transfer["batteries"].items()},
        "wall_s": {"total_s": 12.5},
    }  # fmt: skip
    (refine / "round-1" / "round.json").write_text(json.dumps(record, indent=2))
    round_transfer = transfer_dir(spec, runs, policy)
    shutil.copytree(dirs["transfer"], round_transfer)
    for path in (refine, round_transfer):
        age(path, 3.0)
    return refine, round_transfer


def listing(runs: Path, *specs: Path) -> list[dict[str, object]]:
    out = runs.parent / "list.json"
    result = invoke("runs", "list", *specs, "--runs-dir", runs, "--json", out)
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text())


def test_clean_removes_only_the_stale_directories(runs: Path) -> None:
    before = {p.name for p in (runs / "hmmwv").iterdir()}
    stale = [stale_copy(runs, "train", "0000000000000000"), stale_copy(runs, "learn", "0000000000000001")]
    other = runs / "other_robot" / "nrd-0000000000000000"  # another spec name's folder: never judged
    shutil.copytree(stale[0], other)
    unfinished = stale[0].with_name("transfer-0000000000000002.tmp-123")  # not a stage directory
    shutil.copytree(stale[0], unfinished)
    age(unfinished, 5.0)
    rows = {(r["spec"], Path(str(r["path"])).name): r for r in listing(runs, SPEC)}
    assert {rows[("hmmwv", p.name)]["current"] for p in stale} == {False}
    assert all(rows[("hmmwv", name)]["current"] for name in before)
    assert rows[("other_robot", other.name)]["current"] is None
    result = invoke("runs", "clean", SPEC, "--runs-dir", runs, "--yes")
    assert result.exit_code == 0, result.output
    assert "0000000000000000" in result.output and "0000000000000001" in result.output
    assert "removed 2 directories" in result.output
    assert not any(p.exists() for p in stale)
    assert {p.name for p in (runs / "hmmwv").iterdir()} == before | {unfinished.name}
    assert other.is_dir()
    after = listing(runs, SPEC)
    assert {str(r["spec"]) for r in after} == {"hmmwv", "other_robot"}
    assert all(r["current"] for r in after if r["spec"] == "hmmwv")


def test_clean_keeps_recent_directories_and_asks_first(runs: Path) -> None:
    fresh = stale_copy(runs, "train", "0000000000000000", hours=0.0)
    result = invoke("runs", "clean", SPEC, "--runs-dir", runs, "--yes")
    assert result.exit_code == 0, result.output
    assert "touched in the last 1 h" in result.output and fresh.is_dir()
    result = invoke("runs", "clean", SPEC, "--runs-dir", runs, "--older-than", "0", stdin="n\n")
    assert result.exit_code == 0, result.output
    assert "nothing removed" in result.output and fresh.is_dir()
    result = invoke("runs", "clean", SPEC, "--runs-dir", runs, "--older-than", "0", stdin="y\n")
    assert result.exit_code == 0, result.output
    assert not fresh.exists()
    assert "nothing to remove" in invoke("runs", "clean", SPEC, "--runs-dir", runs, "--yes").output


def test_clean_keeps_what_a_current_refinement_names(runs: Path) -> None:
    named = stale_copy(runs, "train", "1111111111111111")  # the NRD round 1 started from
    refine, round_transfer = refine_round(runs, f"runs/hmmwv/{named.name}/epoch-0001.safetensors")
    unnamed = stale_copy(runs, "transfer", "2222222222222222")
    result = invoke("runs", "clean", SPEC, "--runs-dir", runs, "--yes")
    assert result.exit_code == 0, result.output
    assert "removed 1 directory" in result.output
    assert not unnamed.exists()
    assert named.is_dir() and refine.is_dir() and round_transfer.is_dir()
    why = {Path(str(r["path"])).name: r["why"] for r in listing(runs, SPEC)}
    assert refine.name in str(why[named.name]) and "transfer of" in str(why[round_transfer.name])


def test_list_without_specs_and_errors(runs: Path, tmp_path: Path) -> None:
    result = invoke("runs", "list", "--runs-dir", runs)
    assert result.exit_code == 0, result.output
    for stage in ("data", "nrd", "policy", "transfer", "report", "recordings"):
        assert f" {stage} " in result.output
    assert all(r["current"] is None for r in listing(runs))
    stale = stale_copy(runs, "train", "0000000000000000")
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    for args in (
        ("runs", "clean", SPEC, broken, "--runs-dir", runs, "--yes"),  # one spec does not load: nothing goes
        ("runs", "list", broken, "--runs-dir", runs),
        ("runs", "clean", tmp_path / "missing.yaml", "--runs-dir", runs, "--yes"),
        ("runs", "list", "--runs-dir", tmp_path / "no-such-runs"),
    ):
        result = invoke(*args)
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert result.exit_code != 0, result.output
        assert "Traceback" not in result.output
        assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert stale.is_dir()


def test_clean_keeps_the_candidates_of_a_current_search(runs: Path) -> None:
    from abstractor.dynamics.train import train_dir
    from abstractor.search.run import search_dir
    from abstractor.search.space import SearchSpace, SpecSource, compile_candidate

    spec = load_spec(SPEC, "smoke")
    search = search_dir(spec, runs)
    search.mkdir()
    space = SearchSpace.of(spec)
    candidate = compile_candidate(
        SpecSource(SPEC, "smoke"), space, {**space.base(), "history": 4}, budget=True
    )
    trained = train_dir(candidate, runs)  # a trial's NRD: the smoke profile's other history
    assert trained != train_dir(spec, runs)
    shutil.copytree(train_dir(spec, runs), trained)
    age(trained, 2.0)
    age(search, 2.0)
    stale = stale_copy(runs, "train", "0000000000000000")
    result = invoke("runs", "clean", SPEC, "--runs-dir", runs, "--yes")
    assert result.exit_code == 0, result.output
    assert "removed 1 directory" in result.output
    assert not stale.exists() and trained.is_dir() and search.is_dir()
