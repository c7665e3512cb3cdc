"""Constant-command probes: where the trained NRD and the simulator part ways, found by a grid.

A policy trained inside an NRD finds the commands the NRD gets wrong, usually commands its data never
held. The probe battery looks for them before a policy does: every action channel held alone at a few
levels, and every pair of channels pressed together, the other channels at their default command.
Each probe runs from two starts, in the simulator and in the NRD side by side:

- rest: the backend's scene after H − 1 steps at the default command (H = the model's context);
- moving: the recorded dataset state where the system moves fastest (the largest displacement over
  the H-sample history, among the states within the probe's length of an episode's start), reached in
  the simulator by replaying the episode's commands from its reset (the collection's warm-up, then the
  recorded ones) and given to the NRD as its recorded history.

Probes are ranked by the final position error of the spec's trajectory output (`selection.trajectory`,
integrated from each side's states as `abstractor.dynamics.evaluate` does), then by the RMS state
error in units of the dataset's state std; the NRD ensemble's disagreement is reported beside each.

Writes ``<runs>/<name>/probe-<NRD key>/``: ``probe.json`` (every probe's metrics, ranked),
``probe.png`` (the ranking and the worst paths) and ``coverage.png`` (the dataset's action pairs).
"""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor.contracts.backend import Backend
from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.checkpoint import load_model
from abstractor.dynamics.evaluate import integrate, trajectory_plugin
from abstractor.dynamics.projection import Projection
from abstractor.dynamics.train import Prepared, prepare, selected_checkpoint, train, train_dir, train_key
from abstractor.env.backend_provider import BackendProvider, default_commands
from abstractor.env.build import build_backend
from abstractor.env.nrd_provider import NRDProvider
from abstractor.env.provider import WarmStart
from abstractor.env.starts import Start, Track, moving_start, rest_start
from abstractor.errors import UsageError
from abstractor.runs import run_dir
from abstractor.spec import AbstractionSpec

MAX_SECONDS = 5.0
"""The default hold: the spec's first selection horizon, at most this long."""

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
class ProbeResult:
    """A finished battery.

    Attributes:
        outcomes: Every probe, worst first (`rank`).
        starts: Per regime, each start's source and, for the moving start, how far the simulator's
            replayed state is from the recorded one (max over channels, in state stds).
        positions: Names of the position columns (e.g. "pose.x", "pose.y").
        actions: Each action channel's default and probed levels.
        seconds: How long each probe holds its command.
    """

    spec: str
    nrd: str
    checkpoint: str
    seconds: float
    levels: int
    positions: list[str]
    actions: dict[str, dict[str, Any]]
    starts: dict[str, dict[str, Any]]
    outcomes: list[Outcome]
    coverage: dict[str, np.ndarray]

    def to_json(self) -> dict[str, Any]:
        return {
            "spec": self.spec,
            "nrd": self.nrd,
            "checkpoint": self.checkpoint,
            "seconds": self.seconds,
            "levels": self.levels,
            "positions": self.positions,
            "actions": self.actions,
            "starts": self.starts,
            "probes": [{"rank": k + 1, **o.to_json()} for k, o in enumerate(self.outcomes)],
        }


def probe_dir(spec: AbstractionSpec, runs_dir: str | Path, nrd: Path | None = None) -> Path:
    """``<runs>/<name>/probe-<NRD key>/``, or ``<nrd>/probe/`` for another training directory."""
    if nrd is not None:
        return Path(nrd) / "probe"
    return run_dir(spec, runs_dir) / f"probe-{train_key(spec)}"


def action_levels(low: float, high: float, default: float, levels: int) -> list[float]:
    """k/levels of the way from `default` to each end of [low, high] with room, k = 1..levels."""
    out: list[float] = []
    for end in (low, high):
        if abs(end - default) > 1e-9:
            out += [round(default + (end - default) * k / levels, 6) for k in range(1, levels + 1)]
    return sorted(out)


