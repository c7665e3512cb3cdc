"""The NRD training stage: projection and normalization, loss weights, the window sampler, training,
checkpoints, resume after kill -9, and the train/evaluate commands.

Pure logic runs on `FakeDataset`, an in-memory dataset whose first state channel is a clock
(1000 · episode id + sample index), so every window can be traced back to its episode and start.
Training runs on the toy cart (`tests/specs/good/toy_nrd.yaml`), trained once per module.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from typer.testing import CliRunner

from abstractor import registry as reg
from abstractor.cli.main import app
from abstractor.contracts.backend import Signal, SignalCatalog
from abstractor.contracts.model import DynamicsModel
from abstractor.data import collect, open_dataset
from abstractor.data.dataset import EpisodeRecord
from abstractor.dynamics.checkpoint import FORMAT, load_model, load_state, read_meta
from abstractor.dynamics.evaluate import load_episodes, one_step_errors, open_loop
from abstractor.dynamics.projection import (
    STD_FLOOR,
    Normalization,
    Projection,
    channel_weights,
    compute_normalization,
)
from abstractor.dynamics.sampler import EpisodeCache, WindowSampler, make_tokens, split_batch
from abstractor.dynamics.train import selected_checkpoint, train_dir
from abstractor.dynamics.train_selection import _select
from abstractor.dynamics.train_step import perturb_states
from abstractor.errors import UsageError
from abstractor.spec import AbstractionSpec, load_spec
from abstractor.stages import ensure_nrd, ensure_prepared
from tests.conftest import ROOT, SPECS

TOY_NRD = SPECS / "good" / "toy_nrd.yaml"
TOY = SPECS / "good" / "toy.yaml"
TIMING = ("train_time_s", "rollout_time_s")
Trained = tuple[AbstractionSpec, Path, Path]


def toy_nrd(*overrides: str) -> AbstractionSpec:
    return load_spec(TOY_NRD, None, list(overrides))


def invoke(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.output


@pytest.fixture(scope="module", autouse=True)
def one_thread() -> Iterator[None]:
    """The models here are tiny: intra-op threads only add synchronisation (milliseconds per op on a
    busy machine). The killed subprocess of the resume test runs with one thread as well."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def trained(one_thread: None, tmp_path_factory: pytest.TempPathFactory) -> Trained:
    """The toy NRD trained uninterrupted: (spec, runs dir, training dir)."""
    runs = tmp_path_factory.mktemp("runs")
    spec = toy_nrd()
    return spec, runs, ensure_nrd(spec, runs)


# -- an in-memory dataset ---------------------------------------------------------------------------


def wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


