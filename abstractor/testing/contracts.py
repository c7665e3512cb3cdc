"""The contract suites. Subclass one, set `plugin_name` (and `params`), and pytest runs its checks."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.backend import Backend, Signal, SignalCatalog, Simulation, StepInfo
from abstractor.contracts.derived import Derived
from abstractor.contracts.excitation import Excitation, Maneuver
from abstractor.contracts.model import DynamicsModel
from abstractor.registry import validate_params


class PluginContract:
    """Checks every plugin kind shares: registration, a params model, a docstring."""

    kind: ClassVar[str] = ""
    """The plugin kind; each suite sets its own."""
    plugin_name: ClassVar[str] = ""
    """The registered name of the plugin under test (set it)."""
    params: ClassVar[dict[str, Any]] = {}
    """The spec's `params:` the plugin is constructed with (validated by its params model)."""

    @property
    def info(self) -> reg.PluginInfo:
        """The plugin's registry entry."""
        return reg.registry(self.kind).get(self.plugin_name)

    def validated_params(self) -> BaseModel:
        """`params` validated by the plugin's params model."""
        return validate_params(self.info.params, self.params)

    def test_registered(self) -> None:
        """The plugin is registered under `plugin_name` as a plugin of this suite's kind."""
        assert self.plugin_name, "set plugin_name on the contract subclass"
        assert self.info.kind == self.kind

    def test_params_model_is_strict(self) -> None:
        """The params model forbids unknown keys (`extra="forbid"`) and accepts `params`."""
        assert self.info.params.model_config.get("extra") == "forbid", (
            "params models must forbid unknown keys"
        )
        self.validated_params()

    def test_has_summary(self) -> None:
        """The plugin class has a docstring (its first line is the summary in listings)."""
        assert self.info.summary, "the plugin class needs a docstring; its first line is shown in listings"


class BackendContract(PluginContract):
    """A backend: catalog, construction of a simulator per regime, determinism."""

    kind = "backend"
    regime: ClassVar[dict[str, Any]] = {}
    """The regime params (a spec's `regimes.*.backend`) the simulator is built with."""
    sample_dt: ClassVar[float] = 0.01
    """Seconds per `Simulation.step` given to `Backend.make`."""
    steps: ClassVar[int] = 20
    """Steps of each rollout under bounded random commands."""

    def backend(self) -> Backend:
        """The backend, constructed with the validated `params`."""
        backend = self.info.obj(self.validated_params())
        assert isinstance(backend, Backend)
        return backend

    def simulation(self, seed: int = 0) -> Simulation:
        """A simulator of `regime` made with `seed` and `sample_dt`, already reset."""
        backend = self.backend()
        sim = backend.make(validate_params(backend.regime_params, self.regime), seed, self.sample_dt)
        assert isinstance(sim, Simulation)
        sim.reset()
        return sim

    def command_sequence(self, catalog: SignalCatalog) -> np.ndarray:
        """`steps` uniform random commands within the bounds ([-1, 1] where unbounded), seeded.

        Returns:
            Shape: (steps, n_commands).
        """
        commands = catalog.of_kind("command")
        rng = np.random.default_rng(7)
        low = np.array([s.bounds[0] if s.bounds else -1.0 for s in commands])
        high = np.array([s.bounds[1] if s.bounds else 1.0 for s in commands])
        return rng.uniform(low, high, size=(self.steps, len(commands)))

    def rollout(self, seed: int) -> np.ndarray:
        """`read()` after the reset and after each step of `command_sequence`. Shape: (steps + 1, n_signals)."""
        sim = self.simulation(seed)
        commands = self.command_sequence(self.backend().catalog())
        rows = [sim.read()]
        for command in commands:
            info = sim.step(command)
            assert isinstance(info, StepInfo)
            assert not info.unstable, f"unstable under bounded random commands: {info.reason}"
            rows.append(sim.read())
        sim.close()
        return np.stack(rows)

    def test_catalog(self) -> None:
        """A non-empty catalog with a command; every signal has a unit, a description, ordered bounds."""
        catalog = self.backend().catalog()
        assert len(catalog) > 0
        assert len(catalog.of_kind("command")) > 0, "a backend needs at least one command signal"
        for signal in catalog:
            assert isinstance(signal, Signal)
            assert signal.unit and signal.description, f"{signal.name} needs a unit and a description"
            if signal.bounds is not None:
                assert signal.bounds[0] < signal.bounds[1], f"{signal.name}: bounds must be ordered"

    def test_read_is_finite_float64_catalog_vector(self) -> None:
        """`read()` is a finite float64 vector of the catalog's length; no step is unstable."""
        data = self.rollout(seed=0)
        assert data.dtype == np.float64
        assert data.shape == (self.steps + 1, len(self.backend().catalog()))
        assert np.isfinite(data).all()

    def test_same_seed_same_data(self) -> None:
        """Two simulators made with the same seed and driven alike read the same values."""
        np.testing.assert_array_equal(self.rollout(seed=3), self.rollout(seed=3))

    def test_commands_are_reported(self) -> None:
        """The command just applied is what `read()` reports for the command signals."""
        catalog = self.backend().catalog()
        columns = [catalog.index(s.name) for s in catalog.of_kind("command")]
        sim = self.simulation()
        command = self.command_sequence(catalog)[0]
        sim.step(command)
        np.testing.assert_allclose(sim.read()[columns], command, atol=1e-9)
        sim.close()


