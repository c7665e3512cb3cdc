"""NRD ensembles: members differ, stream exactly, train, checkpoint, resume and select as one model.

Training runs on the toy cart (`tests/specs/good/toy_nrd.yaml`) with `model.ensemble` overridden.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from abstractor.dynamics.checkpoint import build_model, load_model, read_meta
from abstractor.dynamics.ensemble import Ensemble, EnsembleStreamer, disagreement
from abstractor.dynamics.streaming import make_streamer
from abstractor.dynamics.train import member_episodes, selected_checkpoint, train_dir
from abstractor.errors import UsageError
from abstractor.runs import stage_key
from abstractor.spec import AbstractionSpec, load_spec
from abstractor.spec.source import SpecError
from abstractor.stages import ensure_nrd, ensure_prepared
from tests.conftest import SPECS

TOY_NRD = SPECS / "good" / "toy_nrd.yaml"


def toy(*overrides: str) -> AbstractionSpec:
    return load_spec(TOY_NRD, None, list(overrides))


@pytest.fixture(scope="module", autouse=True)
def one_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[AbstractionSpec, Path, Path]:
    runs = tmp_path_factory.mktemp("runs")
    spec = toy("model.ensemble=3", "model.bootstrap=true")
    return spec, runs, ensure_nrd(spec, runs)


def test_members_start_from_different_seeds_and_member_0_is_the_single_model(
    trained: tuple[AbstractionSpec, Path, Path],
) -> None:
    spec, runs, _ = trained
    prep = ensure_prepared(spec, runs)
    assert spec.model is not None
    params = dict(spec.model.params)
    ensemble = build_model(spec.model.plugin, params, prep.projection, 3, seed=7)
    assert isinstance(ensemble, Ensemble) and ensemble.n_members == 3
    torch.manual_seed(7)
    single = build_model(spec.model.plugin, params, prep.projection)
    first = dict(ensemble.member(0).named_parameters())
    for name, value in single.named_parameters():
        assert torch.equal(value, first[name]), name
    second = dict(ensemble.member(1).named_parameters())
    assert any(not torch.equal(first[n], second[n]) for n in first)


@pytest.mark.parametrize("mode", ["stream", "recompute"])
def test_the_ensemble_streams_its_members_mean_exactly(
    trained: tuple[AbstractionSpec, Path, Path], mode: str
) -> None:
    spec, runs, _ = trained
    prep = ensure_prepared(spec, runs)
    assert spec.model is not None
    params = {**spec.model.params, "position": "rope", "window": 4}
    model = build_model(spec.model.plugin, params, prep.projection, 3, seed=1).eval()
    tokens = torch.randn(5, 12, model.token_dim)
    with torch.no_grad():
        full = model(tokens)
        members = model.member_outputs(tokens)
    assert torch.allclose(full, members.mean(0))
    streamer = make_streamer(model, 5, mode)  # type: ignore[arg-type]
    assert isinstance(streamer, EnsembleStreamer)
    streamer.reset(torch.arange(5), tokens[:, :0])
    for t in range(12):
        out = streamer.step(tokens[:, t])
        assert torch.allclose(out, full[:, t], atol=1e-5), t
        assert torch.allclose(streamer.disagreement, disagreement(members[:, :, t]), atol=1e-5)
    assert bool((streamer.disagreement > 0).all())
    # A chosen member drives its sequence; −1 keeps the mean.
    streamer.reset(torch.arange(5), tokens[:, :0])
    streamer.member.copy_(torch.tensor([0, 1, 2, -1, 2]))
    for t in range(3):
        out = streamer.step(tokens[:, t])
    for row, m in enumerate([0, 1, 2]):
        assert torch.allclose(out[row], members[m, row, 2], atol=1e-5)
    assert torch.allclose(out[3], full[3, 2], atol=1e-5)


def test_an_ensemble_trains_checkpoints_and_selects_as_one_model(
    trained: tuple[AbstractionSpec, Path, Path],
) -> None:
    spec, runs, out = trained
    checkpoint = selected_checkpoint(out)
    meta = read_meta(checkpoint)
    assert meta.ensemble == 3
    model, _ = load_model(checkpoint, ensure_prepared(spec, runs).meta)
    assert isinstance(model, Ensemble) and model.n_members == 3
    assert any(k.startswith("members.2.") for k in load_file(str(checkpoint)))
    history = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(history) == spec.training.epochs
    for record in history:
        losses = record["members"]["val_loss"]
        assert len(losses) == 3 and len(set(losses)) == 3  # members differ
        assert all(v > 0 for v in record["members"]["disagreement"].values())
    # Members trained apart: their weights moved away from each other's.
    a, b = dict(model.member(0).named_parameters()), dict(model.member(1).named_parameters())
    assert any(not torch.equal(a[n], b[n]) for n in a)
    # A single-model spec refuses the ensemble's checkpoint (and its training dir differs).
    single = toy()
    assert train_dir(single, runs) != out
    with pytest.raises(UsageError, match="ensemble size differs"):
        load_model(checkpoint, ensure_prepared(single, runs).meta)


def test_bootstrap_resamples_episodes_per_member() -> None:
    ids = {"a": list(range(20)), "b": list(range(20, 30))}
    shared = member_episodes(ids, 3, bootstrap=False, seed=0)
    assert shared == [ids]
    boot = member_episodes(ids, 3, bootstrap=True, seed=0)
    assert len(boot) == 3 and boot == member_episodes(ids, 3, bootstrap=True, seed=0)
    for member in boot:
        assert {r: len(v) for r, v in member.items()} == {"a": 20, "b": 10}
        assert set(member["a"]) <= set(ids["a"]) and len(set(member["a"])) < 20  # drawn with replacement
    assert boot[0] != boot[1]


def test_an_interrupted_ensemble_run_resumes_to_the_same_weights(
    trained: tuple[AbstractionSpec, Path, Path], tmp_path: Path
) -> None:
    spec, _, out = trained
    runs = tmp_path / "runs"

    def stop_after_first_epoch(stage: str, epoch: int, _: int, __: dict[str, float]) -> None:
        if stage == "epoch" and epoch == 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ensure_nrd(spec, runs, progress=stop_after_first_epoch)
    interrupted = train_dir(spec, runs)
    assert not (interrupted / "selection.json").exists()
    ensure_nrd(spec, runs)
    last = f"epoch-{spec.training.epochs - 1:04d}.safetensors"
    resumed, reference = load_file(str(interrupted / last)), load_file(str(out / last))
    assert resumed.keys() == reference.keys()
    for name, value in reference.items():
        assert torch.equal(resumed[name], value), name


def test_uncertainty_needs_an_ensemble_and_new_fields_at_their_defaults_keep_old_keys() -> None:
    with pytest.raises(SpecError, match="needs an ensemble"):
        load_spec(SPECS.parent.parent / "specs" / "hmmwv.yaml", None, ["learner.uncertainty.penalty=1.0"])
    spec = toy()
    assert stage_key(spec, ("model",)) == stage_key(toy("model.ensemble=1"), ("model",))
    assert stage_key(spec, ("model",)) != stage_key(toy("model.ensemble=2"), ("model",))


def test_calibration_ranks_every_teacher_forced_position(trained: tuple[AbstractionSpec, Path, Path]) -> None:
    from abstractor.dynamics.sampler import make_tokens
    from abstractor.refine import calibration, spearman

    spec, runs, nrd = trained
    prep = ensure_prepared(spec, runs)
    model, meta = load_model(selected_checkpoint(nrd))
    assert isinstance(model, Ensemble)
    got = calibration(model, meta, prep.dataset, prep.eval_episodes)
    assert set(got) == set(prep.eval_episodes)
    # By hand: each window alone through every member, the mean's RMS error against the recorded step.
    stats, window = meta.normalization.arrays(), model.context_length
    for regime, ep in prep.eval_episodes.items():
        spread, error = [], []
        for k in range(len(ep.ids)):
            z, a = ep.z[k, : int(ep.length[k])].numpy(), ep.a[k, : int(ep.length[k])].numpy()
            for start in range(0, len(z) - window, window):
                tokens = make_tokens(z[start : start + window], a[start : start + window],
                                     meta.projection.context_codes[regime], stats)  # fmt: skip
                target = z[start + 1 : start + window + 1] - z[start : start + window] - stats["delta_mean"]
                target = target / stats["delta_std"]
                with torch.no_grad():
                    outputs = model.member_outputs(torch.from_numpy(tokens)[None])[:, 0]
                spread.append(disagreement(outputs).numpy())
                error.append(((outputs.mean(0).numpy() - target) ** 2).mean(-1) ** 0.5)
        expected = spearman(np.concatenate(spread), np.concatenate(error))
        assert -1.0 <= got[regime] <= 1.0 and got[regime] == pytest.approx(expected, abs=1e-3)


def test_evaluate_prints_an_ensembles_calibration(
    trained: tuple[AbstractionSpec, Path, Path], tmp_path: Path
) -> None:
    from typer.testing import CliRunner

    from abstractor.cli.main import app
    from abstractor.refine import calibration

    spec, runs, nrd = trained
    args = [
        "evaluate",
        str(TOY_NRD),
        "-o",
        "model.ensemble=3",
        "-o",
        "model.bootstrap=true",
        "--runs-dir",
        str(runs),
    ]
    result = CliRunner().invoke(app, [*args, "--json", str(tmp_path / "eval.json")])
    assert result.exit_code == 0, result.output
    assert "Spearm" in result.output, result.output  # the column (its header may be cut to the width)
    rows = json.loads((tmp_path / "eval.json").read_text())["results"]["the spec's evaluation episodes"]
    model, meta = load_model(selected_checkpoint(nrd))
    expected = calibration(model, meta, None, ensure_prepared(spec, runs).eval_episodes)
    assert {r: v["spearman"] for r, v in rows.items()} == expected
