"""Built-in derived-output plugins (importing this registers them)."""

from plugins.derived import pinocchio_fk, planar_pose, se3_pose  # noqa: F401