def battery(grid: dict[str, list[float]]) -> list[dict[str, float]]:
    """Every channel alone at each of its levels, then every pair of channels at every two levels."""
    singles = [{name: v} for name, values in grid.items() for v in values]
    pairs = [
        {first: u, second: v}
        for first, second in itertools.combinations(grid, 2)
        for u, v in itertools.product(grid[first], grid[second])
    ]
    return singles + pairs


def action_grid(projection: Projection, default: np.ndarray, levels: int) -> dict[str, dict[str, Any]]:
    """Each action channel's range, default (clipped into the range) and probed levels.

    Raises:
        UsageError: a channel has no finite range.
    """
    grid: dict[str, dict[str, Any]] = {}
    for j, name in enumerate(projection.action_names):
        low, high = projection.action_low[j], projection.action_high[j]
        if not (math.isfinite(low) and math.isfinite(high)):
            raise UsageError(
                f"action channel '{name}' has no finite range to probe; give it a range in the spec"
            )
        base = float(np.clip(default[j], low, high))
        grid[name] = {"default": base, "range": [low, high], "levels": action_levels(low, high, base, levels)}
    return grid


def run_probes(spec: AbstractionSpec, runs_dir: str | Path = "runs", seconds: float | None = None, levels: int = 2,
               regimes: Sequence[str] | None = None, progress: Progress | None = None,
               nrd: Path | None = None) -> ProbeResult:  # fmt: skip
    """Hold every probe of the battery from rest and from a moving state, in the simulator and the NRD.

    Args:
        spec: The resolved spec; its NRD is trained first if it is missing.
        runs_dir: Root of the run directories.
        seconds: How long each probe holds its command; default: the first selection horizon, at most 5 s.
        levels: Levels per side of each channel's default (`action_levels`).
        regimes: Regimes to probe; default: every training regime (not held out).
        progress: Told of each regime's progress.
        nrd: Another training directory of this spec's NRD to probe (e.g. a refinement round's
            ``nrd/``), its selected checkpoint; default: the spec's own (trained if missing).

    Raises:
        UsageError: no model section, an unknown regime, a channel without a finite range, a start
            the simulator cannot reach, or an `nrd` that is not a finished NRD of this spec's state.
    """
    if spec.model is None:
        raise UsageError(f"spec '{spec.name}' has no model section, so there is no NRD to probe")
    if levels < 1:
        raise UsageError(f"--levels must be at least 1, got {levels}")
    chosen = list(regimes or spec.training_regimes)
    unknown = [r for r in chosen if r not in spec.regimes]
    if unknown:
        raise UsageError(f"unknown regime '{unknown[0]}'; the spec has the regimes {', '.join(spec.regimes)}")
    hold = min(MAX_SECONDS, spec.selection.horizons_s[0]) if seconds is None else seconds
    if hold < spec.sample_dt:
        raise UsageError(f"--seconds must be at least one sample ({spec.sample_dt:g} s), got {hold:g}")
    own = train_dir(spec, runs_dir)
    if not (own / "selection.json").is_file():
        train(spec, runs_dir)
    prep = prepare(spec, runs_dir, own)
    if nrd is None:
        checkpoint = selected_checkpoint(own)
        model, _ = load_model(checkpoint, prep.meta)
    else:
        if not (Path(nrd) / "selection.json").is_file():
            raise UsageError(f"{nrd} is not a finished NRD training directory (it has no selection.json)")
        checkpoint = selected_checkpoint(Path(nrd))
        model, meta = load_model(checkpoint)
        if (
            meta.projection.state_names != prep.projection.state_names
            or meta.normalization != prep.normalization
        ):
            raise UsageError(
                f"the NRD in {nrd} was not trained on spec '{spec.name}''s state and normalization"
            )
    backend = build_backend(spec)
    commands = backend.catalog().of_kind("command")
    default = default_commands(commands)[[commands.names.index(s) for s in prep.projection.action_signals]]
    actions = action_grid(prep.projection, default, levels)
    held = battery({name: a["levels"] for name, a in actions.items()})
    base = np.array([a["default"] for a in actions.values()])
    track, position_names = _track(spec, prep.projection)
    history, steps = max(2, model.context_length), max(1, round(hold / spec.sample_dt))
    outcomes: list[Outcome] = []
    starts: dict[str, dict[str, Any]] = {}
    for regime in chosen:
        moving = moving_start(spec, backend, prep, regime, history, steps, track)
        rest = rest_start(spec, backend, prep, regime, history, moving.seed)
        runs = [(start, command) for start in (rest, moving) for command in held]
        rollouts = simulate(spec, backend, prep, model, regime, runs, base, steps, progress)
        starts[regime] = {
            "rest": {"source": rest.source},
            "moving": {"source": moving.source, "replay_error_std": rollouts.replay_error},
        }
        outcomes += measure(spec, prep, regime, runs, rollouts, track)
    outcomes.sort(key=_divergence, reverse=True)
    return ProbeResult(spec.name, train_key(spec), str(checkpoint), hold, levels, position_names, actions, starts,
                       outcomes, _coverage(prep))  # fmt: skip


