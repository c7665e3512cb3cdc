"""A throwaway plugin distribution, installed with pip, is listed and usable with no edit to abstractor."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PYPROJECT = """
[build-system]
requires = ["setuptools>=70"]
build-backend = "setuptools.build_meta"

[project]
name = "abstractor-throwaway"
version = "0.0.1"

[project.entry-points."abstractor.plugins"]
throwaway = "throwaway_plugin"
broken = "throwaway_broken"

[tool.setuptools]
py-modules = ["throwaway_plugin", "throwaway_broken"]
"""

PLUGIN = '''
"""A pendulum backend shipped by a third party."""
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from abstractor.contracts.backend import Backend, Signal, SignalCatalog, Simulation, StepInfo
from abstractor.registry import backends

XML = """<mujoco><option timestep="0.002"/><worldbody><body name="bob">
<joint name="hinge" type="hinge" axis="0 1 0" damping="0.05"/>
<geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.02" mass="1"/></body></worldbody>
<actuator><motor name="tau" joint="hinge" ctrlrange="-2 2" ctrllimited="true"/></actuator></mujoco>"""


class Params(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    start_angle: float = Field(default=0.3, description="Initial angle in rad.")


class PendulumSim(Simulation):
    def __init__(self, start, sample_dt):
        import mujoco
        self.mj, self.sample_dt, self.start = mujoco, sample_dt, start
        self.model = mujoco.MjModel.from_xml_string(XML)
        self.data = mujoco.MjData(self.model)

    def reset(self):
        self.mj.mj_resetData(self.model, self.data)
        self.data.qpos[0] = self.start

    def step(self, command):
        self.data.ctrl[:] = command
        for _ in range(round(self.sample_dt / self.model.opt.timestep)):
            self.mj.mj_step(self.model, self.data)
        return StepInfo()

    def read(self):
        return np.array([self.data.qpos[0], self.data.qvel[0], self.data.ctrl[0]])


@backends.register("throwaway.pendulum", params=Params)
class PendulumBackend(Backend):
    """A damped pendulum (third-party test plugin)."""

    def catalog(self):
        return SignalCatalog((
            Signal("q", "rad", "hinge angle", circular=True),
            Signal("qd", "rad/s", "hinge rate"),
            Signal("tau", "N*m", "hinge torque", "command", bounds=(-2.0, 2.0)),
        ))

    def make(self, regime, seed, sample_dt):
        return PendulumSim(self.params.start_angle, sample_dt)
'''

SPEC = """
name: pendulum
backend: {plugin: throwaway.pendulum, params: {start_angle: 0.5}}
regimes: {still: {}}
sample_dt: 0.02
state: [{name: q, signal: q}, {name: qd, signal: qd}]
action: [{name: tau, signal: tau}]
"""

USE = """
from abstractor.registry import backends
from abstractor.spec import load_spec
spec = load_spec({spec!r})
info = backends.get(spec.backend.plugin)
backend = info.obj(info.params.model_validate(spec.backend.params))
sim = backend.make(backend.regime_params.model_validate({{}}), 0, spec.sample_dt)
sim.reset()
for _ in range(50):
    sim.step([0.0])
q = sim.read()[0]
assert abs(q) < 0.5, q  # it swung back from 0.5 rad
print("swung to", q, "origin", info.origin)
"""


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("throwaway")
    src = root / "src"
    src.mkdir()
    (src / "pyproject.toml").write_text(PYPROJECT)
    (src / "throwaway_plugin.py").write_text(PLUGIN)
    (src / "throwaway_broken.py").write_text("raise ImportError('this plugin needs a missing library')\n")
    target = root / "site"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(target),
            str(src),
        ],
        check=False,
        capture_output=True,
        text=True,
    )
    assert (target / "throwaway_plugin.py").is_file(), result.stderr
    (root / "pendulum.yaml").write_text(SPEC)
    return target


def run(site: Path, *args: str, columns: int = 250) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(site), "COLUMNS": str(columns)}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, check=False)


def test_listed_with_its_distribution(site: Path) -> None:
    result = run(site, "-m", "abstractor", "plugins", "list", "--kind", "backend")
    assert result.returncode == 0, result.stderr
    row = next(line for line in result.stdout.splitlines() if "throwaway.pendulum" in line)
    assert "backend" in row and "abstractor-throwaway 0.0.1" in row and "start_angle: float = 0.3" in row
    # The broken entry point of the same distribution is a warning, not a crash.
    assert "entry point 'broken' of abstractor-throwaway 0.0.1 failed to load" in result.stderr


def test_listed_readably_in_80_columns(site: Path) -> None:
    # A long name and origin leave no room for a params column: each plugin gets a block instead.
    result = run(site, "-m", "abstractor", "plugins", "list", "--kind", "backend", columns=80)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert max(len(line) for line in lines) <= 80
    head = next(i for i, line in enumerate(lines) if "throwaway.pendulum" in line)
    assert lines[head].startswith("backend throwaway.pendulum (abstractor-throwaway 0.0.1): A damped")
    assert "    params: start_angle: float = 0.3" in lines[head + 1 : head + 3]


def test_usable_from_a_spec(site: Path) -> None:
    spec = site.parent / "pendulum.yaml"
    validated = run(site, "-m", "abstractor", "spec", "validate", str(spec))
    assert validated.returncode == 0, validated.stderr
    used = run(site, "-c", textwrap.dedent(USE.format(spec=str(spec))))
    assert used.returncode == 0, used.stderr
    assert "origin abstractor-throwaway 0.0.1" in used.stdout


def test_not_visible_without_the_distribution() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "abstractor", "plugins", "list"], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0
    assert "throwaway.pendulum" not in result.stdout
