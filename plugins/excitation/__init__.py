"""Built-in excitation plugins (importing this registers them)."""

from plugins.excitation import arm_targets, tracked_maneuvers, vehicle_maneuvers  # noqa: F401
