"""The probes of one regime run side by side, in the simulator and the NRD, and what each one measured:
the held commands stepped in a `BackendProvider` and an `NRDProvider` from the same warm starts, then
each probe's position error, distance, state error and ensemble disagreement (`Outcome`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from abstractor.contracts.backend import Backend
from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.evaluate import integrate
from abstractor.dynamics.train import Prepared
from abstractor.env.backend_provider import BackendProvider
from abstractor.env.nrd_provider import NRDProvider
from abstractor.env.provider import WarmStart
from abstractor.env.starts import Start, Track
from abstractor.spec import AbstractionSpec

Progress = Callable[[str, int, int], None]
"""(what, done, total): called as the probes of each regime advance."""


@dataclass
class Outcome:
    """One probe, simulated and predicted.

    Attributes:
        regime: Regime name.
        start: "rest" or "moving".
        command: The held action channels (the others at their default).
        position_error: Distance between the NRD's and the simulator's final positions.
        distance: The simulator's path length.
        err_per_distance: position_error / distance, None when the simulator moved less than
            `selection.min_distance_m`.
        state_rmse: RMS over steps and channels of the state error, in units of the dataset's state std.
        disagreement: Mean over steps of the NRD ensemble's disagreement; None without an ensemble.
        steps: Steps simulated (fewer than asked when the simulator ended or failed).
        sim_status: "ok", or why the simulator ended or failed.
        nrd_diverged: The NRD's state left its bounds or went non-finite.
        path_sim: The simulator's positions from the start. Shape: (steps + 1, dims).
        path_nrd: The NRD's positions. Shape: like path_sim.
    """

    regime: str
    start: str
    command: dict[str, float]
    position_error: float
    distance: float
    err_per_distance: float | None
    state_rmse: float
    disagreement: float | None
    steps: int
    sim_status: str
    nrd_diverged: bool
    path_sim: np.ndarray
    path_nrd: np.ndarray

    @property
    def label(self) -> str:
        """`name=value, …` of the held channels."""
        return ", ".join(f"{name}={value:g}" for name, value in self.command.items())

    def to_json(self, points: int = 26) -> dict[str, Any]:
        """Its metrics, and its paths at no more than `points` samples."""
        every = max(1, math.ceil((len(self.path_sim) - 1) / (points - 1)))
        keep = sorted({*range(0, len(self.path_sim), every), len(self.path_sim) - 1})
        return {
            "regime": self.regime,
            "start": self.start,
            "command": self.command,
            "label": self.label,
            "position_error": _finite(self.position_error),
            "distance": _finite(self.distance),
            "err_per_distance": _finite(self.err_per_distance),
            "state_rmse": _finite(self.state_rmse),
            "disagreement": _finite(self.disagreement),
            "steps": self.steps,
            "sim_status": self.sim_status,
            "nrd_diverged": self.nrd_diverged,
            "path_sim": np.nan_to_num(self.path_sim[keep]).round(4).tolist(),
            "path_nrd": np.nan_to_num(self.path_nrd[keep]).round(4).tolist(),
        }


@dataclass
class Rollouts:
    """The probes of one regime, simulated and predicted side by side.

    Attributes:
        z_sim: Simulated states from the start. Shape: (n, steps + 1, n_state).
        z_nrd: Predicted states. Shape: like z_sim.
        held: The held actions. Shape: (n, n_action).
        disagreement: Mean over steps of the ensemble's disagreement, None without one. Shape: (n,).
        status: "ok", or why the simulator ended or failed each env.
        diverged: The NRD's state left its bounds or went non-finite. Shape: (n,).
        valid: Steps whose simulated state was read. Shape: (n,).
        replay_error: How far the simulator's replayed moving start is from the recorded state (max over
            envs and channels, in state stds).
    """

    z_sim: np.ndarray
    z_nrd: np.ndarray
    held: np.ndarray
    disagreement: np.ndarray | None
    status: list[str]
    diverged: np.ndarray
    valid: np.ndarray
    replay_error: float


def _warm(runs: Sequence[tuple[Start, dict[str, float]]], regime: int) -> WarmStart:
    n = len(runs)
    return WarmStart(
        z=torch.from_numpy(np.stack([s.z for s, _ in runs])),
        a=torch.from_numpy(np.stack([s.a for s, _ in runs])),
        regime=torch.full((n,), regime, dtype=torch.long),
        derived={},
        seed=torch.tensor([s.seed for s, _ in runs]),
        commands=[torch.from_numpy(s.commands) for s, _ in runs],
    )


def simulate(spec: AbstractionSpec, backend: Backend, prep: Prepared, model: DynamicsModel, regime: str,
             runs: Sequence[tuple[Start, dict[str, float]]], default: np.ndarray, steps: int,
             progress: Progress | None = None) -> Rollouts:  # fmt: skip
    """Every run as an env of one `BackendProvider` and one `NRDProvider`, stepped side by side.

    Args:
        runs: (start, held command) per env; channels a command does not name stay at `default`.
        default: The default action of every channel. Shape: (n_action,).
        steps: Model steps each command is held.
    """
    projection, regimes, n = prep.projection, tuple(spec.regimes), len(runs)
    held = np.repeat(default[None], n, axis=0)
    for k, (_, command) in enumerate(runs):
        for name, value in command.items():
            held[k, projection.action_names.index(name)] = value
    context = spec.learner.nrd_context if spec.learner is not None else None
    sim = BackendProvider(spec, backend, projection, {}, regimes, n)
    nrd = NRDProvider(model, projection, prep.normalization, {}, regimes, n, spec.sample_dt, context=context)
    std = torch.from_numpy(prep.normalization.arrays()["state_std"]).double()
    say = progress or (lambda what, done, total: None)
    try:
        replay = 0.0
        for k in range(n):  # one env at a time: resets replay whole histories
            say(f"{regime}: warm starts", k, n)
            warm = _warm(runs[k : k + 1], regimes.index(regime))
            sim.reset(torch.tensor([k]), warm)
            if runs[k][0].name == "moving":
                replay = max(replay, float(((sim.z[k] - warm.z[0, -1]).abs() / std).max()))
        nrd.reset(torch.arange(n), _warm(runs, regimes.index(regime)))
        z_sim = np.zeros((n, steps + 1, projection.n_state))
        z_nrd = np.zeros_like(z_sim)
        z_sim[:, 0], z_nrd[:, 0] = sim.z.numpy(), nrd.z.double().cpu().numpy()
        action = torch.from_numpy(held)
        spread, measured = np.zeros(n), False
        valid, stopped = np.full(n, steps), np.zeros(n, dtype=bool)
        for t in range(steps):
            sim.step(action)
            nrd.step(action.float().to(nrd.device))
            z_sim[:, t + 1], z_nrd[:, t + 1] = sim.z.numpy(), nrd.z.double().cpu().numpy()
            d = getattr(nrd, "disagreement", None)
            if d is not None:
                spread += d.double().cpu().numpy()
                measured = True
            now = (sim.failed | sim.ended).numpy() & ~stopped
            valid[now] = t + 1 - sim.failed.numpy()[now]  # a failed step's state is not read
            stopped |= now
            say(f"{regime}: {n} probes", t + 1, steps)
        status = [sim.reason[k] or "ok" for k in range(n)]
        diverged = (nrd.diverged | nrd.failed).cpu().numpy()
    finally:
        sim.close()
    disagreement = spread / steps if measured and spread.any() else None
    return Rollouts(z_sim, z_nrd, held, disagreement, status, diverged, valid, replay)


def measure(spec: AbstractionSpec, prep: Prepared, regime: str, runs: Sequence[tuple[Start, dict[str, float]]],
            rollouts: Rollouts, track: Track | None) -> list[Outcome]:  # fmt: skip
    """Position error, distance, err/dist, state RMSE and disagreement of every run."""
    r = rollouts
    std = prep.normalization.arrays()["state_std"].astype(np.float64)
    p_sim, p_nrd = _positions(r.z_sim, r.held, track, std), _positions(r.z_nrd, r.held, track, std)
    out = []
    for k, (start, command) in enumerate(runs):
        v = int(r.valid[k])
        error = float(np.linalg.norm(p_nrd[k, v] - p_sim[k, v]))
        distance = float(np.linalg.norm(np.diff(p_sim[k, : v + 1], axis=0), axis=-1).sum())
        diff = (r.z_nrd[k, 1 : v + 1] - r.z_sim[k, 1 : v + 1]) / std
        out.append(Outcome(
            regime, start.name, command, error, distance,
            error / distance if distance >= spec.selection.min_distance_m else None,
            float(np.sqrt(np.mean(diff**2))) if v else 0.0,
            None if r.disagreement is None else float(r.disagreement[k]), v, r.status[k], bool(r.diverged[k]),
            p_sim[k, : v + 1], p_nrd[k, : v + 1],
        ))  # fmt: skip
    return out


def _positions(z: np.ndarray, held: np.ndarray, track: Track | None,
               std: np.ndarray) -> np.ndarray:  # fmt: skip
    """Positions along each run, the trajectory output stepped from zeros at the start.

    An integrating output (a planar pose) starts near 0; a kinematic one (forward kinematics) is absolute.
    Shapes: z (n, T + 1, n_state), held (n, n_action) -> (n, T + 1, dims).
    """
    if track is None:
        return (z - z[:, :1]) / std
    plugin, columns, positions = track
    channels = np.concatenate([z, np.repeat(held[:, None], z.shape[1], axis=1)], axis=-1)
    return integrate(plugin, torch.from_numpy(channels[..., columns]), 0)[..., positions].numpy()


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else value
