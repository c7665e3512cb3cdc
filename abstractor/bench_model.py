"""The model-pass benchmark of `abstractor bench`, and the timing it shares with the other measurements:
the machine's matmul peak, seconds per call, FLOPs per step, and passes/s of a model architecture
streaming (KV cache) and recomputing its window.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from abstractor.contracts.model import DynamicsModel, Streamer
from abstractor.dynamics.streaming import make_streamer
from abstractor.errors import UsageError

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
