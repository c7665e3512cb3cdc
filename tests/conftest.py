"""Shared fixtures: the toy plugins are registered for every test."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

# Headless rendering: MuJoCo fixes its GL backend at first import, which may happen in any test module.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

import tests.fixtures.toy_plugins  # noqa: F401  (registers toy.* plugins)

ROOT = Path(__file__).resolve().parents[1]
SPECS = Path(__file__).resolve().parent / "specs"


@pytest.fixture
def spec_dir() -> Path:
    return SPECS


@pytest.fixture
def mujoco_warnings() -> Iterator[list[str]]:
    """MuJoCo's warnings, collected instead of printed (and written to MUJOCO_LOG.TXT)."""
    import mujoco

    warnings: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(warnings.append)
    yield warnings
    mujoco.set_mju_user_warning(previous)
