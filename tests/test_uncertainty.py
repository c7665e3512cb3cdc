"""Uncertainty inside the env: an NRD ensemble's disagreement as a signal, a reward penalty, a termination,
a member per env, and its per-iteration log, on the HMMWV smoke data (copied from the session's smoke run)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from abstractor.dynamics.checkpoint import load_model
from abstractor.dynamics.ensemble import EnsembleStreamer
from abstractor.dynamics.train import selected_checkpoint, train_dir
from abstractor.env.learn import learn_dir, nrd_env
from abstractor.env.task_env import TaskEnv
from abstractor.spec import AbstractionSpec, load_spec
from abstractor.stages import ensure_nrd, ensure_policy, ensure_prepared
from tests.conftest import ROOT

HMMWV = ROOT / "specs" / "hmmwv.yaml"


def smoke(*overrides: str) -> AbstractionSpec:
    return load_spec(HMMWV, "smoke", ["model.ensemble=3", *overrides])


@pytest.fixture(scope="module")
def ensemble_runs(hmmwv_smoke_run: tuple[Path, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A runs dir with the smoke dataset and a 3-member smoke NRD trained on it."""
    source, _ = hmmwv_smoke_run
    runs = tmp_path_factory.mktemp("ensemble-runs")
    for data in (source / "hmmwv").glob("data-*"):
        shutil.copytree(data, runs / "hmmwv" / data.name)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ensure_nrd(smoke(), runs)
    finally:
        torch.set_num_threads(before)
    return runs


def env_of(spec: AbstractionSpec, runs: Path, num_envs: int = 6) -> TaskEnv:
    prep = ensure_prepared(spec, runs, train_dir(spec, runs))
    model, meta = load_model(selected_checkpoint(train_dir(spec, runs)), prep.meta)
    env, _ = nrd_env(spec, prep, model, meta.normalization, num_envs)
    return env


def rollout(env: TaskEnv, steps: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    torch.manual_seed(seed)
    env.reset_all()
    rewards, terminated, spread = [], [], []
    actions = torch.rand(steps, env.num_envs, env.num_actions) * 2 - 1
    for t in range(steps):
        _, reward, term, _, extras = env.step(actions[t])
        rewards.append(reward.clone())
        terminated.append(term.clone())
        spread.append(extras["disagreement"])
    return torch.stack(rewards), torch.stack(terminated), torch.stack(spread)


def test_disagreement_is_a_provider_signal_and_the_penalty_lowers_the_reward(ensemble_runs: Path) -> None:
    plain = env_of(smoke(), ensemble_runs)
    signal = plain.provider.signal("nrd.disagreement")
    assert signal is not None and signal.shape == (plain.num_envs,)
    reward, _, spread = rollout(plain, 5)
    assert bool((spread > 0).all()), "members of a trained ensemble disagree somewhere"
    penalised = env_of(smoke("learner.uncertainty.penalty=2.0"), ensemble_runs)
    reward_p, _, spread_p = rollout(penalised, 5)
    assert torch.allclose(spread_p, spread)
    assert torch.allclose(reward_p, reward - 2.0 * spread, atol=1e-5)
    counts = penalised.take_counts()
    assert counts["disagreement"] > 0 and counts["uncertainty_terminated"] == 0


def test_an_episode_ends_where_members_disagree_beyond_the_limit(ensemble_runs: Path) -> None:
    env = env_of(smoke("learner.uncertainty.terminate_above=1.0e-9"), ensemble_runs)
    _, terminated, _ = rollout(env, 2)
    assert bool(terminated[0].all())
    assert env.take_counts()["uncertainty_terminated"] == 2 * env.num_envs
    loose = env_of(smoke("learner.uncertainty.terminate_above=1000000.0"), ensemble_runs)
    _, terminated, _ = rollout(loose, 2)
    assert not bool(terminated.any())


def test_random_members_drive_envs_apart_from_the_mean(ensemble_runs: Path) -> None:
    mean = env_of(smoke("learner.uncertainty.member=mean"), ensemble_runs, num_envs=12)
    drawn = env_of(smoke("learner.uncertainty.member=random"), ensemble_runs, num_envs=12)
    assert isinstance(drawn.provider.streamer, EnsembleStreamer)
    rollout(drawn, 1)
    picks = drawn.provider.streamer.member
    assert bool((picks >= 0).all()) and len(set(picks.tolist())) > 1
    assert bool((mean.provider.streamer.member == -1).all())
    rollout(mean, 4)
    z_mean = mean.provider.z.clone()
    rollout(drawn, 4)
    assert not torch.allclose(drawn.provider.z, z_mean)


def test_learning_logs_disagreement_per_iteration(ensemble_runs: Path) -> None:
    spec = smoke("learner.uncertainty.penalty=0.5")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        out = ensure_policy(spec, ensemble_runs)
    finally:
        torch.set_num_threads(before)
    assert out == learn_dir(spec, ensemble_runs)
    iterations = json.loads((out / "learn_summary.json").read_text())["iterations"]
    assert [r["iteration"] for r in iterations] == [1, 2]
    assert all(r["disagreement"] > 0 for r in iterations)
