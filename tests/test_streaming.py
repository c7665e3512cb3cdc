"""Streaming inference: the KV cache reproduces a full forward pass; recompute over the receptive field too."""

from __future__ import annotations

import json
import math
from functools import partial

import pytest
import torch

from abstractor.dynamics.evaluate import open_loop
from abstractor.dynamics.projection import Normalization, Projection, channel_weights
from abstractor.dynamics.streaming import RecomputeStreamer, make_streamer
from abstractor.env.nrd_provider import NRDProvider
from abstractor.env.provider import WarmStart
from abstractor.errors import UsageError
from abstractor.spec import load_spec
from plugins.models.transformer import CausalTransformer, CausalTransformerParams
from plugins.models.transformer_stream import SLOT_MAJOR_MAX, TransformerStreamer
from tests.conftest import ROOT


def unit_scale(model: CausalTransformer) -> CausalTransformer:
    """Weights of 1/sqrt(fan-in), so that outputs are O(1) and a 1e-4 tolerance means something."""
    for module in model.modules():
        if isinstance(module, torch.nn.Linear):
            torch.nn.init.normal_(module.weight, 0.0, module.in_features**-0.5)
    return model.eval()


def hmmwv_default_model(window: int | None = None) -> CausalTransformer:
    """The default HMMWV model architecture (3-token window; or `window`), fresh weights."""
    spec = load_spec(
        ROOT / "specs" / "hmmwv.yaml", overrides=[] if window is None else [f"model.params.window={window}"]
    )
    assert spec.model is not None and spec.model.plugin == "causal_transformer"
    torch.manual_seed(0)
    return unit_scale(CausalTransformer(CausalTransformerParams.model_validate(spec.model.params), 15, 3, 2))


def small(window: int = 4, layers: int = 2, position: str = "rope") -> CausalTransformer:
    torch.manual_seed(1)
    params = CausalTransformerParams(n_layer=layers, n_head=2, n_embd=16, context=16, position=position,  # type: ignore[arg-type]
                                     window=window if position == "rope" else None)  # fmt: skip
    return unit_scale(CausalTransformer(params, 3, 2, 1))


@torch.no_grad()
@pytest.mark.parametrize(("window", "field"), [(None, 9), (8, 29)])  # the default, and an 8-token window
def test_streamed_rollout_of_the_hmmwv_default_model_equals_a_full_forward_pass(
    window: int | None, field: int
) -> None:
    model = hmmwv_default_model(window)
    assert model.params.window is not None and model.receptive_field == field
    streamer = make_streamer(model, 4)
    assert isinstance(streamer, TransformerStreamer)
    generator = torch.Generator().manual_seed(0)
    history = torch.randn(4, 20, model.token_dim, generator=generator)
    actions = torch.randn(4, 500, 3, generator=generator)
    code = torch.tensor([1.0, 0.0]).expand(4, 2)
    streamer.reset(torch.arange(4), history)
    z = history[:, -1, :15].clone()
    tokens, outputs = [], []
    for t in range(500):  # autoregressive: each prediction becomes the next state
        token = torch.cat([z, actions[:, t], code], dim=1)
        out = streamer.step(token)
        tokens.append(token)
        outputs.append(out)
        z = z + 0.1 * out
    assert torch.isfinite(z).all()
    streamed = torch.stack(outputs, dim=1)  # (4, 500, 15)
    full = model(torch.cat([history, torch.stack(tokens, dim=1)], dim=1))[:, 20:]
    assert full.abs().mean() > 0.1  # outputs of order one
    assert (streamed - full).abs().max().item() < 1e-4
    # Recomputing the receptive field every step gives the same outputs on the same tokens.
    recompute = make_streamer(model, 4, "recompute")
    assert isinstance(recompute, RecomputeStreamer) and recompute.k == field
    recompute.reset(torch.arange(4), history)
    again = torch.stack([recompute.step(token) for token in tokens], dim=1)
    assert (again - full).abs().max().item() < 1e-4


