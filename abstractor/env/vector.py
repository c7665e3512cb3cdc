"""`TaskVectorEnv`: a `TaskEnv` as a real `gymnasium.vector.VectorEnv` (numpy in, numpy out).

- **Spaces.** Observations are an unbounded float32 box. A task whose `process_action` squashes raw
  actions with tanh (`Task.raw_squash == "tanh"`, every built-in task) gets the bounded action box
  [-1, 1]: an action u reaches the task as atanh(u), so tanh gives u back and the box spans the task's
  whole command range (a raw [-1, 1] would stop at tanh(1) = ±0.76 of it). Any other task keeps an
  unbounded box and receives the actions as they are.
- **Autoreset** (declared in ``metadata["autoreset_mode"]``). `AutoresetMode.SAME_STEP` (the default,
  what rsl-rl- and skrl-style learners expect): an env that terminates or truncates is reset inside the
  same `step`; the returned observation is the new episode's first, and ``info["final_obs"]`` (an object
  array, None where the env went on; mask ``info["_final_obs"]``) holds the last observation of the
  finished one, so a learner can bootstrap truncated episodes. `AutoresetMode.NEXT_STEP` (gymnasium's
  own default, which its vector wrappers such as `RecordEpisodeStatistics` require): the step that ends
  an episode returns its last observation; the next `step` ignores that env's action and returns the
  new episode's first observation with reward 0 and neither flag set.
- **Seeding.** `reset(seed=s)` seeds torch's global generator and every ``generator`` the task and the
  provider keep (`Task` documents the convention) from s, so the same seed gives the same episodes.
- **Infos.** Each step's task metrics, per env (``info[name]``, mask ``info["_" + name]``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from abstractor.env.task_env import TaskEnv

EDGE = 1.0 - 1e-6
"""Bounded actions are clipped to ±EDGE before atanh (atanh(±1) is infinite)."""


class TaskVectorEnv(gym.vector.VectorEnv):
    """`env` (a `TaskEnv` built with ``auto_reset=False``; this class resets finished envs itself)."""

    def __init__(self, env: TaskEnv, autoreset_mode: AutoresetMode = AutoresetMode.SAME_STEP) -> None:
        if autoreset_mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise ValueError(f"TaskVectorEnv resets SAME_STEP or NEXT_STEP, not {autoreset_mode}")
        self.metadata = {"autoreset_mode": autoreset_mode}
        self.autoreset_mode = autoreset_mode
        self.pending = np.zeros(env.num_envs, dtype=bool)  # NEXT_STEP: envs to restart at the next step
        env.auto_reset = False
        self.env = env
        self.num_envs = env.num_envs
        self.bounded = getattr(env.task, "raw_squash", "none") == "tanh"
        limit = 1.0 if self.bounded else np.inf
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (env.task.n_obs,), np.float32)
        self.single_action_space = gym.spaces.Box(-limit, limit, (env.num_actions,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def raw_actions(self, actions: np.ndarray | torch.Tensor) -> torch.Tensor:
        """The task's raw actions for box actions: atanh of the clipped box action when bounded."""
        u = torch.as_tensor(np.asarray(actions), dtype=torch.float32).reshape(self.num_envs, -1)
        return torch.atanh(u.clamp(-EDGE, EDGE)) if self.bounded else u

    def seed_generators(self, seed: int) -> None:
        """Seed torch's global generator and the task's and provider's ``generator`` from `seed`."""
        torch.manual_seed(seed)
        for k, owner in enumerate((self.env.task, self.env.provider)):
            generator = getattr(owner, "generator", None)
            if isinstance(generator, torch.Generator):
                generator.manual_seed(int(np.random.SeedSequence([seed, k]).generate_state(1)[0]))

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Restart every env (seeding first when `seed` is given; a list's first seed is used)."""
        if isinstance(seed, list):
            seed = seed[0] if seed else None
        super().reset(seed=seed)
        if seed is not None:
            self.seed_generators(seed)
        self.pending[:] = False
        return self.env.reset_all().detach().cpu().numpy().astype(np.float32), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, reward, terminated, truncated, extras = self.env.step(self.raw_actions(actions))
        out = obs.detach().cpu().numpy().astype(np.float32)
        rewards = reward.detach().cpu().numpy().astype(np.float64)
        terms, truncs = terminated.detach().cpu().numpy().copy(), truncated.detach().cpu().numpy().copy()
        info: dict[str, Any] = {}
        for name, values in extras["metrics"].items():
            info[name] = values.detach().cpu().numpy()
            info[f"_{name}"] = np.ones(self.num_envs, dtype=bool)
        done = terms | truncs
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            restart = self.pending.copy()
            if restart.any():  # finished at the last step: this step only starts their new episode
                out = self._restart(restart)
                rewards[restart], terms[restart], truncs[restart] = 0.0, False, False
                done &= ~restart
            self.pending = done
        elif done.any():
            final = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final[i] = out[i].copy()
            info["final_obs"], info["_final_obs"] = final, done.copy()
            out = self._restart(done)
        return out, rewards, terms, truncs, info

    def _restart(self, mask: np.ndarray) -> np.ndarray:
        """Reset the envs of `mask`; every env's observation afterwards."""
        ids = torch.as_tensor(np.flatnonzero(mask), device=self.env.device)
        return self.env.reset_envs(ids).detach().cpu().numpy().astype(np.float32)

    def close_extras(self, **kwargs: Any) -> None:
        self.env.provider.close()


class SingleEnvView(gym.Env):
    """The one env of a 1-env `TaskVectorEnv` as a `gymnasium.Env` (gymnasium's checker, single-env tools).

    The vector env restarts a finished env in the same step; this view returns the finished episode's
    final observation instead, and the caller resets as a `gymnasium.Env` expects.
    """

    def __init__(self, vector: TaskVectorEnv) -> None:
        if vector.num_envs != 1 or vector.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError("SingleEnvView needs a 1-env TaskVectorEnv that resets SAME_STEP")
        self.vector = vector
        self.observation_space = vector.single_observation_space
        self.action_space = vector.single_action_space
        self.metadata = {"render_modes": []}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, _ = self.vector.reset(seed=seed)
        return obs[0], {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.vector.step(np.asarray(action, np.float32)[None])
        finished = bool(info.get("_final_obs", np.zeros(1, bool))[0])
        out = info["final_obs"][0] if finished else obs[0]
        metrics = {k: v[0] for k, v in info.items() if not k.startswith("_") and k != "final_obs"}
        return out, float(reward[0]), bool(terminated[0]), bool(truncated[0]), metrics

    def close(self) -> None:
        self.vector.close()
