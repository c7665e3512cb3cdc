"""The model plugins: contracts, causality, banded receptive fields, rope length, param groups, fitting."""

from __future__ import annotations

from typing import Any

import pytest
import torch
from pydantic import ValidationError

from abstractor import registry as reg
from abstractor.contracts.model import DynamicsModel
from abstractor.testing import ModelContract
from plugins.models.mlp import WindowMLP
from plugins.models.transformer import CausalTransformer, CausalTransformerParams

N_STATE, N_ACTION, N_CONTEXT = 4, 2, 2
TOKEN_DIM = N_STATE + N_ACTION + N_CONTEXT
SMALL = {"n_layer": 2, "n_head": 2, "n_embd": 16, "context": 12}
# An output "does not move" below UNMOVED (masked keys contribute exactly 0 here) and "moves" above MOVED
# (at N(0, 0.02) init a token inside the receptive field moves an output by ≳1e-5).
UNMOVED, MOVED = 1e-9, 1e-7


class TestTransformerContract(ModelContract):
    plugin_name = "causal_transformer"
    params = SMALL


class TestBandedLearnedContract(ModelContract):
    plugin_name = "causal_transformer"
    params = {**SMALL, "position": "learned", "window": 3, "bias": True}


class TestWindowMLPContract(ModelContract):
    plugin_name = "mlp_window"
    params = {"history": 4, "hidden": 16, "layers": 2}


def build(plugin: str, **params: Any) -> DynamicsModel:
    torch.manual_seed(0)
    info = reg.models.get(plugin)
    model = info.obj(info.params.model_validate(params), N_STATE, N_ACTION, N_CONTEXT)
    assert isinstance(model, DynamicsModel)
    return model.eval()


def transformer(**params: Any) -> CausalTransformer:
    model = build("causal_transformer", **{**SMALL, **params})
    assert isinstance(model, CausalTransformer)
    return model


def response(model: DynamicsModel, t: int, time: int = 10) -> torch.Tensor:
    """How much each output position moves when the token at position t changes. Shape: (time,)."""
    tokens = torch.randn(2, time, TOKEN_DIM, generator=torch.Generator().manual_seed(1))
    changed = tokens.clone()
    changed[:, t] += 3.0
    with torch.no_grad():
        return (model(changed) - model(tokens)).abs().amax(dim=(0, 2))


VARIANTS: dict[str, dict[str, Any]] = {
    "full_rope": {},
    "banded_rope": {"window": 3},
    "full_learned": {"position": "learned"},
    "banded_learned": {"position": "learned", "window": 4},
}


@pytest.mark.parametrize("variant", [*VARIANTS, "mlp"])
def test_change_at_t_never_moves_earlier_outputs(variant: str) -> None:
    if variant == "mlp":
        model: DynamicsModel = build("mlp_window", history=3, hidden=16, layers=2)
    else:
        model = transformer(**VARIANTS[variant])
    for t in (0, 4, 9):
        moved = response(model, t)
        assert torch.all(moved[:t] <= UNMOVED), f"position {t} leaked into earlier outputs: {moved}"
        assert moved[t] > MOVED


def test_banded_one_layer_sees_exactly_the_window() -> None:
    window, t = 3, 8
    model = transformer(n_layer=1, window=window)
    assert response(model, t - window)[t] <= UNMOVED  # just outside t-W+1..t
    assert response(model, t - window + 1)[t] > MOVED  # the oldest token inside


def test_banded_receptive_field_grows_with_depth() -> None:
    # Two banded layers reach back 2·(W-1) positions.
    window, t = 3, 8
    model = transformer(n_layer=2, window=window)
    assert response(model, t - 2 * (window - 1))[t] > MOVED
    assert response(model, t - 2 * (window - 1) - 1)[t] <= UNMOVED


def test_mlp_sees_exactly_its_history() -> None:
    model = build("mlp_window", history=3, hidden=16, layers=2)
    assert model.context_length == 3
    assert response(model, 5)[8] <= UNMOVED
    assert response(model, 6)[8] > MOVED


def test_rope_runs_past_context_and_appending_changes_nothing_before() -> None:
    model = transformer(context=8, window=4)
    tokens = torch.randn(2, 20, TOKEN_DIM)
    with torch.no_grad():
        long, short = model(tokens), model(tokens[:, :8])
    assert long.shape == (2, 20, N_STATE)
    torch.testing.assert_close(long[:, :8], short)


def test_learned_positions_reject_sequences_longer_than_context() -> None:
    model = transformer(context=8, position="learned")
    model(torch.randn(1, 8, TOKEN_DIM))
    with pytest.raises(ValueError, match="exceeds context 8"):
        model(torch.randn(1, 9, TOKEN_DIM))


def test_wrong_token_width_is_a_clear_error() -> None:
    for model in (transformer(), build("mlp_window")):
        with pytest.raises(ValueError, match="token"):
            model(torch.randn(1, 4, TOKEN_DIM + 1))


@pytest.mark.parametrize(
    "params",
    [
        {"n_embd": 30, "n_head": 4},  # not divisible
        {"n_embd": 12, "n_head": 4},  # head dim 3, odd for rope
        {"window": 0},
        {"window": 33, "context": 32},
        {"position": "sinusoidal"},
        {"n_layers": 2},  # unknown key
    ],
)
def test_params_rejected(params: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        CausalTransformerParams.model_validate(params)


def test_odd_head_dim_is_fine_with_learned_positions() -> None:
    CausalTransformerParams.model_validate({"n_embd": 12, "n_head": 4, "position": "learned"})


def test_paper_hmmwv_config_has_6_4_million_parameters() -> None:
    params = CausalTransformerParams(
        n_layer=8, n_head=8, n_embd=256, context=128, head_hidden=256, position="learned"
    )
    model = CausalTransformer(params, n_state=15, n_action=3, n_context=2)
    assert model.token_dim == 20 and model.context_length == 128
    assert abs(model.num_parameters() - 6.4e6) < 0.05 * 6.4e6


@pytest.mark.parametrize("model", [transformer(bias=True, position="learned"), build("mlp_window")])
def test_parameter_groups_split_by_dimension_and_cover_everything_once(model: Any) -> None:
    decay, no_decay = model.parameter_groups(0.1)
    assert decay["weight_decay"] == 0.1 and no_decay["weight_decay"] == 0.0
    assert all(p.dim() >= 2 for p in decay["params"]) and all(p.dim() < 2 for p in no_decay["params"])
    grouped = [id(p) for group in (decay, no_decay) for p in group["params"]]
    assert len(grouped) == len(set(grouped))
    assert set(grouped) == {id(p) for p in model.parameters()}
    torch.optim.AdamW(model.parameter_groups(0.1), lr=3e-4, betas=(0.9, 0.95))


def test_transformer_overfits_a_fixed_batch() -> None:
    model = transformer(n_embd=32, context=16).train()
    generator = torch.Generator().manual_seed(2)
    tokens = torch.randn(4, 16, TOKEN_DIM, generator=generator)
    target = torch.randn(4, 16, N_STATE, generator=generator)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(150):
        loss = torch.nn.functional.mse_loss(model(tokens), target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 5, f"loss {losses[0]:.3f} → {losses[-1]:.3f}"


def test_window_mlp_is_a_window_mlp() -> None:
    model = build("mlp_window", history=5, hidden=8, layers=1)
    assert isinstance(model, WindowMLP)
    assert model.num_parameters() == (5 * TOKEN_DIM + 1) * 8 + (8 + 1) * N_STATE
