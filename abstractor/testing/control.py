"""The contract suites of the control plugins: task, shield and learner, tested on their behaviour.

The task and learner suites run the plugin in a spec's own environment: the spec's backend simulates
`num_envs` rest-start references of its first training regime (recorded as the transfer stage records
them), and the spec's task, with the suite's `params` over the spec's, runs on those simulators
through a `TaskEnv` (with the spec's shield, if any). Nothing is trained or collected beforehand.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, cast

import torch

from abstractor.contracts.backend import Backend, SignalCatalog
from abstractor.contracts.learner import Learner
from abstractor.contracts.shield import Shield
from abstractor.contracts.task import Task
from abstractor.data.reader import Dataset
from abstractor.dynamics.checkpoint import context_length
from abstractor.dynamics.projection import Projection
from abstractor.env.backend_provider import BackendProvider
from abstractor.env.build import build_backend, build_shield, build_task, derived_plugins
from abstractor.env.learn import history_length, reference_length
from abstractor.env.provider import Provider
from abstractor.env.references import Segment, record_references
from abstractor.env.task_env import RslRlVecEnv, TaskEnv
from abstractor.spec import AbstractionSpec, load_spec
from abstractor.testing.contracts import PluginContract


@dataclass(frozen=True)
class _Catalog:
    """What `Projection.from_spec` reads of a dataset, taken from the backend instead."""

    catalog: SignalCatalog
    command_names: tuple[str, ...]

    @classmethod
    def of(cls, backend: Backend) -> _Catalog:
        catalog = backend.catalog()
        return cls(catalog, catalog.of_kind("command").names)


@functools.cache
def _references(
    path: str, profile: str | None, overrides: tuple[str, ...], count: int
) -> tuple[AbstractionSpec, Projection, tuple[Segment, ...]]:
    """The spec, its projection and `count` references recorded in the simulator (cached per spec)."""
    spec = load_spec(path, profile, list(overrides))
    backend = build_backend(spec)
    projection = Projection.from_spec(spec, cast(Dataset, _Catalog.of(backend)))
    context = (
        context_length(spec.model.plugin, spec.model.params, projection) if spec.model is not None else 1
    )
    segments = record_references(spec, backend, projection, derived_plugins(spec, projection),
                                 spec.training_regimes[0], count, reference_length(spec),
                                 history_length(spec, context), seed=0)  # fmt: skip
    return spec, projection, tuple(segments)


_RUNS: dict[tuple[type, int], tuple[torch.Tensor, torch.Tensor, int]] = {}
"""TaskContract.run's results by suite and seed."""


class SpecEnvironment:
    """Settings of the suites that run a plugin in a spec's environment."""

    spec: ClassVar[str | Path | None] = None
    """A spec file whose task section uses a plugin of this kind (its task, backend and shield are used)."""
    profile: ClassVar[str | None] = None
    """The spec's profile (e.g. "smoke"), or None."""
    overrides: ClassVar[tuple[str, ...]] = ()
    """`-o` overrides of the spec, e.g. ("backend.params.settle_s=0.2",)."""
    num_envs: ClassVar[int] = 2
    """Envs (one simulator and one recorded reference each)."""

    def task_env(self, task_params: dict[str, Any]) -> TaskEnv:
        """A fresh `TaskEnv` of the spec's task, with `task_params` over the spec's task params."""
        assert self.spec, "set spec: a spec file whose task the suite's environment is built from"
        spec, projection, segments = _references(str(self.spec), self.profile, self.overrides, self.num_envs)
        backend = build_backend(spec)
        provider = BackendProvider(spec, backend, projection, derived_plugins(spec, projection),
                                   tuple(spec.regimes), len(segments))  # fmt: skip
        task = build_task(spec, provider.layout, segments, len(segments), task_params)
        return TaskEnv(task, provider, build_shield(spec))


