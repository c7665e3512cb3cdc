"""`abstractor bench`."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from abstractor.cli.common import console, handles_errors
from abstractor.cli.spec import OverrideOpt, ProfileOpt, SpecPath
from abstractor.cli.train import RunsOpt
from abstractor.errors import UsageError
from abstractor.spec import load_spec


def _ints(text: str, what: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{what} must be comma-separated integers, got '{text}'") from None
    if not values or min(values) < 1:
        raise UsageError(f"{what} must be positive integers, got '{text}'")
    return values


@handles_errors
def bench_command(
    spec: SpecPath,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    runs_dir: RunsOpt = Path("runs"),
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write every figure here.")] = None,
    batch: Annotated[str, typer.Option(help="Batch sizes of the model-pass benchmark.")] = "256,1024,4096",
    context: Annotated[str, typer.Option(help="Contexts of the model-pass benchmark.")] = "16,128",
    envs: Annotated[int, typer.Option(min=1, help="Parallel envs of the NRD environment benchmark.")] = 4096,
    seconds: Annotated[float, typer.Option(min=0.0, help="Minimum timed seconds per measurement.")] = 1.0,
    backend_seconds: Annotated[float, typer.Option(min=0.01, help="Simulated seconds per regime.")] = 5.0,
    device: Annotated[str, typer.Option(help="cpu or cuda.")] = "cpu",
    dtype: Annotated[str, typer.Option(help="float32 or bfloat16 (model benchmarks).")] = "float32",
    env: Annotated[bool, typer.Option("--env/--no-env", help="Bench the NRD task environment.")] = True,
    backend: Annotated[bool, typer.Option("--backend/--no-backend", help="Bench the backend.")] = True,
    cuda_graph: Annotated[bool, typer.Option(help="Replay streaming steps as CUDA graphs (cuda).")] = False,
    ensemble: Annotated[
        int, typer.Option(min=0, help="Members of the ensemble measured beside one model (0 or 1: skip).")
    ] = 5,
    learn_iterations: Annotated[
        int,
        typer.Option(
            min=0, help="Learner iterations timed with the NRD env inside, update included (0 or 1: skip)."
        ),
    ] = 3,
) -> None:
    """NRD throughput (streaming vs recompute, env steps/s) against the backend, in one run."""
    from abstractor.bench import bench

    if dtype not in ("float32", "bfloat16"):
        raise UsageError(f"--dtype must be float32 or bfloat16, got '{dtype}'")
    resolved = load_spec(spec, profile, override or [])
    result = bench(resolved, runs_dir, _ints(batch, "--batch"), _ints(context, "--context"), envs, seconds,
                   backend_seconds, device, dtype, say=lambda m: console.print(m, highlight=False),
                   env_bench=env, backend_bench=backend, cuda_graph=cuda_graph, ensemble=ensemble,
                   learn_iterations=learn_iterations)  # fmt: skip
    show(result)
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        tmp = json_out.with_name(json_out.name + ".tmp")
        tmp.write_text(json.dumps(result, indent=2))
        os.replace(tmp, json_out)
        console.print(f"wrote {json_out}", highlight=False)


def show(result: dict[str, Any]) -> None:
    """Print the tables of a bench result."""
    console.print(f"device: {result['device']}, {result['threads']} threads, {result['dtype']}; "
                  f"matmul peak {result['matmul_peak_flops'] / 1e9:.0f} GFLOP/s; "
                  f"model {result['model']['plugin']} with {result['model']['parameters']:,} parameters",
                  highlight=False)  # fmt: skip
    table = Table(title="model passes/s (fresh weights)")
    for column in ("context", "batch", "stream", "recompute", "speed-up", "stream % of peak"):
        table.add_column(column, justify="right")
    rows = {(r["context"], r["batch"], r["mode"]): r for r in result["passes"]}
    for context, batch in sorted({(c, b) for c, b, _ in rows}):
        stream, recompute = rows.get((context, batch, "stream")), rows.get((context, batch, "recompute"))
        table.add_row(
            str(context), str(batch),
            f"{stream['passes_per_s']:,.0f}" if stream else "-",
            f"{recompute['passes_per_s']:,.0f}" if recompute else "-",
            f"{stream['passes_per_s'] / recompute['passes_per_s']:.1f}x" if stream and recompute else "-",
            f"{100 * stream['fraction_of_peak']:.1f} %" if stream else "-",
        )  # fmt: skip
    console.print(table)
    env = result["env"]
    if env is None:
        return
    table = Table(
        title=f"NRD environment ({env['num_envs']} envs, task and derived outputs included) vs backend"
    )
    for column in ("regime", "backend steps/s", "real-time factor", "NRD dynamics steps/s", "NRD / backend"):
        table.add_column(column, justify="right")
    for name, b in result["backend"].items():
        table.add_row(name, f"{b['steps_per_s']:,.0f}", f"{b['real_time_factor']:.1f}x",
                      f"{env['dynamics_steps_per_s']:,.0f}", f"{result['nrd_over_backend'][name]:.1f}x")  # fmt: skip
    console.print(table)
    weights = "trained" if env["trained_weights"] else "fresh"
    mode = "streaming" if env["streaming"] else "recomputing"
    console.print(f"NRD env: {env['transitions_per_s']:,.0f} transitions/s x action repeat "
                  f"{env['action_repeat']} ({mode}, {weights} weights)", highlight=False)  # fmt: skip
    learning = result.get("learning")
    if learning:
        ratio = learning.get("over_pure_env")
        console.print(f"inside {learning['learner']} (update included, {learning['timed_iterations']} iterations): "
                      f"{learning['dynamics_steps_per_s']:,.0f} dynamics steps/s"
                      + (f" = {ratio:.2f} x the pure NRD env" if ratio is not None else ""), highlight=False)  # fmt: skip
    members = result.get("ensemble")
    if members:
        single, ensemble = members["single"], members["ensemble"]
        console.print(f"ensemble: {members['members']} members {ensemble['dynamics_steps_per_s']:,.0f} vs one model "
                      f"{single['dynamics_steps_per_s']:,.0f} dynamics steps/s = {members['ratio']:.3f} "
                      f"({members['ratio_to_ideal']:.2f} x the ideal 1/{members['members']})", highlight=False)  # fmt: skip
