"""A new robot from plugins alone: a toy distribution whose task and model params share no names with
the shipped plugins' runs `abstractor run -p smoke` and a history search end to end.

The distribution (installed with pip into a folder on PYTHONPATH, found through its entry point) holds
a damped MuJoCo pendulum backend, a torque-step excitation, the bob's position as a derived output, a
causal-convolution dynamics model (`toy.conv`, params `taps` and `channels`) and a swing-to-angle
task (`toy.swing`, params `angle`, `spin`, `torque`, `goal_rad`, `gain_nm`, `episode_len`). Nothing in
abstractor names them: the core reads the task's `TaskParams` fields and the model's contract
(`context_length`, `history_params`) only.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from plugins.models.mlp import WindowMLPParams
from plugins.models.transformer import CausalTransformerParams
from plugins.tasks.trajectory_tracking_params import TrajectoryTrackingParams
from tests.test_third_party_plugin import PLUGIN

PYPROJECT = """
[build-system]
requires = ["setuptools>=70"]
build-backend = "setuptools.build_meta"

[project]
name = "abstractor-toy"
version = "0.0.1"

[project.entry-points."abstractor.plugins"]
toy = "toy_robot"

[tool.setuptools]
py-modules = ["toy_robot"]
"""

TOY = '''

import math

import torch
from torch import nn

from abstractor.contracts.derived import Derived
from abstractor.contracts.env import Layout, Provider
from abstractor.contracts.excitation import Excitation, Maneuver
from abstractor.contracts.kit import SegmentBank, finite_or_zero, nonfinite_rows
from abstractor.contracts.model import DynamicsModel
from abstractor.contracts.task import Task, TaskParams
from abstractor.registry import derived, excitations, models, tasks


class StepsParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    seconds: float = Field(default=2.0, gt=0, description="Episode length (s).")
    hold_s: float = Field(default=0.25, gt=0, description="Seconds each torque step is held.")


@excitations.register("toy.steps", params=StepsParams)
class TorqueSteps(Excitation):
    """Random torque steps within the command bounds (toy)."""

    def families(self):
        return ("steps",)

    def episode(self, rng, commands, sample_dt):
        n = round(self.params.seconds / sample_dt)
        hold = max(round(self.params.hold_s / sample_dt), 1)
        lo, hi = commands.signals[0].bounds
        levels = rng.uniform(lo, hi, size=(n // hold + 1, 1))
        return Maneuver(np.repeat(levels, hold, axis=0)[:n], "steps")


class BobParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    length_m: float = Field(default=0.5, gt=0, description="Pivot to bob (m).")


@derived.register("toy.bob", params=BobParams)
class Bob(Derived):
    """The bob's position (x, y) in the swing plane (toy)."""

    def inputs(self):
        return ("theta",)

    def outputs(self):
        return ("x", "y")

    def reset(self, initial):
        pass

    def step(self, z):
        r = self.params.length_m
        return torch.cat([r * torch.sin(z), -r * torch.cos(z)], dim=1)


class ConvParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    taps: int = Field(default=6, ge=1, description="Tokens each prediction sees.")
    channels: int = Field(default=32, ge=1, description="Hidden channels.")


@models.register("toy.conv", params=ConvParams)
class CausalConv(DynamicsModel):
    """A causal convolution over the last `taps` tokens, then an MLP (toy)."""

    def __init__(self, params, n_state, n_action, n_context):
        super().__init__(params, n_state, n_action, n_context)
        self.conv = nn.Conv1d(self.token_dim, params.channels, params.taps)
        self.head = nn.Sequential(nn.GELU(), nn.Linear(params.channels, params.channels), nn.GELU(),
                                  nn.Linear(params.channels, n_state))

    @property
    def context_length(self):
        return self.params.taps

    @classmethod
    def history_params(cls, history):
        return {"taps": history}

    def forward(self, tokens):
        x = nn.functional.pad(tokens.transpose(1, 2), (self.params.taps - 1, 0))
        return self.head(self.conv(x).transpose(1, 2))


class SwingParams(TaskParams):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    angle: str = Field(description="State channel of the angle (rad).")
    spin: str = Field(description="State channel of the angular rate (rad/s).")
    torque: str = Field(description="Action channel of the torque.")
    goal_rad: float = Field(default=1.0, description="Angle to hold (rad).")
    gain_nm: float = Field(default=2.0, gt=0, description="Torque = gain_nm * tanh(raw).")
    episode_len: int = Field(default=20, ge=1, description="Policy steps per episode.")
    action_repeat: int = Field(default=1, ge=1, description="Model steps per policy step.")
    history: int = Field(default=2, ge=1, description="Policy steps of history.")
    reference_s: float = Field(default=0.2, gt=0, description="Seconds of each segment.")


