"""abstractor: declarative neural reduced-dynamics abstractions of robots."""

from typing import Any

__version__ = "0.1.0"

__all__ = ["__version__", "make_env"]


def __getattr__(name: str) -> Any:
    """`abstractor.make_env` (`abstractor.api.make_env`), imported on first use: `import abstractor`
    stays light for the CLI and for spawned workers."""
    if name == "make_env":
        from abstractor.api import make_env

        return make_env
    raise AttributeError(f"module 'abstractor' has no attribute '{name}'")
