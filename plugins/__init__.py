"""Built-in plugins (this distribution's entry point).

The registry loads this package and calls `register_plugins`, which imports every built-in (each
registers itself). Importing one plugin module imports only what that module needs, so a collection
worker handed its backend and excitation does not pay for torch, Pinocchio and the rest.
"""


def register_plugins() -> None:
    """Import (and so register) every built-in plugin."""
    from plugins import derived, excitation, learners, models, shields, tasks, tracked, vehicle  # noqa: F401
