"""`training.rollout_loss`: the model fed its own predictions for a few steps inside each window."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from abstractor.dynamics.sampler import WindowSampler
from abstractor.dynamics.train_step import rollout_loss
from abstractor.runs import stage_key
from abstractor.spec import load_spec
from abstractor.stages import ensure_nrd, ensure_prepared
from tests.conftest import SPECS

TOY_NRD = SPECS / "good" / "toy_nrd.yaml"


def test_a_model_that_predicts_the_recorded_residuals_has_no_rollout_loss(tmp_path: Path) -> None:
    spec = load_spec(TOY_NRD, None, [])
    prep = ensure_prepared(spec, tmp_path)
    assert not prep.projection.integrals
    batch = WindowSampler(prep.cache, prep.normalization, prep.train_ids, {r: 0.5 for r in prep.regimes},
                          4, 8, 0).sample()  # fmt: skip
    exact = rollout_loss(lambda _: batch.targets, batch.tokens, batch.targets, batch.targets, prep, 3)
    assert float(exact) == pytest.approx(0.0, abs=1e-8)
    # A model that is wrong by a constant drifts: every rolled step adds to the loss.
    biased = batch.targets + 0.5
    one = rollout_loss(lambda _: biased, batch.tokens, batch.targets, biased, prep, 1)
    three = rollout_loss(lambda _: biased, batch.tokens, batch.targets, biased, prep, 3)
    assert float(three) > float(one) > 0


def test_training_with_a_rollout_loss_runs_and_changes_the_model(tmp_path: Path) -> None:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        plain = load_spec(TOY_NRD, None, [])
        rolled = load_spec(
            TOY_NRD, None, ["training.rollout_loss.horizon=2", "training.rollout_loss.weight=0.5"]
        )
        assert stage_key(plain, ("training",)) != stage_key(rolled, ("training",))
        a, b = ensure_nrd(plain, tmp_path), ensure_nrd(rolled, tmp_path)
    finally:
        torch.set_num_threads(before)
    wa, wb = load_file(str(a / "epoch-0000.safetensors")), load_file(str(b / "epoch-0000.safetensors"))
    assert any(not torch.equal(wa[k], wb[k]) for k in wa)
    assert all(torch.isfinite(v).all() for v in wb.values())
