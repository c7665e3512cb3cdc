"""Frames of transfer rollouts: only a missing GL context is skipped (with a warning); other errors stop."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from abstractor.env.transfer import _render
from abstractor.errors import UsageError
from tests.fixtures.toy_plugins import CartSim


class BrokenCamera(CartSim):
    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        raise ValueError("camera 'chase' does not exist")


class NoGL(CartSim):
    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        raise RuntimeError("Cannot create an EGL context.")


class Painted(CartSim):
    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        return np.full((height, width, 3), 128, dtype=np.uint8)


def render_frames(sim: CartSim, out: Path) -> list[Path]:
    env = SimpleNamespace(provider=SimpleNamespace(sims=[sim]))
    _render(env, {"smooth": 0}, torch.ones(1, dtype=torch.bool), out, 7)  # type: ignore[arg-type]
    return sorted(out.glob("*.png"))


@pytest.fixture(autouse=True)
def headless_gl(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")


def cart(cls: type[CartSim]) -> CartSim:
    return cls(2.0, 0.5, 0.0, 0, 0.02)


def test_a_rendered_frame_is_saved(tmp_path: Path) -> None:
    assert [p.name for p in render_frames(cart(Painted), tmp_path)] == ["smooth_step007.png"]


def test_a_rendering_error_other_than_gl_stops_the_transfer_with_a_sentence(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"^rendering failed \(camera 'chase' does not exist\)$"):
        render_frames(cart(BrokenCamera), tmp_path)


def test_a_missing_gl_context_is_skipped_with_a_warning(tmp_path: Path) -> None:
    with pytest.warns(RuntimeWarning, match="no frames rendered, no GL context"):
        assert render_frames(cart(NoGL), tmp_path) == []


def test_a_backend_that_does_not_render_is_skipped(tmp_path: Path) -> None:
    assert render_frames(cart(CartSim), tmp_path) == []