@tasks.register("toy.swing", params=SwingParams)
class Swing(Task):
    """Swing the pendulum to `goal_rad` and hold it (toy)."""

    raw_squash = "tanh"

    def __init__(self, params, layout, segments, num_envs, dt, device):
        super().__init__(params, layout, segments, num_envs, dt, device)
        self.n_obs, self.n_actions = 4, 1
        self.action_repeat, self.max_steps = params.action_repeat, params.episode_len
        self.bank = SegmentBank.build(segments, layout, "toy.swing", device)
        self.columns = (layout.s(params.angle), layout.s(params.spin))
        self.torque_column = layout.a(params.torque)
        self.generator = torch.Generator().manual_seed(params.seed)
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=device)

    def reset(self, env_ids, provider):
        ids = env_ids.to(self.device)
        seg = ids % len(self.bank) if self.params.evaluation else self.bank.draw(len(ids), self.generator)
        self.steps[ids] = 0
        return self.bank.warm_start(seg)

    def process_action(self, raw):
        out = torch.zeros(raw.shape[0], len(self.layout.action), device=self.device)
        out[:, self.torque_column] = self.params.gain_nm * torch.tanh(raw[:, 0].float())
        return out

    def after_step(self, provider):
        self.steps += 1

    def observe(self, provider):
        z = provider.z.float()
        angle, spin = z[:, self.columns[0]], z[:, self.columns[1]]
        goal = torch.full_like(angle, self.params.goal_rad)
        return finite_or_zero(torch.stack([torch.sin(angle), torch.cos(angle), spin / 5, goal], dim=1))

    def error(self, provider):
        return (provider.z[:, self.columns[0]].float() - self.params.goal_rad).abs()

    def reward(self, provider):
        return -self.error(provider)

    def terminated(self, provider):
        return nonfinite_rows(provider.z)

    def truncated(self):
        return self.steps >= self.params.episode_len

    def metrics(self):
        return {"steps": self.steps.float()}
'''

SPEC = """
name: toy_pendulum
backend: {plugin: throwaway.pendulum, params: {start_angle: 0.2}}
regimes: {still: {}}
sample_dt: 0.02
state: [{name: theta, signal: q}, {name: omega, signal: qd}]
action: [{name: tau, signal: tau}]
derived:
  bob: {plugin: toy.bob, inputs: {theta: theta}}
collection:
  excitation: {plugin: toy.steps, params: {seconds: 2.0}}
  episodes: {still: 12}
  warmup_s: 0.0
  workers: 1
model: {plugin: toy.conv, params: {taps: 6, channels: 16}}
training: {epochs: 2, batches_per_epoch: 5, warmup_steps: 2, batch_size: 8}
selection: {trajectory: bob, horizons_s: [0.5], episodes_per_regime: 2, min_distance_m: 0.0}
task:
  plugin: toy.swing
  params: {angle: theta, spin: omega, torque: tau, goal_rad: 0.8}
learner:
  plugin: rsl_rl.ppo
  num_envs: 8
  references_per_regime: 4
  params: {iterations: 2, num_steps_per_env: 8, actor_hidden: [16], critic_hidden: [16], num_mini_batches: 2}
transfer: {references_per_regime: 3}
search: {history: [6, 3], n_trials: 2, level3_factor: 10.0}
profiles:
  smoke: {}
"""


def _param_names(model: type) -> set[str]:
    return set(model.model_fields)


def test_the_toy_params_share_no_names_with_the_shipped_ones() -> None:
    """Apart from the `TaskParams` contract, the toy's names are its own (so the core cannot read them by name)."""
    from abstractor.contracts.task import TaskParams
    from plugins.tasks.arm_reach_params import ArmReachParams
    from plugins.tasks.planar_goal_reach_params import PlanarGoalReachParams

    toy_task = {"angle", "spin", "torque", "goal_rad", "gain_nm", "episode_len"}
    shipped = (
        _param_names(TrajectoryTrackingParams)
        | _param_names(ArmReachParams)
        | _param_names(PlanarGoalReachParams)
    )
    assert not toy_task & (shipped - _param_names(TaskParams))
    assert not {"taps", "channels"} & (_param_names(CausalTransformerParams) | _param_names(WindowMLPParams))


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("toy")
    src = root / "src"
    src.mkdir()
    (src / "pyproject.toml").write_text(PYPROJECT)
    (src / "toy_robot.py").write_text(PLUGIN + TOY)
    target = root / "site"
    result = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target",
         str(target), str(src)],
        check=False, capture_output=True, text=True,
    )  # fmt: skip
    assert (target / "toy_robot.py").is_file(), result.stderr
    (root / "toy.yaml").write_text(SPEC)
    return target


def _abstractor(site: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(site), "COLUMNS": "250", "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "abstractor", *args], capture_output=True, text=True, env=env, check=False,
        timeout=900,
    )  # fmt: skip


def test_run_end_to_end(site: Path, tmp_path: Path) -> None:
    spec = str(site.parent / "toy.yaml")
    validated = _abstractor(site, "spec", "validate", spec)
    assert validated.returncode == 0, validated.stdout + validated.stderr
    runs = tmp_path / "runs"
    result = _abstractor(site, "run", spec, "-p", "smoke", "--runs-dir", str(runs))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    (transfer_json,) = runs.glob("toy_pendulum/transfer-*/transfer.json")
    battery = json.loads(transfer_json.read_text())["batteries"]["references"]
    assert len(battery["episodes"]) == 3
    assert all(e["status"] in ("completed", "terminated") for e in battery["episodes"])
    assert {"bob.x", "bob.y", "steps"} <= set(battery["episodes"][0])
    (nrd,) = runs.glob("toy_pendulum/nrd-*")
    assert list(nrd.glob("epoch-*.safetensors"))


def test_history_search_end_to_end(site: Path, tmp_path: Path) -> None:
    """`search.history` writes the toy model's own `taps` through `history_params`."""
    spec = str(site.parent / "toy.yaml")
    runs = tmp_path / "runs"
    result = _abstractor(site, "search", spec, "-p", "smoke", "--runs-dir", str(runs))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    from safetensors import safe_open

    taps = set()
    for checkpoint in runs.glob("toy_pendulum/nrd-*/epoch-0001.safetensors"):
        with safe_open(str(checkpoint), "pt") as handle:
            taps.add(json.loads(handle.metadata()["model_params"])["taps"])
    assert taps == {6, 3}  # both history candidates trained, each with its own taps
