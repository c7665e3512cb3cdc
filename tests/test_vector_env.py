"""`abstractor.make_env`: a real gymnasium vector env over the smoke NRD and the simulator, checked by
gymnasium's own checker and wrappers and trained by a second RL library (skrl) through the API alone."""

from __future__ import annotations

import logging
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import abstractor
from abstractor.env.vector import SingleEnvView, TaskVectorEnv
from abstractor.errors import UsageError
from tests.conftest import ROOT

SPEC = ROOT / "specs" / "hmmwv.yaml"


@pytest.fixture
def runs(hmmwv_smoke_run: tuple[Path, str]) -> Path:
    return hmmwv_smoke_run[0]


def make(runs: Path, **kwargs: object) -> TaskVectorEnv:
    env = abstractor.make_env(SPEC, profile="smoke", runs_dir=runs, **kwargs)  # type: ignore[arg-type]
    assert isinstance(env, TaskVectorEnv)
    return env


def rollout(env: gym.vector.VectorEnv, seed: int, steps: int) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    for _ in range(steps):
        actions = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, *_ = env.step(actions)
        out.append(obs)
    return out


def test_the_env_is_a_gymnasium_vector_env_with_a_bounded_box_that_reaches_the_whole_range(
    runs: Path,
) -> None:
    env = make(runs, num_envs=4)
    assert isinstance(env, gym.vector.VectorEnv) and env.num_envs == 4
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    box = env.single_action_space
    assert isinstance(box, gym.spaces.Box) and np.all(box.low == -1) and np.all(box.high == 1)
    # The task squashes with tanh: the box's corners reach it as ±1 (not tanh(1) = ±0.76).
    corners = torch.tanh(env.raw_actions(np.stack([np.ones(box.shape), -np.ones(box.shape)] * 2)))
    assert torch.allclose(corners.abs(), torch.ones_like(corners), atol=1e-5)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    env.close()


def test_the_same_seed_gives_the_same_episodes_and_another_seed_others(runs: Path) -> None:
    env = make(runs, num_envs=8)  # 8 draws of 2 segments per regime: another seed draws others
    first, again, other = rollout(env, 3, 12), rollout(env, 3, 12), rollout(env, 4, 12)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert not np.array_equal(first[0], other[0])  # the seed reaches the task's reference draws
    env.close()


def test_finished_envs_restart_in_the_same_step_with_their_final_observation(runs: Path) -> None:
    env = make(runs, num_envs=3)
    obs, _ = env.reset(seed=0)
    for _ in range(env.env.max_episode_length + 1):
        obs, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
        done = terminated | truncated
        if done.any():
            break
    assert done.any() and np.array_equal(info["_final_obs"], done)
    for i in np.flatnonzero(done):
        assert info["final_obs"][i].shape == env.single_observation_space.shape
        assert not np.array_equal(info["final_obs"][i], obs[i])  # obs[i] is the new episode's first
        assert int(env.env.episode_length_buf[i]) == 0
    assert all(info["final_obs"][i] is None for i in np.flatnonzero(~done))
    env.close()


def test_next_step_autoreset_restarts_a_finished_env_at_the_following_step(runs: Path) -> None:
    env = make(runs, num_envs=3, autoreset_mode="next_step")
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    env.reset(seed=0)
    zeros = np.zeros(env.action_space.shape, np.float32)
    for _ in range(env.env.max_episode_length + 1):
        last, _, terminated, truncated, info = env.step(zeros)
        done = terminated | truncated
        if done.any():
            break
    assert done.any() and "final_obs" not in info  # the ending step returns the last observation itself
    obs, reward, terminated, truncated, _ = env.step(zeros)
    for i in np.flatnonzero(done):  # the next step only starts the new episode
        assert reward[i] == 0 and not terminated[i] and not truncated[i]
        assert int(env.env.episode_length_buf[i]) == 0 and not np.array_equal(obs[i], last[i])
    env.close()


