"""The `rsl_rl.ppo` learner on a tiny batched point-mass task: it learns, exports faithfully and resumes."""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from tensordict import TensorDict

from abstractor import registry as reg
from abstractor.errors import UsageError
from abstractor.testing import LearnerContract
from plugins.learners import rsl_rl_ppo
from plugins.learners.rsl_rl_ppo import RslRlPPO, RslRlPPOParams, load_checkpoint, load_policy, train_cfg

SMALL: dict[str, Any] = {
    "iterations": 15,
    "num_steps_per_env": 25,
    "num_mini_batches": 4,
    "actor_hidden": [32, 32],
    "critic_hidden": [32, 32],
    "save_interval": 100,
}
OBS_GROUPS = {"actor": ["policy"], "critic": ["critic"]}
Policy = Callable[[torch.Tensor], torch.Tensor]


class PointMass(VecEnv):
    """Batched 2-D point masses with drag that should reach the origin.

    Observations: "policy" = [position, velocity], shape (num_envs, 4); "critic" adds the elapsed
    fraction of the episode, shape (num_envs, 5). Action: acceleration, shape (num_envs, 2), clipped
    to [-1, 1]. Reward: −distance to the origin. Episodes end by time-out only, after
    `episode_length` steps; a finished env restarts at a random position in [-1, 1]² at rest.

    State lives in preallocated buffers updated in place (rsl-rl steps under `torch.inference_mode`);
    every observation is a fresh TensorDict, because rsl-rl stores a step's observation only after
    the next `step` has run.
    """

    def __init__(self, num_envs: int = 64, episode_length: int = 50, seed: int = 0) -> None:
        self.num_envs = num_envs
        self.num_actions = 2
        self.max_episode_length = episode_length
        self.device = "cpu"
        self.cfg = {"dt": 0.1, "drag": 0.9, "gain": 3.0}
        self.generator = torch.Generator().manual_seed(seed)
        self.pos = torch.zeros(num_envs, 2)
        self.vel = torch.zeros(num_envs, 2)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self._reset(torch.ones(num_envs, dtype=torch.bool))

    def _reset(self, mask: torch.Tensor) -> None:
        count = int(mask.sum())
        self.pos[mask] = torch.rand(count, 2, generator=self.generator) * 2 - 1
        self.vel[mask] = 0.0
        self.episode_length_buf[mask] = 0

    def get_observations(self) -> TensorDict:
        policy = torch.cat([self.pos, self.vel], dim=-1)
        elapsed = (self.episode_length_buf.float() / self.max_episode_length).unsqueeze(-1)
        critic = torch.cat([policy, elapsed], dim=-1)
        return TensorDict({"policy": policy, "critic": critic}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict[str, Any]]:
        cfg = self.cfg
        self.vel.mul_(cfg["drag"]).add_(actions.clamp(-1.0, 1.0) * cfg["gain"] * cfg["dt"])
        self.pos.add_(self.vel * cfg["dt"])
        rewards = -self.pos.norm(dim=-1)
        self.episode_length_buf += 1
        time_outs = self.episode_length_buf >= self.max_episode_length
        self._reset(time_outs)
        return self.get_observations(), rewards, time_outs.long(), {"time_outs": time_outs.float()}


def evaluate(policy: Policy, seed: int = 123) -> float:
    """Mean return of `policy` over one 50-step episode of 64 fresh envs (the same starts every call)."""
    env = PointMass(seed=seed)
    total = torch.zeros(env.num_envs)
    with torch.inference_mode():
        obs = env.get_observations()
        for _ in range(env.max_episode_length):
            obs, rewards, _, _ = env.step(policy(obs["policy"]))
            total += rewards
    return float(total.mean())


def learner(**params: Any) -> RslRlPPO:
    info = reg.learners.get("rsl_rl.ppo")
    plugin = info.obj(info.params.model_validate({**SMALL, **params}))
    assert isinstance(plugin, RslRlPPO)
    return plugin


