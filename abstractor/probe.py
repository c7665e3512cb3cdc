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

This module builds the battery, ranks and writes it; `abstractor.probe_rollouts` runs each regime's
probes side by side and measures them.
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

from abstractor.dynamics.checkpoint import load_model
from abstractor.dynamics.evaluate import trajectory_plugin
from abstractor.dynamics.projection import Projection
from abstractor.dynamics.train import Prepared, selected_checkpoint, train_key
from abstractor.env.backend_provider import default_commands
from abstractor.env.build import build_backend
from abstractor.env.starts import Track, moving_start, rest_start
from abstractor.errors import UsageError
from abstractor.probe_rollouts import Outcome, Progress, measure, simulate
from abstractor.runs import run_dir
from abstractor.spec import AbstractionSpec
from abstractor.stages import ensure_nrd, ensure_prepared

MAX_SECONDS = 5.0
"""The default hold: the spec's first selection horizon, at most this long."""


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
    own = ensure_nrd(spec, runs_dir)
    prep = ensure_prepared(spec, runs_dir, own)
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