def test_gymnasium_checks_and_wrappers_accept_it_on_both_providers(runs: Path) -> None:
    for provider, steps in (("nrd", 40), ("backend", 3)):
        check_env(SingleEnvView(make(runs, num_envs=1, provider=provider)), skip_render_check=True)
        env = make(runs, num_envs=2, provider=provider, autoreset_mode="next_step")  # what the wrappers need
        wrapped = gym.wrappers.vector.NormalizeObservation(gym.wrappers.vector.RecordEpisodeStatistics(env))
        obs, _ = wrapped.reset(seed=1)
        lengths: list[int] = []
        for _ in range(steps):
            obs, _, _, _, info = wrapped.step(wrapped.action_space.sample())
            if "episode" in info:
                lengths += info["episode"]["l"][info["_episode"]].tolist()
            assert np.isfinite(obs).all()
        if provider == "nrd":  # smoke episodes last at most 30 steps: each env finished at least one
            assert len(lengths) >= 2 and all(0 < n <= env.env.max_episode_length for n in lengths)
        wrapped.close()


def test_no_cached_nrd_is_refused_in_one_sentence(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"no trained NRD of spec 'hmmwv' is cached .* pass train=True"):
        abstractor.make_env(SPEC, profile="smoke", runs_dir=tmp_path)
    assert not any(tmp_path.iterdir())  # refused before collecting anything


def test_a_second_rl_library_trains_ppo_on_it_through_the_gymnasium_api(runs: Path, tmp_path: Path) -> None:
    from skrl import logger
    from skrl.agents.torch.ppo import PPO, PPO_CFG
    from skrl.envs.wrappers.torch import wrap_env
    from skrl.memories.torch import RandomMemory
    from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
    from skrl.trainers.torch import SequentialTrainer

    logger.setLevel(logging.WARNING)  # its info lines go to a stream pytest closes

    class Policy(GaussianMixin, Model):
        def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
            Model.__init__(self, observation_space=observation_space, action_space=action_space, device="cpu")
            GaussianMixin.__init__(self, clip_actions=True)
            self.net = torch.nn.Sequential(torch.nn.Linear(self.num_observations, 32), torch.nn.ELU(),
                                           torch.nn.Linear(32, self.num_actions))  # fmt: skip
            self.log_std = torch.nn.Parameter(torch.zeros(self.num_actions))

        def compute(self, inputs: dict, role: str = "") -> tuple[torch.Tensor, dict]:
            return torch.tanh(self.net(inputs["observations"])), {"log_std": self.log_std}

    class Value(DeterministicMixin, Model):
        def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
            Model.__init__(self, observation_space=observation_space, action_space=action_space, device="cpu")
            DeterministicMixin.__init__(self)
            self.net = torch.nn.Sequential(torch.nn.Linear(self.num_observations, 32), torch.nn.ELU(),
                                           torch.nn.Linear(32, 1))  # fmt: skip

        def compute(self, inputs: dict, role: str = "") -> tuple[torch.Tensor, dict]:
            return self.net(inputs["observations"]), {}

    torch.manual_seed(0)
    env = wrap_env(make(runs, num_envs=8), wrapper="gymnasium")
    models = {"policy": Policy(env.observation_space, env.action_space),
              "value": Value(env.observation_space, env.action_space)}  # fmt: skip
    cfg = PPO_CFG(rollouts=16, learning_epochs=2, mini_batches=2)
    cfg.experiment.directory, cfg.experiment.write_interval, cfg.experiment.checkpoint_interval = (
        str(tmp_path),
        0,
        0,
    )
    agent = PPO(models=models, memory=RandomMemory(memory_size=16, num_envs=env.num_envs), cfg=cfg,
                observation_space=env.observation_space, action_space=env.action_space, device="cpu")  # fmt: skip
    before = [p.detach().clone() for p in models["policy"].parameters()]
    steps = 320  # x 8 envs: 2,560 env steps, 20 PPO updates
    trainer_cfg = {"timesteps": steps, "disable_progressbar": True, "headless": True}
    SequentialTrainer(env=env, agents=agent, cfg=trainer_cfg).train()
    after = list(models["policy"].parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))  # it learned something
    assert all(torch.isfinite(p).all() for p in after)
