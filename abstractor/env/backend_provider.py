"""`BackendProvider`: the high-fidelity simulators, their full state projected through P."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from abstractor.contracts.backend import Backend, SignalCatalog, Simulation, StepInfo
from abstractor.contracts.derived import Derived
from abstractor.dynamics.projection import Projection
from abstractor.env.derived_chain import step_derived
from abstractor.env.provider import Layout, Provider, WarmStart
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.spec import AbstractionSpec


def default_commands(commands: SignalCatalog) -> np.ndarray:
    """The command a simulator gets for signals the policy does not drive: 0, clipped to each bounds."""
    return np.array([0.0 if s.bounds is None else float(np.clip(0.0, *s.bounds)) for s in commands])


class BackendProvider(Provider):
    """One simulator per env, stepped in turn in this process.

    Derived outputs are read from the simulator where the spec maps them to signals
    (`derived.<name>.truth`, e.g. the chassis pose), and integrated from the projected state otherwise.

    Args:
        spec: The resolved spec (backend, regimes, sample_dt).
        backend: The constructed backend.
        projection: Which signals are the state; which commands the actions drive.
        derived: Derived plugins by entry name, with the state/action columns of their inputs.
        regimes: Regime names; `WarmStart.regime` indexes them.
        num_envs: Number of simulators.
    """

    def __init__(
        self,
        spec: AbstractionSpec,
        backend: Backend,
        projection: Projection,
        derived: Mapping[str, tuple[Derived, list[int]]],
        regimes: tuple[str, ...],
        num_envs: int,
    ) -> None:
        self.spec, self.backend, self.projection = spec, backend, projection
        self.device = torch.device("cpu")
        self.num_envs, self.dt = num_envs, spec.sample_dt
        catalog = backend.catalog()
        self.state_columns = catalog.indices(projection.state_signals)
        commands = catalog.of_kind("command")
        self.command_names = commands.names
        self.action_to_command = [self.command_names.index(s) for s in projection.action_signals]
        self.command_default = default_commands(commands)
        self.truth: dict[str, list[int | None]] = {}
        for name, (plugin, _) in derived.items():
            mapping = spec.derived[name].truth
            self.truth[name] = [catalog.index(mapping[o]) if o in mapping else None for o in plugin.outputs()]
        self.plugins = dict(derived)
        self.layout = Layout(projection.state_names, projection.action_names,
                             {name: plugin.outputs() for name, (plugin, _) in derived.items()}, regimes)  # fmt: skip
        self.sims: list[Simulation | None] = [None] * num_envs
        self.origin: list[np.ndarray] = [np.zeros(len(catalog))] * num_envs
        n = projection.n_state
        self.z = torch.zeros(num_envs, n, dtype=torch.float64)
        self.regime = torch.zeros(num_envs, dtype=torch.long)
        self.failed = torch.zeros(num_envs, dtype=torch.bool)
        self.ended = torch.zeros(num_envs, dtype=torch.bool)
        #: Why the simulator ended or failed each env's episode ("" while it runs).
        self.reason = [""] * num_envs
        self.catalog = catalog
        self.derived = {
            name: torch.zeros(num_envs, len(p.outputs()), dtype=torch.float64)
            for name, (p, _) in derived.items()
        }
        self.signals = np.zeros((num_envs, len(catalog)))

    def reset(self, env_ids: torch.Tensor, warm: WarmStart) -> None:
        if len(warm.commands) != len(env_ids):
            raise UsageError("a BackendProvider reset needs the commands that lead to each warm-start state")
        for k, env in enumerate(env_ids.tolist()):
            if self.sims[env] is not None:
                self.sims[env].close()
            regime = self.layout.regimes[int(warm.regime[k])]
            params = validate_params(self.backend.regime_params, self.spec.regimes[regime].backend)
            sim = self.backend.make(params, int(warm.seed[k]), self.spec.sample_dt)
            sim.reset()
            self.sims[env] = sim
            self.signals[env] = sim.read()
            self.origin[env] = self.signals[env].copy()
            self.failed[env] = False
            self.ended[env] = False
            self.reason[env] = ""
            self.regime[env] = int(warm.regime[k])
            for command in warm.commands[k].numpy():
                info = sim.step(command)
                if info.unstable or info.terminated:
                    self._stop(env, info)
                    break
            self.signals[env] = sim.read()
        self._refresh(env_ids, warm)

    def _refresh(self, env_ids: torch.Tensor, warm: WarmStart | None) -> None:
        ids = env_ids.tolist()
        self.z[env_ids] = torch.from_numpy(self.signals[ids][:, self.state_columns])
        for name, (plugin, _) in self.plugins.items():
            values = self.derived[name]
            if warm is not None:
                values[env_ids] = warm.derived[name].to(values.dtype)
            for j, column in enumerate(self.truth[name]):
                if column is not None:
                    origin = np.array([self.origin[i][column] for i in ids])
                    values[env_ids, j] = torch.from_numpy(self.signals[ids, column] - origin)
            if warm is not None:
                plugin.reset(values.clone())

    def step(self, action: torch.Tensor) -> None:
        act = action.detach().cpu().double().numpy()
        for env, sim in enumerate(self.sims):
            if sim is None or bool(self.failed[env]) or bool(self.ended[env]):
                continue
            command = self.command_default.copy()
            command[self.action_to_command] = act[env]
            info = sim.step(command)
            if info.unstable:
                self._stop(env, info)
                continue
            self.signals[env] = sim.read()
            if info.terminated:
                self._stop(env, info)
        all_ids = torch.arange(self.num_envs)
        self.z.copy_(torch.from_numpy(self.signals[:, self.state_columns]))
        channels = torch.cat([self.z, action.detach().cpu().double()], dim=-1)
        dtypes = {name: buffer.dtype for name, buffer in self.derived.items()}
        for name, value in step_derived(self.plugins, channels, dtypes).items():
            self.derived[name].copy_(value)
        self._refresh(all_ids, None)

    def _stop(self, env: int, info: StepInfo) -> None:
        """The simulator of `env` diverged (failed) or ended its episode; it is not stepped again."""
        if info.unstable:
            self.failed[env] = True
        else:
            self.ended[env] = True
        self.reason[env] = info.reason or ("unstable" if info.unstable else "terminated")

    def release(self, env_ids: torch.Tensor) -> None:
        """Close the simulators of finished envs; their last state stays readable."""
        for env in env_ids.tolist():
            sim = self.sims[env]
            if sim is not None:
                sim.close()
                self.sims[env] = None

    def signal(self, name: str) -> torch.Tensor:
        """The latest value of backend signal `name` in every env. Shape: (num_envs,), float64.

        Raises:
            UsageError: the backend has no such signal.
        """
        if name not in self.catalog.names:
            raise UsageError(f"the backend has no signal '{name}' (see `abstractor plugins show`)")
        return torch.from_numpy(self.signals[:, self.catalog.index(name)].copy())

    def close(self) -> None:
        for sim in self.sims:
            if sim is not None:
                sim.close()
