"""Shared CLI plumbing: error handling and consoles."""

from __future__ import annotations

import functools
import traceback
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console

from abstractor.errors import AbstractorError
from abstractor.spec import SpecError

F = TypeVar("F", bound=Callable[..., Any])

console = Console()
state = {"debug": False}


def fail(message: str, code: int) -> typer.Exit:
    """Print `message` to stderr as one unwrapped line and return the Exit to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def handles_errors(func: F) -> F:
    """Turn user errors into a message and an exit code; tracebacks only with --debug."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except SpecError as exc:
            if state["debug"]:
                traceback.print_exc()
            for issue in exc.issues:
                typer.echo(f"error: {issue}", err=True)
            raise typer.Exit(exc.exit_code) from None
        except AbstractorError as exc:
            if state["debug"]:
                traceback.print_exc()
            raise fail(str(exc), exc.exit_code) from None
        except KeyboardInterrupt:
            raise fail("interrupted", 130) from None

    return wrapper  # type: ignore[return-value]