class ExcitationContract(PluginContract):
    """An excitation: seeded, in bounds, finite, from its declared families."""

    kind = "excitation"
    commands: ClassVar[SignalCatalog] = SignalCatalog(
        (
            Signal("cmd.a", "1", "a symmetric command", "command", bounds=(-1.0, 1.0)),
            Signal("cmd.b", "1", "a one-sided command", "command", bounds=(0.0, 1.0)),
        )
    )
    """The `commands` argument of `Excitation.episode`: a `SignalCatalog` of command signals.

    The default is a generic two-command catalog (`cmd.a` in [-1, 1], `cmd.b` in [0, 1]); set your
    backend's `catalog().of_kind("command")` when the excitation reads its commands by name.
    """
    sample_dt: ClassVar[float] = 0.01
    """Seconds between commands, given to `Excitation.episode`."""

    def excitation(self) -> Excitation:
        """The excitation, constructed with the validated `params`."""
        excitation = self.info.obj(self.validated_params())
        assert isinstance(excitation, Excitation)
        return excitation

    def draw(self, seed: int) -> Maneuver:
        """One maneuver, drawn with `np.random.default_rng(seed)`, `commands` and `sample_dt`."""
        return self.excitation().episode(np.random.default_rng(seed), self.commands, self.sample_dt)

    def test_shape_bounds_family(self) -> None:
        """Maneuvers are finite (n_steps, n_commands) arrays within the bounds, from a declared family."""
        excitation = self.excitation()
        for seed in range(8):
            maneuver = self.draw(seed)
            assert maneuver.commands.ndim == 2 and maneuver.commands.shape[1] == len(self.commands)
            assert maneuver.commands.shape[0] > 0
            assert np.isfinite(maneuver.commands).all()
            for j, signal in enumerate(self.commands):
                if signal.bounds:
                    assert maneuver.commands[:, j].min() >= signal.bounds[0] - 1e-12
                    assert maneuver.commands[:, j].max() <= signal.bounds[1] + 1e-12
            assert maneuver.family in excitation.families()

    def test_seeded(self) -> None:
        """The same generator seed gives the same maneuver and family."""
        first, second = self.draw(11), self.draw(11)
        np.testing.assert_array_equal(first.commands, second.commands)
        assert first.family == second.family


class DerivedContract(PluginContract):
    """A derived output: declared names, batched shapes, rows independent, deterministic."""

    kind = "derived"
    dt: ClassVar[float] = 0.01
    """Seconds between states, given to the plugin's constructor."""
    batch: ClassVar[int] = 5
    """Rows of the random input batch."""
    steps: ClassVar[int] = 10
    """States stepped through."""

    def derived(self) -> Derived:
        """The plugin, constructed with the validated `params` and `dt`."""
        plugin = self.info.obj(self.validated_params(), self.dt)
        assert isinstance(plugin, Derived)
        return plugin

    def run(self, z: torch.Tensor) -> torch.Tensor:
        """Outputs of a fresh plugin reset to zeros, stepped through `z` (steps, batch, n_inputs)."""
        plugin = self.derived()
        plugin.reset(torch.zeros(z.shape[1], len(plugin.outputs()), dtype=z.dtype))
        return torch.stack([plugin.step(z_t) for z_t in z])

    def inputs(self) -> torch.Tensor:
        """Seeded standard-normal float64 inputs. Shape: (steps, batch, n_inputs)."""
        generator = torch.Generator().manual_seed(0)
        n = len(self.derived().inputs())
        return torch.randn(self.steps, self.batch, n, generator=generator, dtype=torch.float64)

    def test_names(self) -> None:
        """Non-empty, unique input and output names."""
        plugin = self.derived()
        for names in (plugin.inputs(), plugin.outputs()):
            assert names and len(set(names)) == len(names)

    def test_batched_and_row_independent(self) -> None:
        """Finite (batch, n_outputs) outputs; a row alone gives what it gives in the batch; deterministic."""
        z = self.inputs()
        out = self.run(z)
        assert out.shape == (self.steps, self.batch, len(self.derived().outputs()))
        assert torch.isfinite(out).all()
        alone = self.run(z[:, 2:3])
        torch.testing.assert_close(out[:, 2:3], alone)
        torch.testing.assert_close(out, self.run(z))


class ModelContract(PluginContract):
    """A dynamics model: shapes and causality."""

    kind = "model"
    n_state: ClassVar[int] = 4
    """State width the model is built for."""
    n_action: ClassVar[int] = 2
    """Action width the model is built for."""
    n_context: ClassVar[int] = 2
    """Context-code width the model is built for."""

    def model(self) -> DynamicsModel:
        """The model (seeded initialization), in eval mode."""
        torch.manual_seed(0)
        model = self.info.obj(self.validated_params(), self.n_state, self.n_action, self.n_context)
        assert isinstance(model, DynamicsModel)
        return model.eval()

    def test_shape(self) -> None:
        """Output of shape (batch, time, n_state) for tokens (batch, time, token_dim)."""
        model = self.model()
        time = min(8, model.context_length)
        out = model(torch.randn(3, time, model.token_dim))
        assert out.shape == (3, time, self.n_state)

    def test_causal(self) -> None:
        """Changing the last token changes no earlier output."""
        model = self.model()
        time = min(8, model.context_length)
        tokens = torch.randn(2, time, model.token_dim)
        changed = tokens.clone()
        changed[:, -1] += 5.0
        with torch.no_grad():
            torch.testing.assert_close(model(tokens)[:, :-1], model(changed)[:, :-1])


def contract_for(kind: str) -> type[PluginContract]:
    """The contract suite of plugin `kind`."""
    from abstractor.testing.control import LearnerContract, ShieldContract, TaskContract

    suites: dict[str, type[PluginContract]] = {
        "backend": BackendContract,
        "excitation": ExcitationContract,
        "derived": DerivedContract,
        "model": ModelContract,
        "task": TaskContract,
        "shield": ShieldContract,
        "learner": LearnerContract,
    }
    return suites[reg.registry(kind).kind]
