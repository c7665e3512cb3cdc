"""Built-in excitation plugins (importing this registers them)."""

from plugins.excitation import vehicle_maneuvers  # noqa: F401