class TaskContract(PluginContract, SpecEnvironment):
    """A task: observations and rewards of the right shape and finite, evaluation mode deterministic.

    Set `spec` to a spec whose task is this plugin; `params` are merged over the spec's task params.
    """

    kind = "task"
    steps: ClassVar[int] = 6
    """Policy steps of each run under seeded random policy outputs."""

    def run(self, seed: int = 3, fresh: bool = False) -> tuple[torch.Tensor, torch.Tensor, int]:
        """Observations (after the reset and each step), rewards and n_obs of an evaluation-mode run.

        Runs are cached per suite and seed; `fresh` runs again on new simulators.

        Returns:
            Shapes: (steps + 1, num_envs, n_obs) and (steps, num_envs); and n_obs.
        """
        key = (type(self), seed)
        if key in _RUNS and not fresh:
            return _RUNS[key]
        env = self.task_env({**self.params, "evaluation": True, "seed": seed})
        task = env.task
        assert isinstance(task, Task)
        # The task's own rewards, as it returns them (TaskEnv replaces non-finite ones by zeros).
        rewards: list[torch.Tensor] = []
        reward = task.reward

        def recorded(provider: Provider) -> torch.Tensor:
            value = reward(provider)
            rewards.append(value.detach().clone())
            return value

        task.reward = recorded  # type: ignore[method-assign]
        generator = torch.Generator().manual_seed(seed)
        observations = [env.obs.clone()]
        for _ in range(self.steps):
            raw = torch.randn(env.num_envs, env.num_actions, generator=generator)
            obs, _, terminated, truncated, _ = env.step(raw)
            assert terminated.shape == truncated.shape == (env.num_envs,)
            assert terminated.dtype == truncated.dtype == torch.bool
            observations.append(obs.clone())
        env.provider.close()
        assert len(rewards) == self.steps, "TaskEnv.step asks the task for its reward once per step"
        _RUNS[key] = (torch.stack(observations), torch.stack(rewards), env.task.n_obs)
        return _RUNS[key]

    def test_spec_uses_this_task(self) -> None:
        """The suite's spec has this plugin as its task."""
        assert self.spec, "set spec: a spec file whose task the suite's environment is built from"
        spec = _references(str(self.spec), self.profile, self.overrides, self.num_envs)[0]
        assert spec.task is not None and spec.task.plugin == self.plugin_name

    def test_observations_and_rewards_are_finite(self) -> None:
        """Observations of shape (num_envs, n_obs) and rewards of shape (num_envs,), all finite."""
        obs, rewards, n_obs = self.run()
        assert obs.shape == (self.steps + 1, self.num_envs, n_obs)
        assert rewards.shape == (self.steps, self.num_envs)
        assert torch.isfinite(obs).all(), "non-finite observation"
        assert torch.isfinite(rewards).all(), "non-finite reward"

    def test_evaluation_mode_is_deterministic(self) -> None:
        """Two evaluation runs with the same seed and policy outputs: identical observations and rewards."""
        (obs_1, rewards_1, _), (obs_2, rewards_2, _) = self.run(), self.run(fresh=True)
        torch.testing.assert_close(obs_2, obs_1, atol=0, rtol=0)
        torch.testing.assert_close(rewards_2, rewards_1, atol=0, rtol=0)
        assert not torch.equal(obs_1[0], obs_1[-1]), "the observation never changed: nothing was compared"