def quiet(fn: Callable[[], Any]) -> Any:
    """Run `fn` without rsl-rl's per-iteration console report."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn()


def fresh_runner(seed: int) -> OnPolicyRunner:
    """An untrained rsl-rl runner of the SMALL params, initialised as `learn` initialises a new run."""
    torch.manual_seed(seed)
    params = RslRlPPOParams.model_validate(SMALL)
    return quiet(
        lambda: OnPolicyRunner(PointMass(), train_cfg(params, OBS_GROUPS), log_dir=None, device="cpu")
    )


def as_obs(obs: torch.Tensor) -> TensorDict:
    critic = torch.cat([obs, torch.zeros(len(obs), 1)], dim=-1)
    return TensorDict({"policy": obs, "critic": critic}, batch_size=[len(obs)])


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    # Tiny networks: one thread is faster, and immune to a busy machine's thread contention.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One SMALL run of 15 iterations, and its export."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    log_dir = tmp_path_factory.mktemp("run")
    calls: list[tuple[int, int, float]] = []
    plugin = learner()
    plugin.set_progress(lambda *call: calls.append(call))
    checkpoint = quiet(lambda: plugin.learn(PointMass(), log_dir))
    exported = quiet(lambda: plugin.export(checkpoint, log_dir / "export"))
    torch.set_num_threads(threads)
    return {"log_dir": log_dir, "checkpoint": checkpoint, "exported": exported, "calls": calls}


class TestRslRlPPOContract(LearnerContract):
    plugin_name = "rsl_rl.ppo"
    params = SMALL


def test_defaults_are_the_papers() -> None:
    p = RslRlPPOParams()
    assert (p.iterations, p.num_steps_per_env, p.learning_rate, p.schedule, p.desired_kl) == (
        300,
        64,
        3e-4,
        "adaptive",
        0.01,
    )
    assert (p.clip_param, p.entropy_coef, p.gamma, p.lam) == (0.2, 0.003, 0.99, 0.95)
    assert (p.num_learning_epochs, p.num_mini_batches, p.max_grad_norm, p.value_loss_coef) == (5, 8, 1.0, 1.0)
    assert p.actor_hidden == p.critic_hidden == [512, 256, 128]
    assert (p.activation, p.init_noise_std, p.empirical_normalization) == ("elu", 0.7, True)
    assert (p.save_interval, p.seed) == (50, 0)
    for name, field in RslRlPPOParams.model_fields.items():
        assert field.description, f"{name} needs a description"


def test_train_cfg_builds_rsl_rl_ppo() -> None:
    runner = fresh_runner(seed=0)
    alg = runner.alg
    assert type(alg).__name__ == "PPO"
    assert (alg.learning_rate, alg.desired_kl, alg.schedule, alg.entropy_coef) == (
        3e-4,
        0.01,
        "adaptive",
        0.003,
    )
    assert runner.cfg["obs_groups"] == OBS_GROUPS
    assert alg.actor.obs_dim == 4 and alg.critic.obs_dim == 5
    assert alg.actor.obs_normalization and alg.critic.obs_normalization
    torch.testing.assert_close(alg.actor.distribution.std_param, torch.full((2,), 0.7))
    widths = [m.out_features for m in alg.actor.mlp if isinstance(m, torch.nn.Linear)]
    assert widths == [32, 32, 2]


def test_learning_beats_the_initial_and_a_random_policy(trained: dict[str, Any]) -> None:
    initial_policy = fresh_runner(seed=0).get_inference_policy()
    initial = evaluate(lambda obs: initial_policy(as_obs(obs)))
    generator = torch.Generator().manual_seed(5)
    random = evaluate(lambda obs: torch.rand(len(obs), 2, generator=generator) * 2 - 1)
    learned = evaluate(load_policy(trained["log_dir"] / "export"))
    assert learned > initial + 10 and learned > random + 10, (learned, initial, random)


def test_run_folder_holds_rsl_rl_checkpoints_and_tensorboard_logs(trained: dict[str, Any]) -> None:
    log_dir, checkpoint = trained["log_dir"], trained["checkpoint"]
    assert checkpoint == log_dir / "model_14.pt"
    assert sorted(p.name for p in log_dir.glob("model_*.pt")) == ["model_0.pt", "model_14.pt"]
    assert list(log_dir.glob("events.out.tfevents.*")), "no TensorBoard log"
    saved = load_checkpoint(checkpoint)
    assert {"actor_state_dict", "critic_state_dict", "optimizer_state_dict", "iter"} <= saved.keys()
    assert saved["iter"] == 14
    meta = saved["infos"]["abstractor"]
    assert meta["group_dims"] == {"policy": 4, "critic": 5} and meta["num_actions"] == 2
    assert RslRlPPOParams.model_validate(meta["params"]) == RslRlPPOParams.model_validate(SMALL)


def test_progress_is_reported_every_iteration(trained: dict[str, Any]) -> None:
    calls = trained["calls"]
    assert [(done, total) for done, total, _ in calls] == [(i, 15) for i in range(1, 16)]
    assert all(math.isfinite(mean) for _, _, mean in calls[2:])  # episodes end from iteration 2 on


def test_exports_act_like_the_runners_inference_policy(trained: dict[str, Any]) -> None:
    log_dir, checkpoint = trained["log_dir"], trained["checkpoint"]
    assert trained["exported"][0] == log_dir / "export" / "policy.pt"
    runner = fresh_runner(seed=1)
    runner.load(str(checkpoint))  # rsl-rl's own loader reads our checkpoint
    reference = runner.get_inference_policy()
    obs = torch.randn(37, 4, generator=torch.Generator().manual_seed(3)) * 2
    with torch.inference_mode():
        expected = reference(as_obs(obs))
        for source in (log_dir / "export", log_dir / "export" / "policy.pt", checkpoint, log_dir):
            torch.testing.assert_close(load_policy(source)(obs), expected, rtol=1e-5, atol=1e-5)
    assert torch.isfinite(expected).all() and expected.abs().max() > 1e-3


def test_onnx_export_acts_like_torchscript(trained: dict[str, Any]) -> None:
    onnxruntime = pytest.importorskip("onnxruntime")
    onnx_path = trained["log_dir"] / "export" / "policy.onnx"
    assert onnx_path in trained["exported"]
    session = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["obs"]
    policy = load_policy(onnx_path.parent)
    for batch in (1, 9):
        obs = torch.randn(batch, 4, generator=torch.Generator().manual_seed(batch))
        (actions,) = session.run(["actions"], {"obs": obs.numpy()})
        with torch.inference_mode():
            torch.testing.assert_close(torch.from_numpy(actions), policy(obs), rtol=1e-4, atol=1e-5)


def test_onnx_export_is_skipped_with_a_warning_without_its_packages(
    trained: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(rsl_rl_ppo, "_missing_onnx_packages", lambda: ["onnxscript"])
    with pytest.warns(RuntimeWarning, match="ONNX export skipped"):
        written = learner().export(trained["checkpoint"], tmp_path)
    assert written == [tmp_path / "policy.pt"] and not (tmp_path / "policy.onnx").exists()


def test_resume_continues_to_the_target_iteration(tmp_path: Path) -> None:
    first = quiet(lambda: learner(iterations=5).learn(PointMass(), tmp_path))
    assert first == tmp_path / "model_4.pt" and load_checkpoint(first)["iter"] == 4

    calls: list[tuple[int, int, float]] = []
    second = learner(iterations=8)
    second.set_progress(lambda *call: calls.append(call))
    final = quiet(lambda: second.learn(PointMass(), tmp_path))
    assert final == tmp_path / "model_7.pt"
    assert [(done, total) for done, total, _ in calls] == [(6, 8), (7, 8), (8, 8)]
    saved = load_checkpoint(final)
    assert saved["iter"] == 7
    # Adam counted every update of all 8 iterations: the resumed run went on from model_4's optimizer.
    updates_per_iteration = 5 * SMALL["num_mini_batches"]
    assert int(saved["optimizer_state_dict"]["state"][0]["step"]) == 8 * updates_per_iteration

    calls.clear()
    assert quiet(lambda: second.learn(PointMass(), tmp_path)) == final  # already done: nothing runs
    assert calls == []


def test_resume_refuses_another_architecture(trained: dict[str, Any]) -> None:
    with pytest.raises(UsageError, match="actor_hidden"):
        learner(iterations=20, actor_hidden=[16]).learn(PointMass(), trained["log_dir"])


def test_observations_need_a_policy_group(tmp_path: Path) -> None:
    env = PointMass()
    env.get_observations = lambda: TensorDict({"state": torch.zeros(64, 4)}, batch_size=[64])  # type: ignore[method-assign]
    with pytest.raises(UsageError, match="'policy' group"):
        learner().learn(env, tmp_path)


def test_load_policy_names_what_is_missing(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"neither policy\.pt nor a checkpoint"):
        load_policy(tmp_path)
