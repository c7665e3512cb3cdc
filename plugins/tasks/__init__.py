"""Built-in RL task plugins (importing this registers them)."""

from plugins.tasks import trajectory_tracking  # noqa: F401
