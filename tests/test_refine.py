"""`abstractor refine` at the HMMWV smoke profile, one round, on a copy of the session's smoke run: the
policy's simulator episodes become a slice written once, the base dataset is never touched, the NRD is
fine-tuned on both, a policy is re-learned and transferred, and the round is reused on a rerun."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.data.reader import CombinedDataset, open_dataset
from abstractor.env.transfer import transfer_dir
from abstractor.refine import refine_dir, round_rows, round_training, spearman
from abstractor.spec import load_spec
from tests.conftest import ROOT

HMMWV = ROOT / "specs" / "hmmwv.yaml"


def tree_digest(path: Path) -> str:
    """Hash of every file's relative path, size and bytes under `path`."""
    digest = hashlib.sha256()
    for file in sorted(p for p in path.rglob("*") if p.is_file()):
        digest.update(str(file.relative_to(path)).encode())
        digest.update(file.read_bytes())
    return digest.hexdigest()


@pytest.fixture(scope="module")
def refined(
    hmmwv_smoke_run: tuple[Path, str], tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, str, str]:
    """A copy of the smoke run refined for one round: (runs dir, CLI output, base dataset digest before)."""
    source, _ = hmmwv_smoke_run
    runs = tmp_path_factory.mktemp("refine-runs")
    shutil.copytree(source, runs, dirs_exist_ok=True)
    base = next((runs / "hmmwv").glob("data-*")) / "dataset.zarr"
    before = tree_digest(base)
    result = CliRunner().invoke(
        app, ["refine", str(HMMWV), "-p", "smoke", "--runs-dir", str(runs), "--rounds", "1"]
    )
    assert result.exit_code == 0, result.output
    return runs, result.output, before


def test_a_round_adds_the_policys_simulator_episodes_as_a_slice(refined: tuple[Path, str, str]) -> None:
    runs, output, before = refined
    spec = load_spec(HMMWV, "smoke")
    out = refine_dir(spec, runs)
    record = json.loads((out / "round-1" / "round.json").read_text())
    slice_data = open_dataset(out / "round-1" / "slice" / "dataset.zarr")
    # The training regimes only (bumpy is held out), refine.episodes_per_regime each, both splits.
    assert slice_data.regimes == ("flat", "soft")
    assert {r: len(slice_data.select(regime=r)) for r in slice_data.regimes} == {"flat": 2, "soft": 2}
    assert {e.family for e in slice_data.episodes} == {"policy"}
    assert {e.split for e in slice_data.episodes} == {"train", "val"}
    base = open_dataset(next((runs / "hmmwv").glob("data-*")) / "dataset.zarr")
    assert slice_data.catalog.names == base.catalog.names
    # Real simulator episodes driven by the policy: the chassis moves and the commands vary.
    signals, commands = slice_data.episode(0)
    assert len(signals) > 50 and np.isfinite(signals).all()
    assert np.ptp(commands, axis=0).max() > 0.01
    x = slice_data.catalog.index("chassis.pos.x")
    assert abs(signals[-1, x] - signals[0, x]) > 0.05
    # The base dataset is untouched; the round's NRD was trained on both.
    assert tree_digest(base.path) == before
    assert record["slice_episodes"] == {"flat": 2, "soft": 2}
    assert Path(record["nrd"]).is_file() and Path(record["policy"], "policy.pt").is_file()
    # The round's policy was warm started from the base policy's final learner checkpoint, for the
    # round's own iteration budget (refine.learner).
    base_policy = json.loads((Path(record["policy_in"]) / "done.json").read_text())["checkpoint"]
    assert record["policy_init"] == base_policy
    learned = sorted((Path(record["policy"]) / "learner").glob("model_*.pt"))
    assert learned[-1].name == f"model_{spec.refine.learner['iterations'] - 1}.pt"
    metrics = [
        json.loads(line) for line in (out / "round-1" / "nrd" / "metrics.jsonl").read_text().splitlines()
    ]
    assert len(metrics) == spec.refine.epochs
    assert set(record["before"]["err_per_distance"]) == {"flat", "soft"}
    part = open_dataset(out / "round-1" / "slice" / "dataset.zarr")
    held_out = {r for r in part.regimes if part.select(split="val", regime=r)}
    assert held_out == {"flat", "soft"}  # every regime keeps a validation episode to score the round
    for label in ("before", "after"):  # the round's NRD is scored only where it did not train
        assert set(record["held_out"][label]["err_per_distance"]) == held_out
    assert "after" not in record
    assert set(record["transfer"]) >= {"references"} and "flat" in record["transfer"]["references"]
    # The round's policy also ran its first battery inside the round's NRD, the one it was trained in.
    assert set(record["transfer_in_nrd"]["references"]) == set(record["transfer"]["references"])
    in_nrd = json.loads((transfer_dir(spec, runs, Path(record["policy"])) / "transfer.json").read_text())
    assert in_nrd["nrd_battery"]["nrd"] == record["nrd"] != record["nrd_in"]
    (row,), columns = round_rows([record])
    in_nrd_flat = record["transfer_in_nrd"]["references"]["flat"]["median_xy_rmse"]
    assert (
        row["flat median_xy_rmse in the NRD"] == in_nrd_flat and "flat median_xy_rmse in the NRD" in columns
    )
    summary = json.loads((out / "refine.json").read_text())
    assert [r["round"] for r in summary["rounds"]] == [0, 1]
    assert "round 1:" in output and "err/dist on the policy's own episodes" in output


