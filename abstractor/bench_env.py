"""The environment measurements of `abstractor bench`: dynamics steps/s of the spec's task inside its NRD
(trained, or fresh weights on synthetic warm starts), inside the spec's learner, as one model against an
ensemble, and the backend's steps/s per regime.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor import registry as reg
from abstractor.bench_model import Say, _quiet, time_per_step
from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.checkpoint import build_model, load_model
from abstractor.dynamics.ensemble import Ensemble
from abstractor.env.build import build_backend
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.spec import AbstractionSpec


def _bench_env(
    spec: AbstractionSpec, runs_dir: str | Path, envs: int, device: torch.device, mode: str, say: Say,
    members: int | None,
) -> tuple[Any, DynamicsModel, bool]:  # fmt: skip
    """The spec's NRD env over `envs` copies of its trained NRD, or of fresh weights (`members`, or none
    trained yet); with the model and whether its weights are the trained ones."""
    from abstractor.dynamics.train import selected_checkpoint, train_dir
    from abstractor.env.learn import nrd_env
    from abstractor.stages import ensure_prepared

    if spec.task is None or spec.learner is None or spec.model is None:
        raise UsageError(f"spec '{spec.name}' needs model, task and learner sections to bench its NRD env")
    nrd = train_dir(spec, runs_dir)
    trained = members is None and (nrd / "selection.json").is_file()
    if trained:
        prep = ensure_prepared(spec, runs_dir, nrd)
        model, meta = load_model(selected_checkpoint(nrd), prep.meta)
        env, _ = nrd_env(spec, prep, model, meta.normalization, envs, mode=mode, device=device)  # type: ignore[arg-type]
        return env, model, trained
    if members is None:
        say("  (no trained NRD for this spec yet: fresh weights and synthetic warm starts, no dataset; "
            "the cost per step is the same)")  # fmt: skip
    torch.manual_seed(spec.training.seed)
    count = members if members is not None else spec.model.ensemble
    projection = synthetic_projection(spec)
    model = build_model(spec.model.plugin, dict(spec.model.params), projection, count,
                        seed=spec.training.seed if count > 1 else None)  # fmt: skip
    return synthetic_nrd_env(spec, projection, model, envs, device, mode), model, trained


def nrd_environment(
    spec: AbstractionSpec,
    runs_dir: str | Path,
    envs: int,
    seconds: float,
    device: torch.device,
    mode: str = "auto",
    say: Say = _quiet,
    members: int | None = None,
) -> dict[str, Any]:
    """Dynamics steps/s of the spec's task inside `envs` copies of its NRD (trained if available).

    Args:
        members: Measure fresh weights of the spec's model as an ensemble of this many members (1: a
            single model) instead of the trained NRD.
    """
    env, model, trained = _bench_env(spec, runs_dir, envs, device, mode, say, members)
    generator = torch.Generator(device="cpu").manual_seed(0)
    actions = torch.rand(16, envs, env.num_actions, generator=generator).mul_(2).sub_(1).to(device)
    calls = [0]

    def step() -> None:
        env.step(actions[calls[0] % len(actions)])
        calls[0] += 1

    with torch.inference_mode():
        per_step = time_per_step(step, device, seconds, min_steps=3)
    repeat = env.task.action_repeat
    result = {
        "num_envs": envs,
        "members": model.n_members if isinstance(model, Ensemble) else 1,
        "trained_weights": trained,
        "streaming": type(env.provider.streamer).__name__ != "RecomputeStreamer",
        "action_repeat": repeat,
        "transitions_per_s": envs / per_step,
        "dynamics_steps_per_s": envs * repeat / per_step,
    }
    what = f"{result['members']}-member ensemble" if result["members"] > 1 else "NRD env"
    say(f"  {what}, {envs} envs: {result['transitions_per_s']:.0f} transitions/s = "
        f"{result['dynamics_steps_per_s']:.0f} dynamics steps/s (action repeat {repeat})")  # fmt: skip
    return result


def during_learning(
    spec: AbstractionSpec,
    runs_dir: str | Path,
    envs: int,
    iterations: int,
    device: torch.device,
    say: Say = _quiet,
) -> dict[str, Any]:
    """Dynamics steps/s inside the spec's learner, its update included (the paper's measure of throughput):
    `iterations` learner iterations on `envs` copies of the NRD, timed from the end of the first.

    The learner's logs and checkpoints go to a temporary folder and its console output is discarded.
    """
    import contextlib
    import io
    import tempfile

    from abstractor.env.task_env import RslRlVecEnv

    assert spec.learner is not None
    if iterations < 2:
        raise UsageError("bench: the learning measurement needs at least 2 learner iterations")
    env, _, _ = _bench_env(spec, runs_dir, envs, device, "auto", say, None)
    info = reg.learners.get(spec.learner.plugin)
    learner = info.obj(validate_params(info.params, {**spec.learner.params, "iterations": iterations}))
    set_progress = getattr(learner, "set_progress", None)
    if set_progress is None:
        raise UsageError(f"bench: learner '{spec.learner.plugin}' reports no iterations to time")
    marks: list[tuple[float, int]] = []
    set_progress(lambda done, total, reward: marks.append((time.perf_counter(), env.total_steps)))
    with tempfile.TemporaryDirectory() as log_dir, contextlib.redirect_stdout(io.StringIO()):
        learner.learn(RslRlVecEnv(env), Path(log_dir))
    (t0, s0), (t1, s1) = marks[0], marks[-1]
    repeat = env.task.action_repeat
    rate = (s1 - s0) * envs * repeat / (t1 - t0)
    say(f"  inside {spec.learner.plugin} ({envs} envs, {iterations - 1} timed iterations, update included): "
        f"{rate:.0f} dynamics steps/s")  # fmt: skip
    return {"learner": spec.learner.plugin, "num_envs": envs, "timed_iterations": len(marks) - 1,
            "action_repeat": repeat, "dynamics_steps_per_s": rate}  # fmt: skip


def ensemble_cost(
    spec: AbstractionSpec, runs_dir: str | Path, envs: int, seconds: float, device: torch.device,
    members: int, say: Say = _quiet,
) -> dict[str, Any]:  # fmt: skip
    """A single model's and a `members`-member ensemble's NRD env rates, fresh weights, back to back.

    `ratio_to_ideal` is the ensemble's rate over 1/members of the single model's: 1.0 when members cost
    their FLOPs and nothing more.
    """
    single = nrd_environment(spec, runs_dir, envs, seconds, device, say=say, members=1)
    ensemble = nrd_environment(spec, runs_dir, envs, seconds, device, say=say, members=members)
    ratio = ensemble["dynamics_steps_per_s"] / single["dynamics_steps_per_s"]
    say(
        f"  ensemble / single: {ratio:.3f} (ideal 1/{members} = {1 / members:.3f}; {ratio * members:.2f} of it)"
    )
    return {"members": members, "single": single, "ensemble": ensemble, "ratio": ratio,
            "ratio_to_ideal": ratio * members}  # fmt: skip


def backend_steps(spec: AbstractionSpec, seconds: float, say: Say = _quiet) -> dict[str, dict[str, float]]:
    """Single-process steps/s and real-time factor of the backend per regime, driven by the excitation.

    The stepping loop alone is timed, after one simulated second of untimed warm-up.
    """
    if spec.collection is None:
        raise UsageError(f"spec '{spec.name}' has no collection section (the excitation drives the backend)")
    backend = build_backend(spec)
    commands = backend.catalog().of_kind("command")
    section = spec.collection.excitation
    info = reg.excitations.get(section.plugin)
    out = {}
    for name, regime in spec.regimes.items():
        sim = backend.make(validate_params(backend.regime_params, regime.backend), 0, spec.sample_dt)
        sim.reset()
        params = validate_params(info.params, {**section.params, **regime.excitation})
        maneuver = info.obj(params).episode(np.random.default_rng(0), commands, spec.sample_dt)
        warmup = round(1.0 / spec.sample_dt)
        for command in maneuver.commands[:warmup]:
            sim.step(command)
        timed = maneuver.commands[warmup : warmup + max(1, round(seconds / spec.sample_dt))]
        start = time.perf_counter()
        for command in timed:
            sim.step(command)
        rate = len(timed) / (time.perf_counter() - start)
        sim.close()
        out[name] = {"steps_per_s": rate, "real_time_factor": rate * spec.sample_dt}
        say(f"  backend {name}: {rate:.0f} steps/s ({rate * spec.sample_dt:.1f}x real time)")
    return out


def synthetic_projection(spec: AbstractionSpec) -> Any:
    """The spec's projection resolved against its backend's signal catalog (no dataset needed)."""
    from types import SimpleNamespace

    from abstractor.dynamics.projection import Projection
    from abstractor.env.build import build_backend

    catalog = build_backend(spec).catalog()
    source: Any = SimpleNamespace(catalog=catalog, command_names=catalog.of_kind("command").names)
    return Projection.from_spec(spec, source)  # it reads only these two of a dataset


def synthetic_nrd_env(
    spec: AbstractionSpec, projection: Any, model: Any, envs: int, device: torch.device, mode: str = "auto"
) -> Any:
    """The spec's task inside `envs` copies of `model`, warm-started from all-zero histories under a
    unit normalization: the per-step cost of the real env, without a dataset or a trained model."""
    from abstractor.dynamics.projection import Normalization
    from abstractor.env.build import build_shield, build_task, derived_plugins
    from abstractor.env.learn import history_length, reference_length
    from abstractor.env.nrd_provider import NRDProvider
    from abstractor.env.references import Segment
    from abstractor.env.task_env import TaskEnv

    assert spec.learner is not None
    n, m = projection.n_state, projection.n_action
    normalization = Normalization((0.0,) * n, (1.0,) * n, (0.0,) * m, (1.0,) * m, (0.0,) * n, (1.0,) * n,
                                  {r: (1.0,) * n for r in spec.regimes})  # fmt: skip
    derived = derived_plugins(spec, projection)
    history = history_length(spec, model.context_length)
    samples = history + reference_length(spec)
    regimes = [r for r, regime in spec.regimes.items() if not regime.held_out]
    segments = [
        Segment(r, 0, history, torch.zeros(samples, n, dtype=torch.float64), torch.zeros(samples, m, dtype=torch.float64),
                {name: torch.zeros(samples, len(plugin.outputs()), dtype=torch.float64) for name, (plugin, _) in derived.items()},
                None, "synthetic zeros")
        for r in regimes for _ in range(2)
    ]  # fmt: skip
    uncertainty = spec.learner.uncertainty
    provider = NRDProvider(model, projection, normalization, derived, tuple(spec.regimes), envs, spec.sample_dt,
                           context=spec.learner.nrd_context, device=device, mode=mode,  # type: ignore[arg-type]
                           member=uncertainty.member if uncertainty else "mean", seed=spec.training.seed)  # fmt: skip
    task = build_task(spec, provider.layout, segments, envs, device=provider.device)
    return TaskEnv(task, provider, build_shield(spec), uncertainty=uncertainty)