@torch.no_grad()
@pytest.mark.parametrize("window", [4, 14])  # a slot-major and a batch-major cache
def test_a_restarted_sequence_forgets_its_past_and_the_others_are_untouched(window: int) -> None:
    model = small(window=window)
    assert make_streamer(model, 1).slot_major == (window <= SLOT_MAJOR_MAX)  # type: ignore[attr-defined]
    generator = torch.Generator().manual_seed(2)
    seq = torch.randn(3, 60, model.token_dim, generator=generator)
    fresh = torch.randn(1, 30, model.token_dim, generator=generator)
    streamer = make_streamer(model, 3)
    streamer.reset(torch.arange(3), seq[:, :0])
    before = torch.stack([streamer.step(seq[:, t]) for t in range(30)], dim=1)
    streamer.reset(torch.tensor([1]), fresh[:, :6])  # env 1 restarts from 6 history tokens
    after = []
    for t in range(24):
        token = seq[:, 30 + t].clone()
        token[1] = fresh[0, 6 + t]
        after.append(streamer.step(token))
    after_t = torch.stack(after, dim=1)
    full = model(seq)
    torch.testing.assert_close(before, full[:, :30], atol=1e-5, rtol=0)
    torch.testing.assert_close(after_t[[0, 2]], full[[0, 2], 30:54], atol=1e-5, rtol=0)
    torch.testing.assert_close(after_t[1], model(fresh[:, :30])[0, 6:], atol=1e-5, rtol=0)


