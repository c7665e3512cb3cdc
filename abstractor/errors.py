"""Errors that the CLI turns into one clear sentence and a non-zero exit code."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class AbstractorError(Exception):
    """Base of every error a user can cause; `exit_code` is what the CLI exits with."""

    exit_code: int = 1


class UsageError(AbstractorError):
    """Bad input: a malformed spec, an unknown plugin or signal, an unusable file."""

    exit_code = 2


def closest(name: str, candidates: Iterable[str]) -> str | None:
    """The candidate most similar to `name`, or None when nothing is close."""
    matches = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return matches[0] if matches else None


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """A "; did you mean 'x'?" suffix, or an empty string."""
    match = closest(name, candidates)
    return f"; did you mean '{match}'?" if match else ""
