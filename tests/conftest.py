"""Shared fixtures: the toy plugins are registered for every test."""

from __future__ import annotations

from pathlib import Path

import pytest

import tests.fixtures.toy_plugins  # noqa: F401  (registers toy.* plugins)

ROOT = Path(__file__).resolve().parents[1]
SPECS = Path(__file__).resolve().parent / "specs"


@pytest.fixture
def spec_dir() -> Path:
    return SPECS