def _track(spec: AbstractionSpec, projection: Projection) -> tuple[Track | None, list[str]]:
    """The trajectory output's plugin, input columns and position columns, and the position names.

    Without a planar trajectory, the state in units of its std is the "position" (None).
    """
    try:
        name, plugin, inputs, positions = trajectory_plugin(spec)
    except UsageError:
        return None, [f"{c}/std" for c in projection.state_names]
    channels = [*projection.state_names, *projection.action_names]
    track = (plugin, [channels.index(k) for k in inputs], positions)
    return track, [f"{name}.{plugin.outputs()[k]}" for k in positions]


def _divergence(outcome: Outcome) -> tuple[float, float]:
    """Position error, then state error; non-finite ones rank worst."""
    error, state = (v if math.isfinite(v) else math.inf for v in (outcome.position_error, outcome.state_rmse))
    return error, state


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


def _coverage(prep: Prepared) -> dict[str, np.ndarray]:
    """The recorded actions of the training episodes per action channel. Shape: (samples,) each."""
    rows = [prep.cache.get(i)[1] for ids in prep.train_ids.values() for i in ids]
    return action_coverage(rows, prep.projection.action_names)


def action_coverage(rows: Sequence[np.ndarray], names: Sequence[str]) -> dict[str, np.ndarray]:
    """Recorded actions per channel, the episodes one after another.

    Args:
        rows: Per episode, its actions. Shape: (T, len(names)) each.
        names: The channel of each column.

    Returns:
        Channel name -> every recorded value. Shape: (samples,) each.
    """
    a = np.concatenate(rows) if rows else np.zeros((0, len(names)))
    return {name: a[:, j] for j, name in enumerate(names)}


def write_outputs(result: ProbeResult, out: Path, json_path: Path | None = None,
                  plot_path: Path | None = None) -> dict[str, Path]:  # fmt: skip
    """probe.json, probe.png and coverage.png, each written to a temporary name, then renamed.

    Args:
        out: The default directory (`probe_dir`).
        json_path: Where probe.json goes instead.
        plot_path: Where probe.png goes instead; coverage.png goes beside it.
    """
    from abstractor.report.probe import coverage_figure, probe_figure

    plot = plot_path or out / "probe.png"
    paths = {
        "json": json_path or out / "probe.json",
        "plot": plot,
        "coverage": plot.with_name("coverage.png"),
    }
    for path in paths.values():
        path.parent.mkdir(parents=True, exist_ok=True)
    _atomic(
        paths["json"], lambda tmp: tmp.write_text(json.dumps(result.to_json(), indent=1, allow_nan=False))
    )
    _atomic(paths["plot"], lambda tmp: probe_figure(result, tmp))
    _atomic(paths["coverage"], lambda tmp: coverage_figure(result, tmp))
    return paths


def _atomic(path: Path, write: Callable[[Path], object]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else value
