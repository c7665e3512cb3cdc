"""Built-in plugins. Importing this package registers them (it is this distribution's entry point)."""

from plugins import derived, excitation, learners, models, shields, tasks, tracked, vehicle  # noqa: F401
