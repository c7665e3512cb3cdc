"""`abstractor.contracts.mujoco_sim`: MuJoCo's silent resets are seen, on a tiny real model."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from abstractor.contracts.mujoco_sim import BadStateWatch, mujoco_fingerprint, mujoco_version

XML = """
<mujoco>
  <worldbody>
    <body pos="0 0 1"><freejoint/><geom size="0.1"/></body>
    <body><joint name="hinge" type="hinge"/><geom size="0.05" pos="0.2 0 0"/></body>
  </worldbody>
  <actuator><motor joint="hinge"/></actuator>
</mujoco>
"""


@pytest.fixture
def quiet(mujoco_warnings: list[str]) -> list[str]:
    """MuJoCo's warnings, collected instead of printed."""
    return mujoco_warnings


def model() -> tuple[mujoco.MjModel, mujoco.MjData, BadStateWatch]:
    m = mujoco.MjModel.from_xml_string(XML)
    d = mujoco.MjData(m)
    watch = BadStateWatch(mujoco, d)
    watch.arm()
    return m, d, watch


def test_a_huge_velocity_is_reset_by_mujoco_and_reported(quiet: list[str]) -> None:
    m, d, watch = model()
    for _ in range(10):
        mujoco.mj_step(m, d)
    assert watch.check() is None
    d.qvel[0] = 1e12
    mujoco.mj_step(m, d)
    # What an isfinite check sees: a finite state, one step after the start (MuJoCo reset it).
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
    assert d.time == pytest.approx(m.opt.timestep) and d.qpos[2] == pytest.approx(1.0, abs=1e-4)
    info = watch.check()
    assert info is not None and info.unstable
    assert info.reason == "MuJoCo reset a non-finite or huge state (bad qvel)" and quiet


def test_a_second_reset_is_seen_although_the_counter_does_not_grow(quiet: list[str]) -> None:
    m, d, watch = model()
    d.qvel[0] = 1e12
    mujoco.mj_step(m, d)
    assert d.warning[mujoco.mjtWarning.mjWARN_BADQVEL].number == 1
    watch.arm()  # a new episode
    assert watch.check() is None
    d.qvel[0] = np.nan
    mujoco.mj_step(m, d)
    assert d.warning[mujoco.mjtWarning.mjWARN_BADQVEL].number == 1  # MuJoCo's reset cleared it first
    info = watch.check()
    assert info is not None and "bad qvel" in info.reason


def test_a_non_finite_force_and_a_non_finite_control_are_reported(quiet: list[str]) -> None:
    m, d, watch = model()
    d.qfrc_applied[0] = np.inf
    mujoco.mj_step(m, d)
    info = watch.check()
    assert info is not None and info.reason == "MuJoCo reset a non-finite or huge state (bad qacc)"
    m, d, watch = model()
    d.ctrl[0] = np.nan
    mujoco.mj_step(m, d)
    info = watch.check()
    assert info is not None and info.unstable
    assert info.reason == "MuJoCo dropped a non-finite or huge control"


def test_fingerprint_changes_with_the_model_the_numbers_and_mujoco(monkeypatch: pytest.MonkeyPatch) -> None:
    base = mujoco_fingerprint(XML, {"mass": 1.0})
    assert base == mujoco_fingerprint(XML, {"mass": 1.0}) and len(base) == 64
    assert mujoco_fingerprint(XML.replace("0.1", "0.11"), {"mass": 1.0}) != base
    assert mujoco_fingerprint(XML, {"mass": 1.5}) != base
    assert mujoco_version() == mujoco.__version__
    monkeypatch.setattr("abstractor.contracts.mujoco_sim.mujoco_version", lambda: "0.0.1")
    assert mujoco_fingerprint(XML, {"mass": 1.0}) != base
