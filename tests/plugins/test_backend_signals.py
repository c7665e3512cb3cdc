"""The shipped specs' simulators against recorded signal arrays: a refactor of a backend changes no physics.

Every regime of `specs/hmmwv.yaml`, `specs/tracked_vehicle.yaml` and `specs/arm.yaml` is reset and
driven for 1.5 s by a fixed smooth command sequence inside each command's bounds; every sample
`read()` returns and every step's status must equal `tests/assets/backend_signals.npz` (to 1e-9).
A change meant to change the physics bumps the backend's `version` (tests/test_backend_versions.py)
and rewrites the file:

    .venv/bin/python -m tests.plugins.test_backend_signals --write
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from abstractor.env.build import build_backend
from abstractor.registry import validate_params
from abstractor.spec import load_spec
from tests.conftest import ROOT

GOLDEN = ROOT / "tests" / "assets" / "backend_signals.npz"
SPECS = ("hmmwv", "tracked_vehicle", "arm")
SECONDS = 1.5
SCENE_SEED = 7
AMPLITUDE = {"hmmwv": 0.3, "tracked_vehicle": 0.3, "arm": 0.1}
"""Each command's swing as a fraction of its range; the arm's joints range widely, and a tenth keeps the
arm clear of the hull for the whole run."""


def cases() -> list[tuple[str, str]]:
    return [(name, regime) for name in SPECS for regime in load_spec(ROOT / "specs" / f"{name}.yaml").regimes]


def commands(
    start: np.ndarray, bounds: list[tuple[float, float]], samples: int, amplitude: float
) -> np.ndarray:
    """Each command a slow sine about its value at rest (`start`), `amplitude` of its range high, at its
    own frequency and phase, clipped to its bounds."""
    t = np.arange(samples)[:, None] * 0.02
    k = np.arange(len(bounds))[None]
    low, high = (np.array([b[i] for b in bounds]) for i in (0, 1))
    wave = start + amplitude * (high - low) * np.sin(2 * np.pi * (0.3 + 0.17 * k) * t + 0.9 * k)
    return np.clip(wave, low, high)


def simulate(name: str, regime: str) -> tuple[np.ndarray, np.ndarray]:
    """The samples (reset, then each step; (T + 1, signals)) and the step statuses (T, 2: unstable,
    terminated) of one regime; stepping stops after a terminating or unstable step."""
    spec = load_spec(ROOT / "specs" / f"{name}.yaml")
    backend = build_backend(spec)
    params = validate_params(backend.regime_params, spec.regimes[regime].backend)
    sim = backend.make(params, SCENE_SEED, spec.sample_dt)
    catalog = backend.catalog()
    bounds = [sig.bounds or (-1.0, 1.0) for sig in catalog.of_kind("command")]
    columns = [catalog.names.index(sig.name) for sig in catalog.of_kind("command")]
    sim.reset()
    rows, status = [sim.read()], []
    for command in commands(rows[0][columns], bounds, round(SECONDS / spec.sample_dt), AMPLITUDE[name]):
        info = sim.step(command)
        rows.append(sim.read())
        status.append((info.unstable, info.terminated))
        if info.unstable or info.terminated:
            break
    sim.close()
    return np.array(rows), np.array(status, dtype=np.float64)


@pytest.mark.parametrize(("name", "regime"), cases())
def test_the_simulator_gives_the_recorded_signals(name: str, regime: str) -> None:
    golden = np.load(GOLDEN)
    rows, status = simulate(name, regime)
    key = f"{name}.{regime}"
    assert len(rows) > 10
    np.testing.assert_array_equal(status, golden[f"{key}.status"])
    np.testing.assert_allclose(
        rows,
        golden[f"{key}.signals"],
        rtol=1e-9,
        atol=1e-9,
        err_msg=f"{key}: the backend's signals changed; if that is meant, bump its version and rewrite "
        f"{GOLDEN.name} (see this file's docstring)",
    )


def write() -> None:
    arrays = {}
    for name, regime in cases():
        rows, status = simulate(name, regime)
        arrays[f"{name}.{regime}.signals"], arrays[f"{name}.{regime}.status"] = rows, status
        print(f"{name}.{regime}: {rows.shape[0]} samples of {rows.shape[1]} signals")
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN, **arrays)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python -m tests.plugins.test_backend_signals --write")
    write()
    print(f"wrote {Path(GOLDEN).relative_to(ROOT)}")