def test_the_combined_data_holds_base_and_slice_and_scores_both(refined: tuple[Path, str, str]) -> None:
    runs, _, _ = refined
    spec = load_spec(HMMWV, "smoke")
    out = refine_dir(spec, runs)
    base = open_dataset(next((runs / "hmmwv").glob("data-*")) / "dataset.zarr")
    part = open_dataset(out / "round-1" / "slice" / "dataset.zarr")
    combined = CombinedDataset([base, part])
    assert len(combined) == len(base) + len(part)
    last = len(base)
    assert combined.part[last] == 1 and combined.part[last - 1] == 0
    np.testing.assert_array_equal(combined.episode(last)[0], part.episode(0)[0])
    np.testing.assert_array_equal(combined.episode(0)[0], base.episode(0)[0])


def test_a_rerun_reuses_the_round_and_collects_nothing(refined: tuple[Path, str, str]) -> None:
    runs, _, _ = refined
    spec = load_spec(HMMWV, "smoke")
    slice_path = refine_dir(spec, runs) / "round-1" / "slice" / "dataset.zarr"
    digest = tree_digest(slice_path)
    result = CliRunner().invoke(
        app, ["refine", str(HMMWV), "-p", "smoke", "--runs-dir", str(runs), "--rounds", "1"]
    )
    assert result.exit_code == 0, result.output
    assert "policy episodes in the simulator" not in result.output
    assert tree_digest(slice_path) == digest


def test_refine_refuses_the_evaluation_seed_in_one_sentence(refined: tuple[Path, str, str]) -> None:
    runs, _, _ = refined
    result = CliRunner().invoke(
        app, ["refine", str(HMMWV), "-p", "smoke", "--runs-dir", str(runs), "-o", "refine.seed=12345"]
    )
    assert result.exit_code != 0
    assert "must not drive the simulator from the evaluation references" in result.output


def test_spearman() -> None:
    a = np.arange(10.0)
    assert spearman(a, a**3) == pytest.approx(1.0)
    assert spearman(a, -a) == pytest.approx(-1.0)


def test_a_round_trains_at_refine_lr_peak_without_warmup_when_fine_tuning() -> None:
    spec = load_spec(HMMWV)
    default = round_training(spec)  # the spec's refine: 3 epochs, fine-tuned, no lr of its own
    assert (default.epochs, default.lr, default.lr_min, default.warmup_steps) == (
        spec.refine.epochs, spec.training.lr, spec.training.lr_min, 0
    )  # fmt: skip
    low = round_training(load_spec(HMMWV, overrides=["refine.lr=1e-5"]))
    assert (low.lr, low.lr_min) == (1e-5, 1e-5)  # a cosine from 1e-5 down to 3e-5 would rise
    fresh = round_training(load_spec(HMMWV, overrides=["refine.lr=1e-4", "refine.finetune=false"]))
    assert (fresh.lr, fresh.lr_min, fresh.warmup_steps) == (
        1e-4,
        spec.training.lr_min,
        spec.training.warmup_steps,
    )


def test_the_rounds_learner_params_are_checked_by_the_learner_plugin(tmp_path: Path) -> None:
    for override, message in (
        (
            "refine.learner.iterations=0",
            "refine.learner.iterations: input should be greater than or equal to 1",
        ),
        ("refine.learner.iteratons=5", "unknown key 'iteratons'; did you mean 'iterations'?"),
    ):
        result = CliRunner().invoke(
            app, ["refine", str(HMMWV), "-p", "smoke", "--runs-dir", str(tmp_path), "-o", override]
        )
        assert result.exit_code == 2 and message in result.output, result.output
    assert not list(tmp_path.iterdir())  # refused before anything ran