class FakeDataset:
    """What Projection, EpisodeCache and WindowSampler read of a `Dataset`, computed on demand.

    Episode i, sample t: s.clock = 1000 i + t; s.angle = a wrapped angle turning 0.2..0.4 rad per
    sample; s.vel = sin(0.1 t + i); command c.u = cos(0.2 t + i). `reads` counts episode reads.
    """

    def __init__(self, lengths: Mapping[str, list[int]]) -> None:
        self.catalog = SignalCatalog(
            (
                Signal("s.clock", "1", "1000 · episode + sample"),
                Signal("s.angle", "rad", "wrapped angle", circular=True),
                Signal("s.vel", "m/s", "a velocity"),
                Signal("c.u", "1", "a command", "command", bounds=(-1.0, 1.0)),
            )
        )
        self.command_names = ("c.u",)
        records: list[EpisodeRecord] = []
        for regime, regime_lengths in lengths.items():
            for length in regime_lengths:
                records.append(EpisodeRecord(len(records), regime, "train", "f", length, 0, 0, False))
        self.episodes = tuple(records)
        self.reads = 0

    def ids(self, regime: str) -> list[int]:
        return [r.id for r in self.episodes if r.regime == regime]

    @staticmethod
    def angle(i: int, t: np.ndarray) -> np.ndarray:
        """The unwrapped angle of episode i."""
        return 0.3 * t + 2.0 * np.sin(0.05 * t) + i

    def episode(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        self.reads += 1
        t = np.arange(self.episodes[i].length, dtype=np.float64)
        u = np.cos(0.2 * t + i)
        signals = np.stack([1000.0 * i + t, wrap(self.angle(i, t)), np.sin(0.1 * t + i), u], axis=1)
        return signals, u[:, None]


FAKE_PROJECTION = Projection(
    state_names=("clock", "angle", "vel"),
    state_signals=("s.clock", "s.angle", "s.vel"),
    circular=(False, True, False),
    action_names=("u",),
    action_signals=("c.u",),
    action_low=(-1.0,),
    action_high=(1.0,),
    context_codes={"a": (1.0, 0.0), "b": (0.0, 1.0)},
)


def fake(lengths: Mapping[str, list[int]] | None = None) -> tuple[FakeDataset, EpisodeCache, Normalization]:
    data = FakeDataset(lengths or {"a": [40 + 3 * k for k in range(8)] + [8, 60], "b": [45, 50, 55, 70]})
    cache = EpisodeCache(data, FAKE_PROJECTION)  # type: ignore[arg-type]
    norm = compute_normalization(FAKE_PROJECTION, data, range(len(data.episodes)))  # type: ignore[arg-type]
    return data, cache, norm


def state_of(tokens: torch.Tensor, norm: Normalization) -> np.ndarray:
    """De-normalized states of tokens, in float64."""
    n = len(norm.state_mean)
    return tokens[..., :n].double().numpy() * np.asarray(norm.state_std) + np.asarray(norm.state_mean)


def delta_of(targets: torch.Tensor, norm: Normalization) -> np.ndarray:
    """De-normalized residuals Δz of normalized targets, in float64."""
    return targets.double().numpy() * np.asarray(norm.delta_std) + np.asarray(norm.delta_mean)


# -- 1. projection, tokens, residual targets, normalization ------------------------------------------


def test_circular_channels_are_unwrapped_per_episode_before_deltas() -> None:
    data, _, norm = fake()
    for i in (0, 3, 9):
        signals, _ = data.episode(i)
        assert np.abs(np.diff(signals[:, 1])).max() > np.pi  # the raw signal does wrap
        z, a = FAKE_PROJECTION.project(data, i)  # type: ignore[arg-type]
        t = np.arange(len(z))
        assert z.dtype == a.dtype == np.float32 and a.shape == (len(z), 1)
        # Per episode: each starts at its own wrapped value and continues without 2π jumps.
        expected = FakeDataset.angle(i, t) - FakeDataset.angle(i, t[:1]) + wrap(FakeDataset.angle(i, t[:1]))
        np.testing.assert_allclose(z[:, 1], expected, atol=1e-4)
        assert -np.pi <= z[0, 1] < np.pi
    deltas = np.concatenate([np.diff(FakeDataset.angle(r.id, np.arange(r.length))) for r in data.episodes])
    assert norm.delta_mean[1] == pytest.approx(deltas.mean(), abs=1e-5)
    assert norm.delta_std[1] == pytest.approx(deltas.std(), abs=1e-5)
    assert norm.delta_std[1] < 0.1  # a wrapped difference would be ±2π
    assert norm.delta_std[0] == STD_FLOOR and norm.delta_mean[0] == 1.0  # the clock: Δ = 1 exactly


def test_tokens_round_trip_to_states_actions_and_code() -> None:
    _, cache, norm = fake()
    z, a = cache.get(4)
    stats = norm.arrays()
    tokens = make_tokens(z, a, (0.0, 1.0), stats)
    assert tokens.shape == (len(z), 3 + 1 + 2) and tokens.dtype == np.float32
    np.testing.assert_allclose(state_of(torch.from_numpy(tokens), norm), z, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(tokens[:, 3] * stats["action_std"] + stats["action_mean"], a[:, 0], atol=1e-6)
    np.testing.assert_array_equal(tokens[:, 4:], np.tile([0.0, 1.0], (len(z), 1)))
    batched = make_tokens(np.stack([z, z]), np.stack([a, a]), (), stats)  # many sequences, no context
    assert batched.shape == (2, len(z), 4)
    np.testing.assert_array_equal(batched[1], tokens[:, :4])


class Oracle(DynamicsModel):
    """Predicts the exact normalized residual of FakeDataset episodes, found by the clock channel."""

    def __init__(self, cache: EpisodeCache, norm: Normalization, window: int) -> None:
        super().__init__(reg.NoParams(), 3, 1, 2)
        self.cache, self.norm, self.window = cache, norm, window

    @property
    def context_length(self) -> int:
        return self.window

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        clock = np.rint(state_of(tokens, self.norm)[..., 0]).astype(int)
        out = np.zeros((*tokens.shape[:2], 3))
        for index in np.ndindex(*clock.shape):
            z, _ = self.cache.get(int(clock[index] // 1000))
            t = clock[index] % 1000
            out[index] = z[t + 1] - z[t]
        normalized = (out - np.asarray(self.norm.delta_mean)) / np.asarray(self.norm.delta_std)
        return torch.from_numpy(normalized.astype(np.float32))


def test_exact_residuals_reproduce_the_next_state() -> None:
    data, cache, norm = fake()
    sampler = WindowSampler(cache, norm, {"a": data.ids("a"), "b": data.ids("b")}, {"a": 0.5, "b": 0.5},
                            batch_size=16, window=8, seed=0)  # fmt: skip
    batch = sampler.sample()
    z = state_of(batch.tokens, norm)
    nxt = z + delta_of(batch.targets, norm)  # z[t] + Δz[t]
    atol = np.array([2e-3, 2e-5, 2e-5])  # the clock (~10⁴) carries float32 rounding of its tokens
    assert (np.abs(nxt[:, :-1] - z[:, 1:]) <= atol).all()  # the next token's state
    for row in range(len(z)):  # and the last one against the episode
        clock = round(z[row, -1, 0])
        episode, _ = cache.get(clock // 1000)
        assert (np.abs(nxt[row, -1] - episode[clock % 1000 + 1]) <= atol).all(), row
    # Open loop: a model predicting the target exactly rolls the recorded episodes out exactly.
    ids = [2, 11]
    zs = torch.from_numpy(np.stack([cache.get(i)[0][:45] for i in ids]))
    acts = torch.from_numpy(np.stack([cache.get(i)[1][:45] for i in ids]))
    pred = open_loop(Oracle(cache, norm, 8), norm, zs, acts, (1.0, 0.0), seed_len=8, steps=36)
    assert pred.shape == (2, 44, 3)
    torch.testing.assert_close(pred, zs[:, :44], atol=2e-3, rtol=1e-6)
    # Level 1: zero one-step error; an episode of window + 1 samples holds exactly one window.
    _, cache, norm = fake({"a": [9, 30], "b": [8]})
    episodes = {"a": load_episodes(cache, [0]), "b": load_episodes(cache, [2])}
    oracle = Oracle(cache, norm, 8)
    errors = one_step_errors(oracle, FAKE_PROJECTION, norm, episodes, torch.ones(3), "mse", 1.0)
    assert set(errors) == {"a"} and set(errors["a"]) == {"loss", "clock", "angle", "vel"}  # b: too short
    assert errors["a"]["loss"] < 1e-6 and errors["a"]["angle"] < 1e-6


def test_projection_and_normalization_json_round_trip(trained: Trained) -> None:
    spec, runs, out = trained
    dataset = open_dataset(collect(spec, runs).path)
    projection = Projection.from_spec(spec, dataset)
    assert projection.state_names == ("x", "v", "yaw_rate", "heading")
    assert projection.circular == (False, False, False, True)  # from the catalog: cart.heading
    assert projection.action_low == (-1.0, 0.0) and projection.action_high == (1.0, 1.0)
    assert projection.context_codes == {"smooth": (1.0, 0.0), "rough": (0.0, 1.0), "icy": (1.0, 0.0)}
    assert (projection.n_state, projection.n_action, projection.n_context) == (4, 2, 2)
    assert Projection.from_json(projection.to_json()) == projection
    unbounded = replace(FAKE_PROJECTION, action_low=(-math.inf,), context_codes={})
    assert Projection.from_json(unbounded.to_json()) == unbounded and unbounded.n_context == 0
    norm = Normalization.from_json((out / "normalization.json").read_text())
    assert Normalization.from_json(norm.to_json()) == norm
    assert sorted(norm.delta_var_by_regime) == ["rough", "smooth"]


def test_normalization_matches_direct_statistics(trained: Trained) -> None:
    spec, runs, out = trained
    dataset = open_dataset(collect(spec, runs).path)
    projection = Projection.from_spec(spec, dataset)
    # In the order training streams them: by regime of the domain mix, then by id.
    train_ids = [r.id for regime in ("smooth", "rough") for r in dataset.select("train", regime)]
    norm = compute_normalization(projection, dataset, train_ids)
    assert norm == Normalization.from_json((out / "normalization.json").read_text())
    series = [projection.project(dataset, i) for i in train_ids]
    z = np.concatenate([s[0] for s in series]).astype(np.float64)
    a = np.concatenate([s[1][:-1] for s in series]).astype(np.float64)  # a[T-1] is never applied
    d = np.concatenate([np.diff(s[0].astype(np.float64), axis=0) for s in series])
    for mine, direct in ((norm.state_mean, z.mean(0)), (norm.state_std, z.std(0)),
                         (norm.action_mean, a.mean(0)), (norm.action_std, a.std(0)),
                         (norm.delta_mean, d.mean(0)), (norm.delta_std, d.std(0))):  # fmt: skip
        np.testing.assert_allclose(mine, direct, rtol=1e-6, atol=1e-9)
    rough = [k for k, i in enumerate(train_ids) if dataset.episodes[i].regime == "rough"]
    d_rough = np.concatenate([np.diff(series[k][0].astype(np.float64), axis=0) for k in rough])
    np.testing.assert_allclose(norm.delta_var_by_regime["rough"], d_rough.var(0), rtol=1e-6, atol=1e-12)
    with pytest.raises(UsageError, match="no training episodes"):
        compute_normalization(projection, dataset, [])


# -- 2. channel weights -------------------------------------------------------------------------------


def test_channel_weights() -> None:
    norm = Normalization(
        state_mean=(0.0,) * 3, state_std=(1.0,) * 3, action_mean=(0.0,), action_std=(1.0,),
        delta_mean=(0.0,) * 3, delta_std=(1.0, 2.0, 3.0),
        delta_var_by_regime={"flat": (1.0, 1.0, 9.0), "soft": (3.0, 7.0, 9.0), "bumpy": (1e6, 1e6, 1e6)},
    )  # fmt: skip
    names = ("a", "b", "c")
    none = channel_weights("none", norm, names, {"a": 5.0}, ["flat", "soft"])
    assert none.dtype == np.float32 and none.tolist() == [1.0, 1.0, 1.0]
    explicit = channel_weights("explicit", norm, names, {"a": 2.0, "b": 4.0}, ["flat", "soft"])
    np.testing.assert_allclose(explicit, np.array([2.0, 4.0, 1.0]) / (7 / 3), rtol=1e-6)
    assert explicit.mean() == pytest.approx(1.0)
    # w_j = σ_ref,j² / mean_d σ²_{j,d} over the given regimes (bumpy is not one) = (1/2, 4/4, 9/9).
    balanced = channel_weights("equal_domain_combined_std", norm, names, {}, ["flat", "soft"])
    raw = np.array([1 / 2, 4 / 4, 9 / 9])
    np.testing.assert_allclose(balanced, raw / raw.mean(), rtol=1e-6)
    assert balanced.mean() == pytest.approx(1.0)
    single = channel_weights("equal_domain_combined_std", norm, names, {}, ["soft"])
    raw = np.array([1 / 3, 4 / 7, 9 / 9])
    np.testing.assert_allclose(single, raw / raw.mean(), rtol=1e-6)


# -- 3. batches and the sampler -----------------------------------------------------------------------


def test_split_batch_fixed_ratios() -> None:
    assert split_batch(64, {"flat": 0.75, "soft": 0.25}) == {"flat": 48, "soft": 16}
    thirds = split_batch(10, {"a": 1 / 3, "b": 1 / 3, "c": 1 / 3})
    assert sum(thirds.values()) == 10 and sorted(thirds.values()) == [3, 3, 4]
    assert split_batch(8, {"a": 0.99, "b": 0.01}) == {"a": 7, "b": 1}  # every regime at least one row
    assert split_batch(5, {"a": 1.0}) == {"a": 5}


def test_state_noise_targets_lead_from_the_noisy_states_back_to_the_recorded_next_states() -> None:
    data, cache, norm = fake()
    sampler = WindowSampler(cache, norm, {"a": data.ids("a")}, {"a": 1.0}, batch_size=16, window=8, seed=2)
    batch = sampler.sample()
    gain = torch.from_numpy((np.asarray(norm.state_std) / np.asarray(norm.delta_std)).astype(np.float32))
    torch.manual_seed(0)
    tokens, targets = perturb_states(batch.tokens, batch.targets, 3, 0.05, gain)
    assert not torch.equal(tokens[..., :3], batch.tokens[..., :3])
    assert torch.equal(tokens[..., 3:], batch.tokens[..., 3:])  # actions and context untouched
    clean_next = state_of(batch.tokens, norm) + delta_of(batch.targets, norm)
    noisy_next = state_of(tokens, norm) + delta_of(targets, norm)
    np.testing.assert_allclose(noisy_next, clean_next, atol=2e-3, rtol=1e-5)  # the same next state
    torch.manual_seed(0)
    again, _ = perturb_states(batch.tokens, batch.targets, 3, 0.05, gain)
    assert torch.equal(again, tokens)  # seeded by torch's generator


def test_sampler_batches_regimes_and_training_windows_only() -> None:
    data, cache, norm = fake()
    train_ids = {"a": [*data.ids("a")[:7], 8], "b": data.ids("b")[:3]}  # id 8 is 8 samples long
    sampler = WindowSampler(cache, norm, train_ids, {"a": 0.75, "b": 0.25}, batch_size=64, window=8, seed=1)
    assert sampler.rows == {"a": 48, "b": 16} and sampler.regimes == ("a", "b")
    seen: set[int] = set()
    for _ in range(10):
        batch = sampler.sample()
        assert batch.tokens.shape == (64, 8, 6) and batch.targets.shape == (64, 8, 3)
        assert batch.tokens.dtype == batch.targets.dtype == torch.float32
        assert batch.regime.tolist() == [0] * 48 + [1] * 16
        np.testing.assert_array_equal(batch.tokens[:48, :, 4:], np.broadcast_to([1.0, 0.0], (48, 8, 2)))
        np.testing.assert_array_equal(batch.tokens[48:, :, 4:], np.broadcast_to([0.0, 1.0], (16, 8, 2)))
        clock = np.rint(state_of(batch.tokens, norm)[..., 0]).astype(int)
        episode, start = clock // 1000, clock % 1000
        assert (episode == episode[:, :1]).all() and (np.diff(start, axis=1) == 1).all()
        for row, regime in enumerate(["a"] * 48 + ["b"] * 16):
            i = int(episode[row, 0])
            assert i in train_ids[regime] and i != 8, (row, i)
            assert start[row, -1] + 1 < data.episodes[i].length  # the target's next state exists
        seen |= set(episode[:, 0].tolist())
    assert seen == (set(train_ids["a"]) | set(train_ids["b"])) - {8}
    with pytest.raises(UsageError, match="regime 'a' has no training episode longer than the window"):
        WindowSampler(cache, norm, {"a": [8]}, {"a": 1.0}, batch_size=4, window=8, seed=0)
    # Uniform over every valid start: episodes of 12 and 20 samples hold 4 and 12 windows of 8.
    _, cache, norm = fake({"a": [12, 20], "b": [9]})
    sampler = WindowSampler(cache, norm, {"a": [0, 1], "b": [2]}, {"a": 0.8, "b": 0.2}, 10, 8, seed=2)
    clocks = np.concatenate([
        np.rint(state_of(sampler.sample().tokens, norm)[:, 0, 0]).astype(int) for _ in range(150)
    ])  # fmt: skip
    starts = {i: set((clocks[clocks // 1000 == i] % 1000).tolist()) for i in range(3)}
    assert starts == {0: {0, 1, 2, 3}, 1: set(range(12)), 2: {0}}
    assert np.mean(clocks[clocks // 1000 < 2] // 1000 == 0) == pytest.approx(0.25, abs=0.05)


def test_sampler_determinism_and_resume() -> None:
    data, cache, norm = fake()
    ids = {"a": data.ids("a"), "b": data.ids("b")}

    def sampler(seed: int) -> WindowSampler:
        return WindowSampler(cache, norm, ids, {"a": 0.5, "b": 0.5}, batch_size=8, window=8, seed=seed)

    def same(x: Any, y: Any) -> bool:
        return all(torch.equal(getattr(x, k), getattr(y, k)) for k in ("tokens", "targets", "regime"))

    first, second, other = sampler(3), sampler(3), sampler(4)
    batches = [first.sample() for _ in range(4)]
    assert all(same(b, second.sample()) for b in batches)
    assert not same(batches[0], other.sample())
    resumed = sampler(3)
    resumed.sample()
    state = json.loads(json.dumps(resumed.state()))  # JSON-serialisable, as in state.pt
    fresh = sampler(99)
    fresh.set_state(state)
    assert all(same(b, fresh.sample()) for b in batches[1:])


def test_episode_cache_streams_within_its_memory_bound() -> None:
    data, _, norm = fake({"a": [200] * 30, "b": [150 + k for k in range(30)]})
    sizes = [sum(x.nbytes for x in FAKE_PROJECTION.project(data, i)) for i in range(60)]  # type: ignore[arg-type]
    data.reads = 0
    cache = EpisodeCache(data, FAKE_PROJECTION, max_bytes=2 * sizes[0])  # type: ignore[arg-type]
    peak, held = 0, 0
    get = cache.get

    def watched(episode_id: int) -> tuple[np.ndarray, np.ndarray]:
        nonlocal peak, held
        item = get(episode_id)
        peak, held = max(peak, cache.bytes), max(held, len(cache._items))
        assert cache.bytes == sum(z.nbytes + a.nbytes for z, a in cache._items.values())
        return item

    cache.get = watched  # type: ignore[method-assign]
    sampler = WindowSampler(cache, norm, {"a": data.ids("a"), "b": data.ids("b")}, {"a": 0.5, "b": 0.5},
                            batch_size=16, window=8, seed=0)  # fmt: skip
    for _ in range(40):
        sampler.sample()
    assert peak <= cache.max_bytes + max(sizes) and held <= 3
    assert cache.loads == data.reads > 60 * 4  # evicted episodes are read again: it streams
    assert cache.loads > 0.9 * 40 * 16  # with room for 2 of 60 episodes, nearly every row is a read


# -- 4. training end to end, checkpoints ----------------------------------------------------------------


def test_training_writes_metrics_selection_and_checkpoints(trained: Trained) -> None:
    spec, runs, out = trained
    assert out == train_dir(spec, runs) and out.parent.name == "toy_nrd"
    history = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [h["epoch"] for h in history] == [0, 1, 2]
    for h in history:
        assert set(h["err_per_distance"]) == set(h["traj_rmse"]) == {"smooth", "rough"}
        assert set(h["one_step"]) == {"smooth", "rough"}
        assert set(h["one_step"]["rough"]) == {"loss", "x", "v", "yaw_rate", "heading"}
        for regime in ("smooth", "rough"):
            assert set(h["err_per_distance"][regime]) == {"0.5", "0.8"}
            assert all(0 < v < 10 for v in h["err_per_distance"][regime].values())
        assert math.isfinite(h["score"]) and h["score"] == pytest.approx(
            0.5 * h["err_per_distance"]["smooth"]["0.5"] + 0.5 * h["err_per_distance"]["rough"]["0.5"]
        )
        assert h["train_loss"] > 0 and h["val_loss"] > 0 and all(h[k] >= 0 for k in TIMING)
    selection = json.loads((out / "selection.json").read_text())
    scores, losses = [h["score"] for h in history], [h["val_loss"] for h in history]
    assert selection["selected_epoch"] == int(np.argmin(scores))
    assert selection["selected_score"] == min(scores)
    assert selection["best_one_step_epoch"] == int(np.argmin(losses))
    assert selection["best_one_step_val_loss"] == min(losses)
    assert sorted(p.name for p in out.glob("epoch-*")) == [f"epoch-000{k}.safetensors" for k in range(3)]
    state = load_state(out / "state.pt")
    assert state["epoch"] == 2 and set(state) == {"epoch", "optimizer", "sampler", "torch_rng"}
    # Running it again on the finished run trains nothing and changes no checkpoint.
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("epoch-*")}
    epochs: list[int] = []
    assert ensure_nrd(spec, runs, lambda kind, epoch, k, v: epochs.append(epoch)) == out
    assert epochs == [] and {p.name: p.stat().st_mtime_ns for p in out.glob("epoch-*")} == before


def test_selection_is_the_argmin_of_the_rollout_score(tmp_path: Path) -> None:
    def epoch(k: int, score: float, val_loss: float) -> dict[str, Any]:
        return {"epoch": k, "score": score, "val_loss": val_loss}

    scores, losses = [0.5, 0.2, math.nan, math.inf, 0.3], [0.9, 0.7, 0.3, 0.4, 0.35]
    history = [epoch(k, score, loss) for k, (score, loss) in enumerate(zip(scores, losses, strict=True))]
    _select(tmp_path, history)
    selection = json.loads((tmp_path / "selection.json").read_text())
    assert (selection["selected_epoch"], selection["selected_score"]) == (1, 0.2)  # NaN and inf never win
    assert (selection["best_one_step_epoch"], selection["best_one_step_val_loss"]) == (2, 0.3)
    assert math.isnan(selection["best_one_step_score"])
    assert selected_checkpoint(tmp_path) == tmp_path / "epoch-0001.safetensors"
    (tmp_path / "selection.json").unlink()
    with pytest.raises(UsageError, match="none of the 2 epochs has a finite rollout score S"):
        _select(tmp_path, [epoch(0, math.nan, 1.0), epoch(1, math.inf, 0.5)])  # nothing to learn in
    assert not (tmp_path / "selection.json").exists()


def test_training_with_no_finite_score_in_any_epoch_stops_with_a_sentence(trained: Trained) -> None:
    # A real cause: no validation path is long enough to be scored, so every epoch's S is NaN.
    _, runs, _ = trained
    code, output = invoke(
        "train", str(TOY_NRD), "--runs-dir", str(runs), "-o", "selection.min_distance_m=1000.0"
    )
    assert code == 2, output
    last = output.strip().splitlines()[-1]
    assert last.startswith("error: NRD selection: none of the 3 epochs has a finite rollout score S")
    assert "selection.min_distance_m" in last and "Traceback" not in output
    assert not (train_dir(toy_nrd("selection.min_distance_m=1000.0"), runs) / "selection.json").exists()


def test_printed_epochs_count_from_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # selection.json and the checkpoint names count from 0; the report and the figure, like the
    # "NRD epoch k/n" lines and the `abstractor train` table, count from 1.
    from abstractor.pipeline import selection_text
    from abstractor.report import plots

    scores, losses = [0.5, 0.2, 0.3], [0.9, 0.7, 0.6]
    history = [
        {
            "epoch": k,
            "train_loss": 1.0,
            "val_loss": loss,
            "score": score,
            "err_per_distance": {"flat": {"1.0": score}},
        }
        for k, (score, loss) in enumerate(zip(scores, losses, strict=True))
    ]
    _select(tmp_path, history)
    selection = json.loads((tmp_path / "selection.json").read_text())
    assert (selection["selected_epoch"], selection["best_one_step_epoch"]) == (1, 2)
    assert selection_text(selection, selected_checkpoint(tmp_path).name) == (
        "selected epoch 2 (epoch-0001.safetensors, rollout score S 0.2000); "
        "best one-step epoch 3 (val loss 0.6000)."
    )
    figures: list[Any] = []
    monkeypatch.setattr(plots.plt, "close", figures.append)
    plots.training_curves(
        history, selection["selected_epoch"], selection["best_one_step_epoch"], tmp_path / "t.png"
    )
    left, right = figures[0].axes
    assert list(left.lines[0].get_xdata()) == [1, 2, 3]
    assert "best one-step (epoch 3)" in left.get_legend_handles_labels()[1]
    assert "selected (epoch 2)" in right.get_legend_handles_labels()[1]


def test_checkpoints_are_self_describing(trained: Trained) -> None:
    spec, runs, out = trained
    prep = ensure_prepared(spec, runs, out)
    path = out / "epoch-0001.safetensors"
    with safe_open(str(path), framework="pt") as handle:
        metadata = handle.metadata()
    assert metadata["format"] == FORMAT and metadata["epoch"] == "1"
    assert metadata["model_plugin"] == "causal_transformer"
    params = json.loads(metadata["model_params"])  # validated: the plugin's defaults filled in
    assert spec.model is not None and params == spec.model.params
    assert {k: params[k] for k in ("n_layer", "n_head", "n_embd", "context", "position")} == {
        "n_layer": 1, "n_head": 2, "n_embd": 16, "context": 8, "position": "rope"
    }  # fmt: skip
    assert AbstractionSpec.model_validate_json(metadata["spec"]) == spec
    assert Projection.from_json(metadata["projection"]) == prep.projection
    assert metadata["normalization"] == (out / "normalization.json").read_text()
    assert metadata["dataset_key"] == collect(spec, runs).key == prep.dataset.collection_key
    meta = read_meta(path)
    assert meta == replace(prep.meta, epoch=1)
    model, loaded = load_model(path, prep.meta)
    assert loaded == meta and not model.training
    weights = load_file(str(path))
    assert weights.keys() == model.state_dict().keys()
    assert all(torch.equal(weights[k], v) for k, v in model.state_dict().items())


def test_mismatching_or_foreign_checkpoints_are_refused(trained: Trained, tmp_path: Path) -> None:
    spec, runs, out = trained
    prep = ensure_prepared(spec, runs, out)
    path = out / "epoch-0000.safetensors"
    projection = replace(prep.projection, state_names=("x", "v", "yaw_rate", "psi"))
    for what, expected in (
        ("model plugin", replace(prep.meta, model_plugin="mlp_window")),
        ("model params", replace(prep.meta, model_params={**prep.meta.model_params, "n_embd": 32})),
        ("state/action/context projection", replace(prep.meta, projection=projection)),
        ("dataset", replace(prep.meta, dataset_key="0" * 16)),
    ):
        with pytest.raises(UsageError, match=f"does not match the spec: its {what} differs"):
            load_model(path, expected)
    # The spec changed: a wider model trains in another directory and refuses this one's weights.
    wider = toy_nrd("model.params.n_embd=32")
    assert train_dir(wider, runs) != out
    with pytest.raises(UsageError, match="its model params differs"):
        load_model(path, ensure_prepared(wider, runs).meta)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00not a checkpoint at all")
    with pytest.raises(UsageError, match="is not a readable safetensors checkpoint"):
        load_model(garbage)
    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign), metadata={"format": "someone.else"})
    with pytest.raises(UsageError, match=r"is not an abstractor NRD checkpoint \(format 'someone.else'\)"):
        load_model(foreign)
    save_file({"w": torch.zeros(2)}, str(foreign))
    with pytest.raises(UsageError, match=r"is not an abstractor NRD checkpoint \(format None\)"):
        read_meta(foreign)
    corrupt = tmp_path / "corrupt.safetensors"
    save_file({"w": torch.zeros(2)}, str(corrupt), metadata={"format": FORMAT, "model_plugin": "x"})
    with pytest.raises(UsageError, match="is a corrupt NRD checkpoint"):
        read_meta(corrupt)
    state = tmp_path / "state.pt"
    state.write_bytes(b"garbage")
    with pytest.raises(UsageError, match="unreadable trainer state"):
        load_state(state)


# -- 5. resume after kill -9 --------------------------------------------------------------------------

KILLED_TRAIN = """
import sys, time
sys.path.insert(0, {root!r})
import tests.fixtures.toy_plugins
from abstractor.dynamics.sampler import WindowSampler
sample = WindowSampler.sample
def slow(self):
    time.sleep(0.1)  # room to kill it mid-run; the batches are unchanged
    return sample(self)
WindowSampler.sample = slow
from abstractor.cli.main import app
app(["train", {spec!r}, "--runs-dir", {runs!r}])
"""


def test_resume_after_kill_9_matches_an_uninterrupted_run(trained: Trained, tmp_path: Path) -> None:
    spec, _, uninterrupted = trained
    runs = tmp_path / "killed"
    out = train_dir(spec, runs)
    script = KILLED_TRAIN.format(root=str(ROOT), spec=str(TOY_NRD), runs=str(runs))
    log = tmp_path / "stderr.txt"
    with log.open("w") as stderr:
        process = subprocess.Popen(
            [sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 180
            while time.monotonic() < deadline and process.poll() is None:
                if (out / "state.pt").is_file():
                    break
                time.sleep(0.005)
            reached = (out / "state.pt").is_file()
            os.kill(process.pid, signal.SIGKILL)
        finally:
            process.wait()
    assert reached, "the training never wrote its first epoch state: " + log.read_text()
    assert process.returncode == -signal.SIGKILL, log.read_text()
    killed_at = int(load_state(out / "state.pt")["epoch"])
    assert killed_at < spec.training.epochs - 1 and not (out / "selection.json").exists()
    epochs: list[int] = []
    assert ensure_nrd(spec, runs, lambda kind, epoch, k, v: epochs.append(epoch)) == out
    assert epochs[0] == killed_at + 1  # resumed, not restarted

    def metrics(path: Path) -> list[dict[str, Any]]:
        lines = [json.loads(line) for line in (path / "metrics.jsonl").read_text().splitlines()]
        return [{k: v for k, v in h.items() if k not in TIMING} for h in lines]

    assert metrics(out) == metrics(uninterrupted)
    selection = json.loads((out / "selection.json").read_text())
    assert selection == json.loads((uninterrupted / "selection.json").read_text())
    for epoch in range(spec.training.epochs):
        name = f"epoch-{epoch:04d}.safetensors"
        mine, theirs = load_file(str(out / name)), load_file(str(uninterrupted / name))
        assert mine.keys() == theirs.keys()
        assert all(torch.equal(mine[k], theirs[k]) for k in mine), name
    assert read_meta(out / name) == read_meta(uninterrupted / name)


# -- 6. the train and evaluate commands -----------------------------------------------------------------


def test_train_and_evaluate_commands(trained: Trained) -> None:
    _, runs, _ = trained  # the toy dataset is already collected there
    args = ("--runs-dir", str(runs), "-o", "training.epochs=2")
    code, output = invoke("train", str(TOY_NRD), *args)
    assert code == 0, output
    out = train_dir(toy_nrd("training.epochs=2"), runs)
    assert "selected epoch" in output and (out / "training.png").stat().st_size > 1000
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 2
    (out / "rollout.png").unlink(missing_ok=True)
    code, output = invoke("evaluate", str(TOY_NRD), *args)
    assert code == 0, output
    assert "balanced score S" in output and (out / "rollout.png").stat().st_size > 1000
    first = out / "epoch-0000.safetensors"
    code, output = invoke("evaluate", str(TOY_NRD), *args, "--checkpoint", str(first))
    assert code == 0, output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("evaluate", str(TOY_NRD), "-o", "training.seed=7"), "holds no finished training run; run `abstr"),
        (("train", str(TOY)), "spec 'toy' has no model section to train"),
        (("evaluate", str(TOY)), "spec 'toy' has no model section to train"),
        (("train", str(TOY_NRD), "-p", "smoke"), "no validation episode of regime 'rough'"),
    ],
)
def test_commands_refuse_clearly(trained: Trained, args: tuple[str, ...], message: str) -> None:
    _, runs, _ = trained
    code, output = invoke(*args, "--runs-dir", str(runs))
    assert code == 2, output
    # One error line, last (`train` may have drawn its empty progress bar before).
    last = output.strip().splitlines()[-1]
    assert last.startswith("error: ") and message in last and "Traceback" not in output
