"""Backend contract: a high-fidelity simulator with a named signal catalog.

A backend is registered with ``@backends.register(name, params=Params)``. Constructing it must be
cheap (no simulator built, no heavy import): the spec loader builds one to read the signal catalog
and to validate each regime's backend parameters against ``regime_params``.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np
from pydantic import BaseModel

from abstractor.errors import UsageError, did_you_mean
from abstractor.registry import NoParams

SignalKind = Literal["measured", "command"]


@dataclass(frozen=True)
class Signal:
    """One named quantity a backend reports.

    Attributes:
        name: Dotted name, e.g. "chassis.vel_body.x".
        unit: SI unit, e.g. "m/s"; "1" when dimensionless.
        description: What it is, including the frame it is expressed in.
        kind: "command" for driver/actuator inputs that `Simulation.step` takes, else "measured".
        circular: True for angles that wrap (they are unwrapped per episode before differencing).
        bounds: Allowed range of a command signal.
    """

    name: str
    unit: str
    description: str
    kind: SignalKind = "measured"
    circular: bool = False
    bounds: tuple[float, float] | None = None


@dataclass(frozen=True)
class SignalCatalog:
    """An ordered set of signals; datasets store the whole catalog in this order."""

    signals: tuple[Signal, ...]
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        index: dict[str, int] = {}
        for i, signal in enumerate(self.signals):
            if signal.name in index:
                raise ValueError(f"signal '{signal.name}' appears twice in the catalog")
            index[signal.name] = i
        object.__setattr__(self, "_index", index)

    def __len__(self) -> int:
        return len(self.signals)

    def __iter__(self) -> Iterator[Signal]:
        return iter(self.signals)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    @property
    def names(self) -> tuple[str, ...]:
        """Signal names in catalog order."""
        return tuple(signal.name for signal in self.signals)

    def of_kind(self, kind: SignalKind) -> SignalCatalog:
        """The sub-catalog of one kind, in catalog order."""
        return SignalCatalog(tuple(signal for signal in self.signals if signal.kind == kind))

    def __getitem__(self, name: str) -> Signal:
        return self.signals[self.index(name)]

    def index(self, name: str) -> int:
        """Position of `name`.

        Raises:
            UsageError: unknown signal, with the closest known name.
        """
        try:
            return self._index[name]
        except KeyError:
            raise UsageError(f"unknown signal '{name}'{did_you_mean(name, self._index)}") from None

    def indices(self, names: Sequence[str]) -> np.ndarray:
        """Positions of `names` as an int64 array (the projection P as a column selection)."""
        return np.array([self.index(name) for name in names], dtype=np.int64)


@dataclass(frozen=True)
class StepInfo:
    """What happened in one `Simulation.step`.

    Attributes:
        terminated: The episode cannot go on (contact, joint limit, left the terrain).
        unstable: The simulation diverged (NaN, solver blow-up, rollover); its data must be discarded.
        reason: A short human-readable reason when either flag is set.
    """

    terminated: bool = False
    unstable: bool = False
    reason: str = ""


class Simulation(abc.ABC):
    """One simulator instance of one regime, advanced by `sample_dt` per step.

    The framework makes one per episode, recording or warm start (`Backend.make`) and resets it once;
    the state after `make(regime, seed, sample_dt)` and `reset()` must depend on the regime and the
    seed alone, since warm starts replay recorded commands after a reset to reach a recorded state.

    Attributes:
        sample_dt: Seconds advanced by one `step` (the `sample_dt` given to `Backend.make`).
    """

    sample_dt: float

    @abc.abstractmethod
    def reset(self) -> None:
        """Put the system in its initial state: the same every time for `Backend.make`'s seed."""

    @abc.abstractmethod
    def step(self, command: np.ndarray) -> StepInfo:
        """Hold `command` for one sample period.

        Args:
            command: Command signals in catalog order. Shape: (n_commands,).
        """

    @abc.abstractmethod
    def read(self) -> np.ndarray:
        """Every signal of the catalog, commands included. Shape: (n_signals,), float64."""

    def render(self, width: int = 640, height: int = 480) -> np.ndarray:
        """An RGB frame. Shape: (height, width, 3), uint8.

        `abstractor render` asks for 960 x 640 frames, the transfer stage for 640 x 400; a MuJoCo
        model needs an offscreen buffer at least that large (`<visual><global offwidth offheight>`).
        """
        raise UsageError(f"{type(self).__name__} cannot render")

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release native resources."""


class Backend(abc.ABC):
    """A family of simulators sharing one signal catalog.

    Args:
        params: The validated instance of the params model this backend registered.
    """

    regime_params: ClassVar[type[BaseModel]] = NoParams
    """Validates a regime's `backend:` settings (terrain, mode, ...)."""

    version: ClassVar[str] = "0"
    """Bumped whenever the physics changes; stored in datasets."""

    def __init__(self, params: BaseModel) -> None:
        self.params = params

    @abc.abstractmethod
    def catalog(self) -> SignalCatalog:
        """Every signal this backend reports, commands included."""

    def fingerprint(self, regime: BaseModel) -> str:
        """What this backend builds for one regime: text that changes whenever the built simulator would.

        The collection key includes it for every regime, beside `version`, so a cached dataset is not
        reused once the generated model, a numeric parameter or the simulator library changed. It must
        be cheap (build no simulator), e.g. `abstractor.contracts.mujoco_sim.mujoco_fingerprint` of the
        generated MJCF; the default, "", adds nothing to the key.

        Args:
            regime: An instance of `regime_params`.
        """
        return ""

    @abc.abstractmethod
    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> Simulation:
        """Build a simulator for one regime.

        Args:
            regime: An instance of `regime_params`.
            seed: Seeds everything random in the scene (terrain patch, initial state).
            sample_dt: Seconds advanced by one `Simulation.step`.
        """
