"""The NRD learns: trained on the toy cart, it beats a held state and a ridge-regression model open loop.

The toy cart's velocity decays at a rate set by the regime's damping, so Δv depends on the product of
the context code and v: a linear model of Δz on the tokens cannot represent it, a trained NRD can.
All three models are rolled out by the same `evaluate_rollouts` on every validation episode and ranked
by the spec's selection score S (err/dist at the first horizon, balanced over regimes; lower is
better). Measured on this dataset (4 seeds of training and collection): S of the NRD is 0.15–0.40 × the
ridge model's and about 0.03 × the held state's; the test asks for ≤ 0.6 × the better baseline.

A model whose output is replaced by zeros (Δz = the mean training residual) scores S ≈ 0.09 against
the ridge model's 0.012: the test fails then.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import BaseModel, ConfigDict
from torch.nn import functional as F

from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.checkpoint import load_model
from abstractor.dynamics.evaluate import EvalEpisodes, evaluate_rollouts, load_episodes, round_robin
from abstractor.dynamics.sampler import make_tokens
from abstractor.dynamics.train import Prepared, selected_checkpoint
from abstractor.spec import AbstractionSpec, load_spec
from abstractor.stages import ensure_nrd, ensure_prepared
from tests.conftest import SPECS

# A windowed MLP reaches the margin in 480 steps; the spec's tiny transformer needs about three times
# as many to beat the ridge model on every seed.
OVERRIDES = [
    "collection.episodes.smooth=16",
    "collection.episodes.rough=16",
    "model.plugin=mlp_window",
    "model.params={history: 4, hidden: 64, layers: 2}",
    "training.batch_size=32",
    "training.epochs=8",
    "training.batches_per_epoch=60",
]
MARGIN = 0.6
"""The NRD's S is at most this fraction of the better baseline's (40 % lower)."""
LOSS_DROP = 0.1
"""The last epoch's training loss is at most this fraction of the first's (measured: under 0.005)."""
RIDGE_LAMBDAS = (1e-4, 1e-2, 1.0)
"""Ridge penalties tried, per training window; the baseline keeps the one with the best S."""


class _NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LinearWindow(DynamicsModel):
    """Δz_t (normalized) = [tokens t-h+1..t, 1] @ W: linear in the NRD's own inputs.

    Args:
        weight: Shape: (h * token_dim + 1, n_state).
    """

    def __init__(self, weight: torch.Tensor, history: int, n_state: int, n_action: int, n_context: int):
        super().__init__(_NoParams(), n_state, n_action, n_context)
        self.history = history
        self.weight = torch.nn.Parameter(weight.float(), requires_grad=False)

    @property
    def context_length(self) -> int:
        return self.history

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """Shape: (batch, time, token_dim) -> (batch, time, n_state)."""
        flat = windows(tokens, self.history)
        return torch.cat([flat, torch.ones(*flat.shape[:-1], 1)], dim=-1) @ self.weight


def windows(tokens: torch.Tensor, history: int) -> torch.Tensor:
    """The zero-padded causal window ending at each position, oldest first. Shape: (B, T, h * width)."""
    batch, time, width = tokens.shape
    padded = F.pad(tokens, (0, 0, history - 1, 0))
    return padded.unfold(1, history, 1).transpose(2, 3).reshape(batch, time, history * width)


def baseline(prep: Prepared, weight: np.ndarray, history: int) -> LinearWindow:
    p = prep.projection
    n_context = len(next(iter(p.context_codes.values())))
    return LinearWindow(torch.from_numpy(weight), history, p.n_state, p.n_action, n_context)


def held_state(prep: Prepared, history: int) -> LinearWindow:
    """Δz = 0 in physical units: the normalized residual is the constant −μ_Δ / σ_Δ."""
    stats = prep.normalization.arrays()
    p = prep.projection
    token_dim = p.n_state + p.n_action + len(next(iter(p.context_codes.values())))
    weight = np.zeros((history * token_dim + 1, p.n_state))
    weight[-1] = -stats["delta_mean"] / stats["delta_std"]
    return baseline(prep, weight, history)


def ridge_fits(prep: Prepared, history: int) -> Iterator[LinearWindow]:
    """Closed-form ridge regression of the normalized Δz on every full training window, per λ."""
    stats = prep.normalization.arrays()
    inputs, targets = [], []
    for regime, ids in prep.train_ids.items():
        for episode in ids:
            z, a = prep.cache.get(episode)
            tokens = make_tokens(z[:-1], a[:-1], prep.projection.context_codes[regime], stats)
            flat = windows(torch.from_numpy(tokens)[None], history)[0, history - 1 :]
            inputs.append(flat.double().numpy())
            targets.append(((z[1:] - z[:-1] - stats["delta_mean"]) / stats["delta_std"])[history - 1 :])
    x = np.concatenate(inputs)
    x = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    y = np.concatenate(targets).astype(np.float64)
    penalty = np.eye(x.shape[1])
    penalty[-1, -1] = 0.0  # the bias is not shrunk
    for lam in RIDGE_LAMBDAS:
        yield baseline(prep, np.linalg.solve(x.T @ x + lam * len(x) * penalty, x.T @ y), history)


def score(prep: Prepared, model: DynamicsModel, episodes: dict[str, EvalEpisodes]) -> float:
    report, _ = evaluate_rollouts(prep.spec, model, prep.projection, prep.normalization, episodes)
    return report.score


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[AbstractionSpec, Path, Path]]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    runs = tmp_path_factory.mktemp("runs")
    spec = load_spec(SPECS / "good" / "toy_nrd.yaml", None, OVERRIDES)
    yield spec, runs, ensure_nrd(spec, runs)
    torch.set_num_threads(threads)


def test_training_loss_falls(trained: tuple[AbstractionSpec, Path, Path]) -> None:
    history = [json.loads(line) for line in (trained[2] / "metrics.jsonl").read_text().splitlines()]
    first, last = history[0]["train_loss"], history[-1]["train_loss"]
    assert last <= LOSS_DROP * first, f"training loss fell from {first:.4g} to {last:.4g} only"


def test_nrd_beats_held_state_and_ridge_open_loop(trained: tuple[AbstractionSpec, Path, Path]) -> None:
    spec, runs, out = trained
    prep = ensure_prepared(spec, runs, out)
    nrd, _ = load_model(selected_checkpoint(out), prep.meta)
    every = {
        regime: load_episodes(
            prep.cache, round_robin(prep.dataset, regime, len(prep.dataset.select("val", regime)))
        )
        for regime in prep.eval_regimes
    }
    assert all(len(ep.ids) >= 3 for ep in every.values()), "too few validation episodes to compare"
    history = nrd.context_length
    held = score(prep, held_state(prep, history), every)
    ridge = min(score(prep, model, every) for model in ridge_fits(prep, history))
    mine = score(prep, nrd, every)
    better = min(held, ridge)
    assert mine <= MARGIN * better, (
        f"open-loop S: NRD {mine:.4g}, held state {held:.4g}, ridge {ridge:.4g}; "
        f"the NRD must be at most {MARGIN} × the better baseline"
    )
