"""`abstractor bench`: NRD throughput against the high-fidelity backend, measured side by side.

Everything is measured in one process, one after the other, so the ratios hold on a noisy machine:

1. the machine's matmul peak (a 2048 x 2048 fp32 GEMM, best of several);
2. model passes/s of the spec's model architecture over batch sizes and contexts, streaming (KV cache)
   and recomputing the window every step (the NRD paper's procedure), with the FLOP/s achieved as a
   fraction of that peak — fresh weights, since the cost does not depend on them;
3. the NRD environment: the spec's task over `envs` copies of the trained model (or fresh weights when
   none is trained yet), task observations, rewards, derived outputs and resets included, in dynamics
   steps/s (env transitions x action repeat, the paper's measure), and the same env as one model and
   as an N-member ensemble (fresh weights, back to back: what an ensemble costs), and the same env
   inside the spec's learner for a few iterations, its update included (the paper's measure);
4. the backend's single-process steps/s and real-time factor per regime, driven by the spec's
   excitation, and the NRD-to-backend ratio per regime.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from abstractor import registry as reg
from abstractor.contracts.model import DynamicsModel, Streamer
from abstractor.dynamics.checkpoint import build_model, load_model
from abstractor.dynamics.ensemble import Ensemble
from abstractor.dynamics.streaming import make_streamer
from abstractor.env.build import build_backend
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.spec import AbstractionSpec

Say = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


def matmul_peak(device: torch.device, dtype: torch.dtype = torch.float32, size: int = 2048) -> float:
    """The best FLOP/s of a square GEMM over a few repeats."""
    a = torch.randn(size, size, device=device, dtype=dtype)
    b = torch.randn(size, size, device=device, dtype=dtype)
    best = float("inf")
    for _ in range(3):
        a @ b
    for _ in range(5):
        _sync(device)
        start = time.perf_counter()
        for _ in range(4):
            a @ b
        _sync(device)
        best = min(best, (time.perf_counter() - start) / 4)
    return 2 * size**3 / best


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_per_step(step: Callable[[], Any], device: torch.device, seconds: float, min_steps: int = 2) -> float:
    """Seconds per call of `step`, after one untimed call, over at least `seconds` and `min_steps`."""
    step()
    _sync(device)
    calls, start = 0, time.perf_counter()
    while calls < min_steps or time.perf_counter() - start < seconds:
        step()
        calls += 1
        if calls % 8 == 0:
            _sync(device)
    _sync(device)
    return (time.perf_counter() - start) / calls


def step_flops(streamer: Streamer, token: torch.Tensor) -> int:
    """Matmul FLOPs of one step (counted by torch's FLOP counter)."""
    counter = FlopCounterMode(display=False)
    with counter:
        streamer.step(token)
    return int(counter.get_total_flops())


def model_passes(
    model: DynamicsModel,
    batches: Sequence[int],
    contexts: Sequence[int],
    seconds: float,
    device: torch.device,
    dtype: torch.dtype,
    peak: float,
    say: Say = _quiet,
    cuda_graph: bool = False,
) -> list[dict[str, Any]]:
    """Passes/s of `model`'s architecture at each batch size and context, streaming and recomputing."""
    rows = []
    for context in contexts:
        variant = model.with_context(context)
        if variant is None:
            raise UsageError(f"model {type(model).__name__} cannot be benchmarked at other contexts")
        variant = variant.to(device, dtype).eval()
        for batch in batches:
            generator = torch.Generator(device="cpu").manual_seed(0)
            history = torch.randn(batch, context, variant.token_dim, generator=generator).to(device, dtype)
            token = torch.randn(batch, variant.token_dim, generator=generator).to(device, dtype)
            ids = torch.arange(batch, device=device)
            for mode in ("stream", "recompute"):
                if mode == "stream" and variant.streamer(1) is None:
                    continue
                k = context if mode == "recompute" else None
                streamer = make_streamer(variant, batch, mode, k, cuda_graph=cuda_graph and mode == "stream")
                with torch.inference_mode():
                    streamer.reset(ids, history)
                    flops = step_flops(streamer, token)
                    per_step = time_per_step(partial(streamer.step, token), device, seconds)
                row = {
                    "context": context,
                    "batch": batch,
                    "mode": mode,
                    "ms_per_step": per_step * 1e3,
                    "passes_per_s": batch / per_step,
                    "flops_per_pass": flops / batch,
                    "achieved_flops": flops / per_step,
                    "fraction_of_peak": flops / per_step / peak,
                }
                rows.append(row)
                say(f"  context {context:>4}, batch {batch:>5}, {mode:<9}: {row['passes_per_s']:>10.0f} passes/s "
                    f"({row['ms_per_step']:.1f} ms/step, {100 * row['fraction_of_peak']:.1f} % of peak)")  # fmt: skip
    return rows


def speedups(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Streaming over recompute at each (context, batch)."""
    by_key = {(r["context"], r["batch"], r["mode"]): r for r in rows}
    out = []
    for (context, batch, mode), row in by_key.items():
        other = by_key.get((context, batch, "recompute"))
        if mode == "stream" and other is not None:
            out.append({"context": context, "batch": batch,
                        "speedup": row["passes_per_s"] / other["passes_per_s"]})  # fmt: skip
    return out


def _bench_env(
    spec: AbstractionSpec, runs_dir: str | Path, envs: int, device: torch.device, mode: str, say: Say,
    members: int | None,
) -> tuple[Any, DynamicsModel, bool]:  # fmt: skip
    """The spec's NRD env over `envs` copies of its trained NRD, or of fresh weights (`members`, or none
    trained yet); with the model and whether its weights are the trained ones."""
    from abstractor.dynamics.train import prepare, selected_checkpoint, train_dir
    from abstractor.env.learn import nrd_env

    if spec.task is None or spec.learner is None or spec.model is None:
        raise UsageError(f"spec '{spec.name}' needs model, task and learner sections to bench its NRD env")
    nrd = train_dir(spec, runs_dir)
    trained = members is None and (nrd / "selection.json").is_file()
    if trained:
        prep = prepare(spec, runs_dir, nrd)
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


def bench(
    spec: AbstractionSpec,
    runs_dir: str | Path = "runs",
    batches: Sequence[int] = (256, 1024, 4096),
    contexts: Sequence[int] = (16, 128),
    envs: int = 4096,
    seconds: float = 1.0,
    backend_seconds: float = 5.0,
    device: str = "cpu",
    dtype: str = "float32",
    say: Say = _quiet,
    env_bench: bool = True,
    backend_bench: bool = True,
    cuda_graph: bool = False,
    ensemble: int = 5,
    learn_iterations: int = 3,
) -> dict[str, Any]:
    """Run every measurement (the env and backend parts can be skipped); see the module docstring.

    Args:
        ensemble: Also measure the NRD env with fresh weights as one model and as an ensemble of this
            many members (< 2: skip).
        learn_iterations: Also measure the NRD env inside the spec's learner over this many iterations,
            its update included (< 2: skip).
    """
    if spec.model is None:
        raise UsageError(f"spec '{spec.name}' has no model section to benchmark")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda was asked for, but torch sees no CUDA device")
    torch_dtype = {"float32": torch.float32, "bfloat16": torch.bfloat16}[dtype]
    say("matmul peak ...")
    peak = matmul_peak(dev, torch_dtype)
    say(f"  {peak / 1e9:.0f} GFLOP/s ({dtype} 2048 x 2048 GEMM, {torch.get_num_threads()} threads)")
    with torch.random.fork_rng():
        torch.manual_seed(0)
        model = build_model(spec.model.plugin, dict(spec.model.params), _dummy_projection(spec))
    say("model passes (fresh weights) ...")
    rows = model_passes(model, batches, contexts, seconds, dev, torch_dtype, peak, say, cuda_graph)
    env: dict[str, Any] | None = None
    if env_bench:
        say("NRD environment ...")
        env = nrd_environment(spec, runs_dir, envs, seconds * 3, dev, say=say)
    learning: dict[str, Any] | None = None
    if env_bench and learn_iterations > 1 and spec.learner is not None:
        say(f"NRD environment inside the learner ({learn_iterations} iterations) ...")
        learning = during_learning(spec, runs_dir, envs, learn_iterations, dev, say)
        if env is not None:
            learning["over_pure_env"] = learning["dynamics_steps_per_s"] / env["dynamics_steps_per_s"]
            say(f"  {learning['over_pure_env']:.2f} x the pure NRD env rate")
    members: dict[str, Any] | None = None
    if env_bench and ensemble > 1:
        say(f"NRD environment, one model and a {ensemble}-member ensemble (fresh weights) ...")
        members = ensemble_cost(spec, runs_dir, envs, seconds * 3, dev, ensemble, say=say)
    backend: dict[str, dict[str, float]] = {}
    if backend_bench:
        say("backend ...")
        backend = backend_steps(spec, backend_seconds, say)
    ratios = (
        {name: env["dynamics_steps_per_s"] / b["steps_per_s"] for name, b in backend.items()} if env else {}
    )
    return {
        "spec": spec.name,
        "device": _device_name(dev),
        "dtype": dtype,
        "threads": torch.get_num_threads(),
        "matmul_peak_flops": peak,
        "model": {
            "plugin": spec.model.plugin,
            "params": dict(spec.model.params),
            "parameters": sum(p.numel() for p in model.parameters()),
        },
        "passes": rows,
        "streaming_speedup": speedups(rows),
        "env": env,
        "learning": learning,
        "ensemble": members,
        "backend": backend,
        "nrd_over_backend": ratios,
    }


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


def _device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    import platform

    return f"cpu ({platform.processor() or platform.machine()})"


def _dummy_projection(spec: AbstractionSpec) -> Any:
    """Only the dimensions of the model's tokens matter for a throughput model."""
    from types import SimpleNamespace

    n_context = sum(len(v.values) if v.encoding == "one_hot" else 1 for v in spec.context.values())
    return SimpleNamespace(n_state=len(spec.state), n_action=len(spec.action), n_context=n_context)
