"""Shared fixtures: the toy plugins are registered for every test."""

from __future__ import annotations

import os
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
