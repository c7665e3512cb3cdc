"""`TaskEnv(task, provider, shield)`: one batched environment for learning and for transfer, with the
gymnasium vector API and an rsl-rl `VecEnv` adapter."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from abstractor.contracts.shield import Shield
from abstractor.contracts.task import Task
from abstractor.env.provider import Provider
from abstractor.spec.sections import Uncertainty


class TaskEnv:
    """Steps a provider under a task: action processing, action repeat, rewards, auto-reset.

    An episode ends when the task terminates it, the provider's system fails (diverges) or ends it
    (the simulator's own contact or limit checks), or the task truncates it. A non-finite reward is
    replaced by 0 and counted; so is a policy step in which the provider flagged an env `diverged`
    (the NRD's states; see `take_counts`).

    Args:
        task: The task (observations, reward, terminations, resets, action processing).
        provider: The dynamics (NRD or simulator).
        shield: Optional safety filter of the model action. A task that `uses_shield` gets it and
            applies it itself; otherwise each processed action is filtered here against the last one.
        auto_reset: Restart finished envs at once (learning). Without it (transfer batteries) a
            finished env is released to the provider and left alone until `reset_all`.
        uncertainty: The spec's `learner.uncertainty`: the reward loses penalty × the policy step's
            disagreement (`NRDProvider.disagreement`, mean over the action repeats), and
            an episode whose disagreement exceeds `terminate_above` ends.
    """

    def __init__(
        self,
        task: Task,
        provider: Provider,
        shield: Shield | None = None,
        auto_reset: bool = True,
        uncertainty: Uncertainty | None = None,
    ) -> None:
        self.task, self.provider, self.auto_reset = task, provider, auto_reset
        self.uncertainty = uncertainty
        self.shield = None if shield is not None and task.uses_shield else shield
        if shield is not None and task.uses_shield:
            task.attach_shield(shield)
        self.num_envs = provider.num_envs
        self.device = provider.device
        self.num_actions = task.n_actions
        self.max_episode_length = task.max_steps
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.obs = torch.zeros(self.num_envs, task.n_obs, device=self.device)
        self.rewards = torch.zeros(self.num_envs, device=self.device)
        self.dones = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self.last_action = torch.zeros(self.num_envs, len(provider.layout.action), device=self.device)
        self.finished = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self.total_steps = 0
        # Env steps, diverged states and non-finite rewards since the last `take_counts`.
        self.counts = torch.zeros(3, dtype=torch.long, device=self.device)
        # Sum of disagreement and episodes ended by it, since the last `take_counts`.
        self.uncertain = torch.zeros(2, device=self.device)
        self.disagreement = torch.zeros(self.num_envs, device=self.device)
        #: The provider is an NRD ensemble (its disagreement is counted and logged).
        self.ensemble = getattr(provider, "members", 1) > 1
        self.reset_all()

    def take_counts(self) -> dict[str, int | float]:
        """Env steps (policy steps × envs) since the last call, and how many of them had a diverged
        state ("diverged") or a non-finite reward ("nonfinite_reward"); in an NRD also the mean
        disagreement per env step and the episodes it ended; then starts counting anew."""
        steps, diverged, nonfinite = (int(v) for v in self.counts.tolist())
        total, ended = self.uncertain.tolist()
        self.counts.zero_()
        self.uncertain.zero_()
        out: dict[str, int | float] = {
            "env_steps": steps,
            "diverged": diverged,
            "nonfinite_reward": nonfinite,
        }
        if self.ensemble:
            out |= {"disagreement": total / max(1, steps), "uncertainty_terminated": int(ended)}
        return out

    def reset_all(self) -> torch.Tensor:
        ids = torch.arange(self.num_envs, device=self.device)
        self._reset(ids)
        self.obs.copy_(self.task.observe(self.provider))
        return self.obs

    def reset_envs(self, ids: torch.Tensor) -> torch.Tensor:
        """Restart the envs `ids` (finished or not; the others go on) and return every env's observation."""
        self._reset(ids)
        self.obs.copy_(self.task.observe(self.provider))
        return self.obs

    def _reset(self, ids: torch.Tensor) -> None:
        warm = self.task.reset(ids, self.provider)
        self.provider.reset(ids, warm)
        self.episode_length_buf[ids] = 0
        self.finished[ids] = False
        # The action that led into the warm-start state: the shield's first "current" setpoint.
        self.last_action[ids] = warm.a[:, max(warm.a.shape[1] - 2, 0)].to(self.device, self.last_action.dtype)

    def step(
        self, raw: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """One policy step.

        Args:
            raw: Policy outputs. Shape: (num_envs, n_actions).

        Returns:
            observations (num_envs, n_obs), rewards (num_envs,), terminated and truncated flags
            (num_envs,), and extras with per-env "metrics", the provider's "failed" and "ended"
            flags of this step (before any reset), "diverged" (a diverged state or a non-finite
            reward in this step) and "disagreement" (the NRD ensemble's, mean over the step; zeros
            without an ensemble).
        """
        action = self.task.process_action(raw.to(self.device))
        if self.shield is not None:
            action, _ = self.shield.filter(self.last_action, action)
        self.last_action.copy_(action)
        diverged = getattr(self.provider, "diverged", None)
        if diverged is not None:
            diverged.zero_()
        signal = getattr(self.provider, "disagreement", None)
        self.disagreement.zero_()
        for _ in range(self.task.action_repeat):
            self.provider.step(action)
            if signal is not None:
                self.disagreement += signal
        self.disagreement /= self.task.action_repeat
        self.task.after_step(self.provider)
        self.episode_length_buf += 1
        self.total_steps += 1
        reward = self.task.reward(self.provider)
        nonfinite = ~torch.isfinite(reward)
        if self.uncertainty is not None and self.uncertainty.penalty > 0:
            reward = reward - self.uncertainty.penalty * self.disagreement
        self.rewards.copy_(torch.where(nonfinite, torch.zeros_like(reward), reward))
        diverged = diverged.clone() if diverged is not None else torch.zeros_like(nonfinite)
        self.counts += torch.stack([torch.tensor(self.num_envs, device=self.device),
                                    (diverged | nonfinite).sum(), nonfinite.sum()])  # fmt: skip
        failed, ended = self.provider.failed.clone(), self.provider.ended.clone()
        terminated = self.task.terminated(self.provider) | failed | ended
        if self.uncertainty is not None and self.uncertainty.terminate_above is not None:
            uncertain = (self.disagreement > self.uncertainty.terminate_above) & ~terminated & ~self.finished
            terminated = terminated | uncertain
            self.uncertain[1] += uncertain.sum()
        self.uncertain[0] += self.disagreement.sum()
        truncated = (
            self.task.truncated() | (self.episode_length_buf >= self.max_episode_length)
        ) & ~terminated
        metrics = {k: v.clone() for k, v in self.task.metrics().items()}
        done = (terminated | truncated) & ~self.finished
        self.dones.copy_(done)
        if done.any():
            ids = done.nonzero().flatten()
            if self.auto_reset:
                self._reset(ids)
            else:
                self.finished[ids] = True
                self.provider.release(ids)
        self.obs.copy_(self.task.observe(self.provider))
        extras = {"metrics": metrics, "failed": failed, "ended": ended, "diverged": diverged | nonfinite,
                  "disagreement": self.disagreement.clone()}  # fmt: skip
        return self.obs, self.rewards, terminated, truncated, extras


class GymVectorEnv:
    """The gymnasium vector API (numpy in, numpy out) over a `TaskEnv`."""

    def __init__(self, env: TaskEnv) -> None:
        import gymnasium as gym

        self.env = env
        self.num_envs = env.num_envs
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (env.task.n_obs,), np.float32)
        self.single_action_space = gym.spaces.Box(-np.inf, np.inf, (env.num_actions,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            torch.manual_seed(seed)
        return self.env.reset_all().cpu().numpy().copy(), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, rew, term, trunc, extras = self.env.step(torch.as_tensor(actions, dtype=torch.float32))
        info = {k: v.cpu().numpy() for k, v in extras["metrics"].items()}
        return (
            obs.cpu().numpy().copy(),
            rew.cpu().numpy().copy(),
            term.cpu().numpy(),
            trunc.cpu().numpy(),
            info,
        )

    def close(self) -> None:
        self.env.provider.close()


class RslRlVecEnv:
    """The rsl-rl 5.x `VecEnv` interface over a `TaskEnv` (TensorDict groups "policy" and "critic")."""

    def __init__(self, env: TaskEnv, cfg: dict[str, Any] | None = None) -> None:
        self.env = env
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.max_episode_length = env.max_episode_length
        self.device = env.device
        self.cfg = cfg or {}

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf.copy_(value)

    def get_observations(self) -> Any:
        from tensordict import TensorDict

        # A new tensor every call: rsl-rl stores a step's observations only after the next step.
        obs = self.env.obs.clone()
        return TensorDict({"policy": obs, "critic": obs}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor) -> tuple[Any, torch.Tensor, torch.Tensor, dict[str, Any]]:
        _, rewards, terminated, truncated, extras = self.env.step(actions)
        log = {f"/task/{k}": v.float().mean() for k, v in extras["metrics"].items()}
        # The learner's logger averages these over an iteration: the fraction of its env steps.
        log["/nrd/diverged_fraction"] = extras["diverged"].float().mean()
        if self.env.ensemble:
            log["/nrd/disagreement"] = extras["disagreement"].mean()
        dones = (terminated | truncated).long()
        return self.get_observations(), rewards, dones, {"time_outs": truncated, "log": log}
