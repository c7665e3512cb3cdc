"""Built-in plugins. Importing this package registers them (it is this distribution's entry point)."""

from plugins import derived, excitation, models, vehicle  # noqa: F401
