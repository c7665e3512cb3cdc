"""Constant-command probes: the trained NRD against the simulator, command by command.

    .venv/bin/python scripts/probe_commands.py specs/tracked_vehicle.yaml \\
        --probe steering=1,throttle=0.6 --probe steering=1,throttle=0.6,braking=1 [--seconds 20]

From rest (the backend's scene after `context` steps at the default command: every command 0, clipped
to its bounds), each probe holds its action channels (unlisted ones at the default) for `--seconds`
in the simulator; the NRD is seeded with the same recorded rest steps and driven by the same actions.
Printed per probe: the mean of every state channel over the last quarter, simulator vs NRD, and the
final outputs of the spec's trajectory output (e.g. the pose) integrated from each.

A policy trained in an NRD finds the commands the NRD gets wrong: a probe of the commands a failing
policy uses (both pedals, a steered standstill) shows whether the NRD invents motion there. That is how
the tracked vehicle's missing both-pedals data was found (`tracked_maneuvers` family `pedal_mix`).
"""

from __future__ import annotations

import argparse
import sys
from functools import partial

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from abstractor.dynamics.checkpoint import load_model
from abstractor.dynamics.evaluate import integrate, open_loop, trajectory_plugin
from abstractor.dynamics.train import prepare, selected_checkpoint, train_dir
from abstractor.env.backend_provider import default_commands
from abstractor.env.build import build_backend
from abstractor.errors import AbstractorError, UsageError
from abstractor.registry import validate_params
from abstractor.spec import AbstractionSpec, load_spec


def parse_probe(text: str, actions: list[str]) -> dict[str, float]:
    """`name=value,name=value` over the spec's action channels."""
    probe: dict[str, float] = {}
    for part in filter(None, text.split(",")):
        name, sep, value = part.partition("=")
        if not sep or name.strip() not in actions:
            raise UsageError(f"probe '{text}': expected name=value with a name among the actions {actions}")
        probe[name.strip()] = float(value)
    return probe


def simulate(
    spec: AbstractionSpec, regime: str, probe: dict[str, float], rest: int, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """States and actions of `rest` steps at the default command, then `steps` under the probe."""
    backend = build_backend(spec)
    catalog = backend.catalog()
    commands = catalog.of_kind("command")
    default = default_commands(commands)
    state_columns = [catalog.index(c.signal) for c in spec.state]
    action_columns = [commands.names.index(a.signal) for a in spec.action]
    held = default.copy()
    for channel in spec.action:
        if channel.name in probe:
            held[commands.names.index(channel.signal)] = probe[channel.name]
    sim = backend.make(
        validate_params(backend.regime_params, spec.regimes[regime].backend), 0, spec.sample_dt
    )
    sim.reset()
    z, a = [], []
    for t in range(rest + steps):
        command = default if t < rest - 1 else held
        z.append(sim.read()[state_columns])
        a.append(command[action_columns])
        info = sim.step(command)
        if info.unstable:
            raise UsageError(f"the simulator went unstable under probe {probe}: {info.reason}")
    sim.close()
    return np.array(z), np.array(a)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec")
    parser.add_argument("-p", "--profile", default=None)
    parser.add_argument("--runs-dir", default="runs")
    parser.add_argument("-o", "--override", action="append", default=[])
    parser.add_argument("--regime", default=None, help="Regime to probe; default: the first training regime.")
    parser.add_argument(
        "--probe", action="append", required=True, help="name=value,... over the action channels."
    )
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    console = Console()
    spec = load_spec(args.spec, args.profile, args.override)
    nrd = train_dir(spec, args.runs_dir)
    if not (nrd / "selection.json").is_file():
        raise SystemExit(
            f"no trained NRD for this spec under {args.runs_dir}: run `abstractor train {args.spec}` first"
        )
    prep = prepare(spec, args.runs_dir, nrd)
    model, meta = load_model(selected_checkpoint(nrd), prep.meta)
    regime = args.regime or next(name for name, r in spec.regimes.items() if not r.held_out)
    if regime not in spec.regimes:
        raise SystemExit(f"unknown regime '{regime}'; the spec has {list(spec.regimes)}")
    actions = [a.name for a in spec.action]
    states = [c.name for c in spec.state]
    rest, steps = model.context_length, max(2, round(args.seconds / spec.sample_dt))
    bounds = prep.projection.state_bounds("cpu")
    name, plugin, inputs, _ = trajectory_plugin(spec)
    channels = states + actions
    for text in args.probe:
        probe = parse_probe(text, actions)
        z, a = simulate(spec, regime, probe, rest, steps + 1)
        zt = torch.tensor(z, dtype=torch.float32)[None]
        at = torch.tensor(a, dtype=torch.float32)[None]
        with torch.inference_mode():
            pred = open_loop(model, meta.normalization, zt, at, prep.projection.context_codes[regime], rest,
                             steps, bounds=bounds, integrate=partial(prep.projection.integrate, dt=spec.sample_dt))  # fmt: skip
        zt, at = zt[:, : rest + steps], at[:, : rest + steps]
        table = Table(title=f"{regime}: {text} for {args.seconds:g} s (mean over the last quarter)")
        table.add_column("channel")
        table.add_column("simulator", justify="right")
        table.add_column("NRD", justify="right")
        tail = slice(rest + 3 * steps // 4, rest + steps)
        for j, channel in enumerate(states):
            table.add_row(channel, f"{z[tail, j].mean():.4f}", f"{pred[0, tail, j].mean().item():.4f}")
        picks = [channels.index(k) for k in inputs]
        for label, states_of in (("simulator", zt), ("NRD", pred)):
            both = torch.cat([states_of, at], dim=-1)[:, :, picks]
            final = integrate(plugin, both.double(), rest)[0, -1]
            outputs = ", ".join(f"{o} {v:.3f}" for o, v in zip(plugin.outputs(), final.tolist(), strict=True))
            table.caption = (
                table.caption + "\n" if table.caption else ""
            ) + f"{name} at the end, {label}: {outputs}"
        console.print(table)


if __name__ == "__main__":
    try:
        main()
    except AbstractorError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
