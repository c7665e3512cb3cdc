"""Stage keys chain (dataset → NRD → policy → transfer), and `abstractor run --redo STAGE`."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from abstractor import registry as reg
from abstractor.cli.main import app
from abstractor.data import collection_key
from abstractor.dynamics.train import train_key
from abstractor.env.learn import learn_key
from abstractor.env.transfer import transfer_key
from abstractor.pipeline import STAGES, redo, stage_dirs
from abstractor.spec import AbstractionSpec, load_spec
from tests.conftest import ROOT

SPEC = ROOT / "specs" / "hmmwv.yaml"


def keys(spec: AbstractionSpec) -> dict[str, str]:
    return {
        "data": collection_key(spec),
        "nrd": train_key(spec),
        "policy": learn_key(spec),
        "transfer": transfer_key(spec),
    }


def test_a_backend_version_bump_changes_every_downstream_key(monkeypatch: pytest.MonkeyPatch) -> None:
    spec = load_spec(SPEC, "smoke")
    before = keys(spec)
    backend = reg.backends.get(spec.backend.plugin).obj
    monkeypatch.setattr(backend, "version", f"{getattr(backend, 'version', '0')}-bumped")
    after = keys(spec)
    assert {stage for stage in before if before[stage] == after[stage]} == set()


@pytest.mark.parametrize(
    ("override", "changed"),
    [
        ("task.params.reference_s=9.0", {"policy", "transfer"}),
        ("learner.num_envs=16", {"policy", "transfer"}),
        ("training.seed=5", {"nrd", "policy", "transfer"}),
        ("model.params.n_layer=2", {"nrd", "policy", "transfer"}),
        ("transfer.references_per_regime=1", {"transfer"}),
        ("collection.workers=1", set()),
        ("learner.max_diverged_fraction=0.5", set()),
    ],
)
def test_a_change_rekeys_its_stage_and_the_stages_after_it(override: str, changed: set[str]) -> None:
    base = keys(load_spec(SPEC, "smoke"))
    other = keys(load_spec(SPEC, "smoke", [override]))
    assert {stage for stage in base if base[stage] != other[stage]} == changed


def test_derived_truths_rekey_the_transfer_only() -> None:
    # The pose's yaw integrated in transfer instead of read from the simulator.
    other = load_spec(SPEC, "smoke", ["derived.pose.truth={x: chassis.pos.x, y: chassis.pos.y}"])
    base, changed = keys(load_spec(SPEC, "smoke")), keys(other)
    assert {stage for stage in base if base[stage] != changed[stage]} == {"transfer"}


def test_redo_removes_its_stage_and_the_later_ones_of_this_spec_only(tmp_path: Path) -> None:
    spec = load_spec(SPEC, "smoke")
    other = load_spec(SPEC, "smoke", ["training.seed=5"])
    mine, theirs = stage_dirs(spec, tmp_path), stage_dirs(other, tmp_path)
    for path in [*mine.values(), *theirs.values()]:
        path.mkdir(parents=True, exist_ok=True)
        (path / "marker").write_text("x")
    redo(spec, tmp_path, "learn", say=lambda _: None)
    assert [s for s in STAGES if mine[s].exists()] == ["collect", "train"]
    assert all(path.exists() for path in theirs.values() if path != mine["collect"])


def test_redo_of_an_unknown_stage_lists_the_known_ones(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["run", str(SPEC), "-p", "smoke", "--runs-dir", str(tmp_path), "--redo", "ppo"]
    )
    assert result.exit_code == 2, result.output
    assert (
        "unknown stage 'ppo'" in result.output and "collect, train, learn, transfer, report" in result.output
    )
    assert "Traceback" not in result.output and not (tmp_path / "hmmwv").exists()