class ShieldContract(PluginContract):
    """A shield: accepted proposals pass unchanged, a rejected proposal is never returned.

    Set `low` and `high`, the bounds of the setpoint; random safe configurations (clearance > 0) are
    drawn within them and random proposals made from them, `step` × (high − low) away at most.
    """

    kind = "shield"
    low: ClassVar[tuple[float, ...]] = ()
    """Lower bounds of the setpoint. Shape: (n_actions,)."""
    high: ClassVar[tuple[float, ...]] = ()
    """Upper bounds of the setpoint. Shape: (n_actions,)."""
    step: ClassVar[float] = 0.3
    """Largest proposed move per coordinate, as a fraction of its range."""
    batch: ClassVar[int] = 256
    """Proposals checked."""

    def shield(self) -> Shield:
        """The shield, constructed with the validated `params`."""
        shield = self.info.obj(self.validated_params())
        assert isinstance(shield, Shield)
        return shield

    def proposals(self, shield: Shield) -> tuple[torch.Tensor, torch.Tensor]:
        """Safe current setpoints and proposals within the bounds, seeded. Shapes: (n, n_actions) each."""
        assert self.low and len(self.low) == len(self.high), "set low and high, the setpoint's bounds"
        low = torch.tensor(self.low, dtype=torch.float32)
        high = torch.tensor(self.high, dtype=torch.float32)
        generator = torch.Generator().manual_seed(0)
        draw = low + (high - low) * torch.rand(4 * self.batch, len(low), generator=generator)
        current = draw[shield.clearance(draw) > 0][: self.batch]
        assert len(current) >= self.batch // 4, "few configurations within the bounds are safe"
        move = (torch.rand(current.shape, generator=generator) * 2 - 1) * self.step * (high - low)
        return current, torch.clamp(current + move, low, high)

    def test_filter_shapes_and_determinism(self) -> None:
        """A (n, n_actions) finite setpoint and a (n,) bool flag; the same inputs give the same outputs."""
        shield = self.shield()
        current, proposed = self.proposals(shield)
        setpoint, rejected = shield.filter(current, proposed)
        assert setpoint.shape == proposed.shape and torch.isfinite(setpoint).all()
        assert rejected.shape == (len(proposed),) and rejected.dtype == torch.bool
        again, rejected_again = shield.filter(current, proposed)
        torch.testing.assert_close(again, setpoint, atol=0, rtol=0)
        assert torch.equal(rejected_again, rejected)
        assert shield.clearance(proposed).shape == (len(proposed),)

    def test_never_returns_a_rejected_proposal(self) -> None:
        """Rejected: the setpoint differs from the proposal; accepted: it is the proposal; all stay safe."""
        shield = self.shield()
        current, proposed = self.proposals(shield)
        setpoint, rejected = shield.filter(current, proposed)
        assert 0 < int(rejected.sum()) < len(proposed), "the proposals must include safe and unsafe ones"
        moved = (proposed - current).abs().amax(dim=1) > 1e-6
        returned = (setpoint - proposed).abs().amax(dim=1) <= 1e-6
        assert not (rejected & moved & returned).any(), "a rejected proposal was returned"
        torch.testing.assert_close(setpoint[~rejected], proposed[~rejected])
        assert (shield.clearance(setpoint) > 0).all(), "a safe setpoint was filtered into an unsafe one"


class LearnerContract(PluginContract, SpecEnvironment):
    """A learner: trains on a spec's task env and exports a TorchScript policy that runs in it.

    Set `spec` and `train_params` (merged over `params`): a run of two iterations of a tiny network.
    """

    kind = "learner"
    train_params: ClassVar[dict[str, Any]] = {}
    """Params over `params` for the training run (keep it to two iterations of a tiny network)."""

    def test_trains_and_exports_a_policy_that_runs(self, tmp_path: Path) -> None:
        """`learn` returns a checkpoint; `export` writes `policy.pt`, which maps observations to actions."""
        from abstractor.registry import validate_params

        learner = self.info.obj(validate_params(self.info.params, {**self.params, **self.train_params}))
        assert isinstance(learner, Learner)
        env = self.task_env({})
        torch.manual_seed(0)
        checkpoint = learner.learn(RslRlVecEnv(env), tmp_path / "learner")
        assert Path(checkpoint).is_file()
        exported = learner.export(checkpoint, tmp_path / "export")
        assert tmp_path / "export" / "policy.pt" in [Path(p) for p in exported], "export must write policy.pt"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            policy = torch.jit.load(str(tmp_path / "export" / "policy.pt"))
        obs = env.obs.clone()
        for _ in range(3):
            with torch.inference_mode():
                action = policy(obs.float())
            assert action.shape == (env.num_envs, env.num_actions) and torch.isfinite(action).all()
            obs, reward, *_ = env.step(action)
            assert torch.isfinite(obs).all() and torch.isfinite(reward).all()
        env.provider.close()
