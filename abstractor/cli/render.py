"""`abstractor render SPEC`: a PNG of the backend in each regime, driven by the spec's excitation."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from abstractor import registry as reg
from abstractor.cli.common import console, handles_errors
from abstractor.cli.spec import OverrideOpt, ProfileOpt, SpecPath
from abstractor.env.rendering import render_error
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.spec import load_spec

FRAME = (960, 640)
"""Width and height of the frames `abstractor render` asks `Simulation.render` for."""


@handles_errors
def render(
    spec: SpecPath,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    out: Annotated[Path, typer.Option("--out", help="Folder for the PNGs.")] = Path("renders"),
    seconds: Annotated[float, typer.Option(help="Seconds of excitation before the frame.")] = 3.0,
    seed: Annotated[int, typer.Option(help="Scene and excitation seed.")] = 0,
) -> None:
    """Save one rendered PNG (960 x 640) of the backend per regime (headless: MUJOCO_GL=egl)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import matplotlib.image

    resolved = load_spec(spec, profile, override or [])
    info = reg.backends.get(resolved.backend.plugin)
    backend = info.obj(validate_params(info.params, resolved.backend.params))
    commands = backend.catalog().of_kind("command")
    excitation = None
    if resolved.collection is not None:
        section = resolved.collection.excitation
        excitation_info = reg.excitations.get(section.plugin)
    out.mkdir(parents=True, exist_ok=True)
    for name, regime in resolved.regimes.items():
        sim = backend.make(validate_params(backend.regime_params, regime.backend), seed, resolved.sample_dt)
        sim.reset()
        steps = round(seconds / resolved.sample_dt)
        if resolved.collection is not None:
            params = validate_params(excitation_info.params, {**section.params, **regime.excitation})
            excitation = excitation_info.obj(params)
            maneuver = excitation.episode(np.random.default_rng(seed), commands, resolved.sample_dt).commands
        else:
            maneuver = np.zeros((steps, len(commands)))
        for command in maneuver[:steps]:
            if sim.step(command).unstable:
                raise UsageError(f"the simulation of regime '{name}' went unstable while rendering")
        path = out / f"{resolved.name}_{name}.png"
        try:
            frame = sim.render(*FRAME)
        except Exception as exc:
            raise render_error(exc, *FRAME) from None
        matplotlib.image.imsave(path, frame)
        sim.close()
        console.print(f"[green]wrote[/] {path}", highlight=False)
