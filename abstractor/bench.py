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

This module runs them; the model passes (1, 2) are measured in `abstractor.bench_model`, the rest
(3, 4) in `abstractor.bench_env`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from abstractor.bench_env import backend_steps, during_learning, ensemble_cost, nrd_environment
from abstractor.bench_model import Say, _quiet, matmul_peak, model_passes, speedups
from abstractor.dynamics.checkpoint import build_model
from abstractor.errors import UsageError
from abstractor.spec import AbstractionSpec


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