@torch.no_grad()
def test_rotary_positions_are_relative_even_far_from_zero() -> None:
    model = small()
    tokens = torch.randn(2, 12, model.token_dim, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(model(tokens, start=10**7), model(tokens), atol=1e-5, rtol=0)


@torch.no_grad()
def test_recompute_with_fewer_tokens_than_the_receptive_field_differs() -> None:
    model = small(window=4, layers=3)  # receptive field 10
    tokens = torch.randn(2, 40, model.token_dim, generator=torch.Generator().manual_seed(4))
    short = RecomputeStreamer(model, 2, 4)
    short.reset(torch.arange(2), tokens[:, :20])
    out = torch.stack([short.step(tokens[:, t]) for t in range(20, 40)], dim=1)
    assert (out - model(tokens)[:, 20:]).abs().max().item() > 1e-2


def test_only_rotary_banded_transformers_stream() -> None:
    assert small(position="learned").streamer(2) is None
    with pytest.raises(UsageError, match="cannot stream"):
        make_streamer(small(position="learned"), 2, "stream")
    assert isinstance(make_streamer(small(position="learned"), 2), RecomputeStreamer)
    assert isinstance(make_streamer(small(), 2, k=4), RecomputeStreamer)  # an explicit k recomputes


@torch.no_grad()
def test_nrd_provider_streams_and_recomputes_the_same_dynamics() -> None:
    model = small(window=4, layers=2)
    projection = Projection(("x", "y", "z"), ("s.x", "s.y", "s.z"), (False,) * 3, ("u", "v"), ("c.u", "c.v"),
                            (-1.0, -1.0), (1.0, 1.0), {"flat": (1.0,), "soft": (0.0,)})  # fmt: skip
    norm = Normalization((0.1, 0.0, -0.1), (1.0, 2.0, 0.5), (0.0, 0.0), (1.0, 1.0), (0.0,) * 3, (0.05,) * 3,
                         {"flat": (1.0,) * 3})  # fmt: skip
    generator = torch.Generator().manual_seed(5)
    warm = WarmStart(z=torch.randn(4, 12, 3, generator=generator), a=torch.randn(4, 12, 2, generator=generator),
                     regime=torch.tensor([0, 1, 0, 1]), derived={}, seed=torch.zeros(4, dtype=torch.long))  # fmt: skip
    actions = torch.rand(100, 4, 2, generator=generator) * 2 - 1
    paths = []
    for mode in ("stream", "recompute"):
        provider = NRDProvider(model, projection, norm, {}, ("flat", "soft"), 4, 0.01, mode=mode)  # type: ignore[arg-type]
        provider.reset(torch.arange(4), warm)
        path = []
        for t, action in enumerate(actions):
            if t == 50:
                provider.reset(torch.tensor([2]), warm.__class__(warm.z[:1], warm.a[:1], warm.regime[:1], {},
                                                                 warm.seed[:1]))  # fmt: skip
            provider.step(action)
            path.append(provider.z.clone())
        paths.append(torch.stack(path))
    assert type(NRDProvider(model, projection, norm, {}, ("flat",), 1, 0.01).streamer) is TransformerStreamer
    torch.testing.assert_close(paths[0], paths[1], atol=1e-5, rtol=0)
    assert paths[0].std() > 0


@torch.no_grad()
def test_state_bounds_clip_nrd_rollouts_in_the_provider_and_open_loop() -> None:
    model = small(window=4, layers=2)
    bounded = Projection(("x", "y", "z"), ("s.x", "s.y", "s.z"), (False,) * 3, ("u", "v"), ("c.u", "c.v"),
                         (-1.0, -1.0), (1.0, 1.0), {"flat": (1.0,)}, state_low=(-0.05, -math.inf, -math.inf),
                         state_high=(math.inf, math.inf, 0.2))  # fmt: skip
    old = {k: v for k, v in json.loads(bounded.to_json()).items() if k not in ("state_low", "state_high")}
    free = Projection.from_json(json.dumps(old))  # a checkpoint written before bounds existed
    assert free.state_bounds() is None and Projection.from_json(bounded.to_json()) == bounded
    # A model drifting -x and +z by a constant every step.
    norm = Normalization((0.0,) * 3, (1.0,) * 3, (0.0, 0.0), (1.0, 1.0), (-0.01, 0.0, 0.01), (1e-6,) * 3,
                         {"flat": (1.0,) * 3})  # fmt: skip
    warm = WarmStart(z=torch.zeros(2, 12, 3), a=torch.zeros(2, 12, 2), regime=torch.zeros(2, dtype=torch.long),
                     derived={}, seed=torch.zeros(2, dtype=torch.long))  # fmt: skip
    ends = []
    for projection in (free, bounded):
        provider = NRDProvider(model, projection, norm, {}, ("flat",), 2, 0.01)
        provider.reset(torch.arange(2), warm)
        for _ in range(40):
            provider.step(torch.zeros(2, 2))
        ends.append(provider.z.clone())
    torch.testing.assert_close(ends[0][:, 0], torch.full((2,), -0.4), atol=1e-3, rtol=0)
    torch.testing.assert_close(ends[1][:, 0], torch.full((2,), -0.05), atol=1e-6, rtol=0)  # clipped at low
    torch.testing.assert_close(ends[1][:, 2], torch.full((2,), 0.2), atol=1e-6, rtol=0)  # and at high
    pred = open_loop(model, norm, torch.zeros(2, 48, 3), torch.zeros(2, 48, 2), (1.0,), seed_len=8, steps=40,
                     bounds=bounded.state_bounds())  # fmt: skip
    torch.testing.assert_close(pred[:, -1], ends[1], atol=1e-6, rtol=0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@torch.no_grad()
def test_cuda_graph_replay_equals_eager_streaming() -> None:
    model = small().cuda()
    tokens = torch.randn(3, 40, model.token_dim, device="cuda")
    graphed = make_streamer(model, 3, cuda_graph=True)
    eager = make_streamer(model, 3)
    for s in (graphed, eager):
        s.reset(torch.arange(3, device="cuda"), tokens[:, :5])
    for t in range(5, 40):
        torch.testing.assert_close(
            graphed.step(tokens[:, t]).clone(), eager.step(tokens[:, t]), atol=1e-5, rtol=0
        )


@torch.no_grad()
@pytest.mark.parametrize("window", [5, 14])
def test_the_graph_safe_step_indexes_the_cache_from_the_device_counter_identically(window: int) -> None:
    model = small(window=window)
    tokens = torch.randn(2, 50, model.token_dim, generator=torch.Generator().manual_seed(6))
    outs = []
    for graph_safe in (False, True):
        streamer = make_streamer(model, 2)
        assert isinstance(streamer, TransformerStreamer) and streamer.ring == (5 if window == 5 else 16)
        streamer.graph_safe = graph_safe
        streamer.reset(torch.arange(2), tokens[:, :3])
        outs.append(torch.stack([streamer.step(tokens[:, t]) for t in range(3, 50)], dim=1))
    torch.testing.assert_close(outs[0], outs[1], atol=1e-6, rtol=0)
    torch.testing.assert_close(outs[0], model(tokens)[:, 3:], atol=1e-5, rtol=0)


@torch.no_grad()
def test_integrated_channels_follow_the_trapezoid_of_the_predicted_rates() -> None:
    model = small(window=4, layers=2)
    plain = Projection(("x", "v", "w"), ("s.x", "s.v", "s.w"), (False,) * 3, ("u", "v"), ("c.u", "c.v"),
                       (-1.0, -1.0), (1.0, 1.0), {"flat": (1.0,)})  # fmt: skip
    integrated = Projection(*[getattr(plain, f) for f in ("state_names", "state_signals", "circular",
                            "action_names", "action_signals", "action_low", "action_high", "context_codes")],
                            integrals=((0, 1),))  # fmt: skip
    assert Projection.from_json(integrated.to_json()) == integrated
    old = {k: v for k, v in json.loads(plain.to_json()).items() if k != "integrals"}
    assert Projection.from_json(json.dumps(old)).integrals == ()  # a checkpoint written before integrals
    norm = Normalization((0.0,) * 3, (1.0,) * 3, (0.0, 0.0), (1.0, 1.0), (0.0, 0.02, 0.0), (0.1,) * 3,
                         {"flat": (1.0,) * 3})  # fmt: skip
    dt = 0.05
    warm = WarmStart(z=torch.rand(2, 12, 3, generator=torch.Generator().manual_seed(4)), a=torch.zeros(2, 12, 2),
                     regime=torch.zeros(2, dtype=torch.long), derived={}, seed=torch.zeros(2, dtype=torch.long))  # fmt: skip
    paths = []
    for projection in (plain, integrated):
        provider = NRDProvider(model, projection, norm, {}, ("flat",), 2, dt)
        provider.reset(torch.arange(2), warm)
        path = [provider.z.clone()]
        for _ in range(30):
            provider.step(torch.zeros(2, 2))
            path.append(provider.z.clone())
        paths.append(torch.stack(path, dim=1))
    free, tied = paths
    # x is the integral of v, step by step: x_{t+1} = x_t + dt (v_t + v_{t+1}) / 2 ...
    torch.testing.assert_close(
        tied[:, 1:, 0], tied[:, :-1, 0] + 0.5 * dt * (tied[:, :-1, 1] + tied[:, 1:, 1])
    )
    # ... and not what the model predicts for it.
    assert (
        free[:, 1:, 0] - free[:, :-1, 0] - 0.5 * dt * (free[:, :-1, 1] + free[:, 1:, 1])
    ).abs().max() > 1e-3
    # Open loop does the same.
    z = torch.cat([warm.z, torch.zeros(2, 30, 3)], dim=1)
    pred = open_loop(model, norm, z, torch.zeros(2, 42, 2), (1.0,), seed_len=12, steps=30,
                     integrate=partial(integrated.integrate, dt=dt))  # fmt: skip
    torch.testing.assert_close(pred[:, 11:], tied, atol=1e-5, rtol=0)
    # The integrated channel gets no loss weight; the others keep mean 1 over all channels.
    weights = channel_weights("none", norm, integrated.state_names, {}, ["flat"], integrated=[0])
    assert weights[0] == 0 and weights[1:].tolist() == [1.5, 1.5]