def test_the_rounds_are_recorded_and_tabled_per_ppo_seed(
    refined: tuple[Path, str, str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tests.test_results_tables import record, tables

    runs, _, _ = refined
    monkeypatch.chdir(ROOT)
    out = tmp_path / "results"
    args = ["specs/hmmwv.yaml", "-p", "smoke", "--runs", str(runs), "--out", str(out), "--refine"]
    assert record.main([*args, "-o", "model.ensemble=2"]) == 1  # one PPO seed at a time, nothing else
    assert record.main([*args, "-o", "learner.params.seed=3"]) == 1  # that seed never refined
    assert not out.exists()
    assert record.main(args) == 0
    path = out / "hmmwv" / "refine" / "smoke" / "seed-0" / "refine.json"
    data = json.loads(path.read_text())
    assert [r["round"] for r in data["rounds"]] == [0, 1] and data["ppo_seed"] == 0
    assert data["provenance"]["command"] == "abstractor refine specs/hmmwv.yaml -p smoke"
    round_1 = json.loads((refine_dir(load_spec(HMMWV, "smoke"), runs) / "round-1" / "round.json").read_text())
    assert data["rounds"][1]["transfer"] == round_1["transfer"]
    # A second seed (its numbers shifted) gives a mean row over the two.
    other = json.loads(path.read_text())
    other["ppo_seed"] = 1
    for record_ in other["rounds"]:
        for row in record_["transfer"]["references"].values():
            row["median_xy_rmse"] += 1.0
    (out / "hmmwv" / "refine" / "smoke" / "seed-1").mkdir()
    (out / "hmmwv" / "refine" / "smoke" / "seed-1" / "refine.json").write_text(json.dumps(other))
    readme = tmp_path / "README.md"
    readme.write_text("<!-- results: hmmwv-refine -->\n<!-- /results: hmmwv-refine -->\n")
    assert tables.main(["--readme", str(readme), "--results", str(out), "--profiles", "smoke"]) == 0
    text = readme.read_text()
    flat = data["rounds"][1]["transfer"]["references"]["flat"]
    own = f"{flat['median_xy_rmse']:.3f} ({flat['completed_paper']:g}/{flat['references']:g})"
    mean = f"{flat['median_xy_rmse'] + 0.5:.3f} ({2 * flat['completed_paper']:g}/{2 * flat['references']:g})"
    assert f"| smoke | 0 | refine | 1 | {own} |" in text
    assert f"| smoke | mean of 2 | refine | 1 | {mean} |" in text
    assert "| smoke | 0 | base | 0 |" in text and "| smoke | mean of 2 | base | 0 |" in text


def test_evaluate_scores_an_nrd_on_a_slice_as_the_round_did(
    refined: tuple[Path, str, str], tmp_path: Path
) -> None:
    runs, _, _ = refined
    out = refine_dir(load_spec(HMMWV, "smoke"), runs)
    record = json.loads((out / "round-1" / "round.json").read_text())
    part = out / "round-1" / "slice" / "dataset.zarr"
    args = ["evaluate", str(HMMWV), "-p", "smoke", "--runs-dir", str(runs), "--checkpoint", record["nrd_in"]]
    result = CliRunner().invoke(app, [*args, "--data", str(part), "--json", str(tmp_path / "eval.json")])
    assert result.exit_code == 0, result.output
    on_slice = json.loads((tmp_path / "eval.json").read_text())["results"][f"{part} (all episodes)"]
    assert {r: v["err_per_distance"] for r, v in on_slice.items()} == record["before"]["err_per_distance"]
    result = CliRunner().invoke(
        app, [*args, "--data", str(part), "--split", "val", "--json", str(tmp_path / "v.json")]
    )
    assert result.exit_code == 0, result.output
    on_val = json.loads((tmp_path / "v.json").read_text())["results"][f"{part} (val episodes)"]
    assert {r: v["err_per_distance"] for r, v in on_val.items()} == record["held_out"]["before"][
        "err_per_distance"
    ]
    result = CliRunner().invoke(app, [*args, "--data", str(tmp_path)])  # not a dataset
    assert result.exit_code != 0 and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1, result.output
