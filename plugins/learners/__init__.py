"""Built-in learners: PPO from rsl-rl."""

from plugins.learners import rsl_rl_ppo  # noqa: F401
