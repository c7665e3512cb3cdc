"""Built-in derived-output plugins (importing this registers them)."""

from plugins.derived import planar_pose  # noqa: F401
