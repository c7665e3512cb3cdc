"""rsl-rl's on-policy runner, extended to stamp every checkpoint and to report progress.

Kept apart from `rsl_rl_ppo` and imported only when training starts: importing rsl-rl (tensordict,
GitPython, TensorBoard) costs most of a second, which plugin discovery should not pay.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from typing import Any

from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils.logger import Logger

import abstractor

Progress = Callable[[int, int, float], None]
"""Called after each iteration with (iterations done, target iterations, mean episode return)."""


class ProgressLogger(Logger):
    """rsl-rl's logger (TensorBoard, console) that also calls a `Progress` callback after each iteration."""

    progress: Progress | None = None

    def log(self, it: int, start_it: int, total_it: int, *args: Any, **kwargs: Any) -> None:
        """Log iteration `it` (0-based) as rsl-rl does, then report it to `progress`."""
        super().log(it, start_it, total_it, *args, **kwargs)
        if self.progress is not None:
            # rsl-rl's rolling window: the returns of the last 100 finished episodes.
            mean = statistics.fmean(self.rewbuffer) if self.rewbuffer else float("nan")
            self.progress(it + 1, total_it, mean)


class Runner(OnPolicyRunner):
    """An `OnPolicyRunner` whose checkpoints carry `meta` under `infos[meta_key]`.

    Args:
        env: The rsl-rl vectorised environment.
        train_cfg: The rsl-rl 5.x runner config (see `plugins.learners.rsl_rl_config.train_cfg`).
        log_dir: Where TensorBoard logs and checkpoints go.
        device: Torch device of the policy and the rollout storage.
        meta: Plain-Python description of the run (params, observation layout), stored in every
            checkpoint so that a checkpoint alone rebuilds its policy.
        meta_key: The key of `meta` in the checkpoint's `infos`.
        progress: Optional per-iteration callback.
    """

    def __init__(
        self,
        env: VecEnv,
        train_cfg: dict[str, Any],
        log_dir: str,
        device: str,
        meta: dict[str, Any],
        meta_key: str,
        progress: Progress | None = None,
    ) -> None:
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.meta = meta
        self.meta_key = meta_key
        logger = ProgressLogger(
            log_dir=log_dir,
            cfg=self.cfg,
            env_cfg=env.cfg,
            num_envs=env.num_envs,
            is_distributed=self.is_distributed,
            gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank,
            device=self.device,
        )
        logger.progress = progress
        # Record the git state of this project (rsl-rl would record the repository around its own file).
        logger.git_status_repos = [abstractor.__file__]
        self.logger = logger

    def save(self, path: str, infos: dict[str, Any] | None = None) -> None:
        """Save rsl-rl's checkpoint with `meta` added to its infos."""
        super().save(path, {**(infos or {}), self.meta_key: self.meta})
