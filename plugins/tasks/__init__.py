"""Built-in RL task plugins (importing this registers them)."""

from plugins.tasks import arm_reach, planar_goal_reach, trajectory_tracking  # noqa: F401
