"""The validation hierarchy a candidate climbs, each level cached by the stage keys of its spec.

- Level 1, one-step: the teacher-forced validation loss of the selected checkpoint.
- Level 2, open-loop: err/dist per regime at the first selection horizon and the balanced score S
  (both measured every epoch by `abstractor.dynamics.train`, which selects the checkpoint by S).
- Level 3, closed-loop: a policy learned in the frozen NRD (`abstractor.env.learn`) and transferred
  to the simulator (`abstractor.env.transfer`), reduced to one number by `search.transfer_metric`.

Cost is measured alongside level 2: the matmul FLOPs of one NRD dynamics step as the learner runs it
(streaming, or recomputing `learner.nrd_context` tokens), counted by torch's FLOP counter, so it does
not depend on the machine; and the state dimension.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from abstractor import registry
from abstractor.errors import UsageError
from abstractor.spec import AbstractionSpec
from abstractor.spec.models import TransferMetric

TrainProgress = Callable[[str, int, int, dict[str, float]], None]
Say = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


def level2(spec: AbstractionSpec, runs_dir: Path, progress: TrainProgress | None = None) -> dict[str, Any]:
    """Train the candidate (or reuse its finished training) and read levels 1 and 2 and its cost.

    Returns:
        {"train_key", "reused", "wall_s", "one_step_loss", "score", "horizon_s", "err_per_distance"
        (regime -> value), "barely_moving", "selected_epoch", "step_flops", "n_params", "state_dim"}.
    """
    from abstractor.dynamics.train import selected_checkpoint, train_dir, train_key
    from abstractor.stages import ensure_nrd

    started = time.perf_counter()
    out = train_dir(spec, runs_dir)
    reused = (out / "selection.json").is_file()
    if not reused:
        ensure_nrd(spec, runs_dir, progress)
    selection = json.loads((out / "selection.json").read_text())
    history = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    record = next(h for h in history if h["epoch"] == selection["selected_epoch"])
    horizon = spec.selection.horizons_s[0]
    flops, n_params = step_cost(spec, selected_checkpoint(out))
    return {
        "train_key": train_key(spec),
        "reused": reused,
        "wall_s": time.perf_counter() - started,
        "one_step_loss": float(record["val_loss"]),
        "score": float(record["score"]),
        "horizon_s": horizon,
        "err_per_distance": {r: float(v[str(horizon)]) for r, v in record["err_per_distance"].items()},
        "barely_moving": record.get("barely_moving", {}),
        "selected_epoch": int(selection["selected_epoch"]),
        "step_flops": flops,
        "n_params": n_params,
        "state_dim": sum(channel.integral_of is None for channel in spec.state),  # the learned channels
    }


def step_cost(spec: AbstractionSpec, checkpoint: Path) -> tuple[float, int]:
    """Matmul FLOPs of one NRD step with a full history, as the learner steps it, and the parameter count."""
    from abstractor.bench_model import step_flops
    from abstractor.dynamics.checkpoint import load_model
    from abstractor.dynamics.streaming import make_streamer

    model, _ = load_model(checkpoint)
    k = spec.learner.nrd_context if spec.learner is not None else None
    streamer = make_streamer(model, 1, "auto", k)
    with torch.inference_mode():
        streamer.reset(torch.arange(1), torch.zeros(1, model.context_length, model.token_dim))
        flops = step_flops(streamer, torch.zeros(1, model.token_dim))
    return float(flops), sum(p.numel() for p in model.parameters())


def seeded(spec: AbstractionSpec, offset: int) -> AbstractionSpec:
    """`spec` with its learner's `seed` param advanced by `offset` (0: `spec` itself).

    Raises:
        UsageError: the learner has no `seed` param.
    """
    if offset == 0:
        return spec
    assert spec.learner is not None
    info = registry.learners.get(spec.learner.plugin)
    if "seed" not in info.params.model_fields:
        raise UsageError(f"search.level3_seeds: the learner '{spec.learner.plugin}' has no seed param to vary; "
                         "set search.level3_seeds to 1")  # fmt: skip
    seed = int(registry.validate_params(info.params, spec.learner.params).seed)  # type: ignore[attr-defined]
    learner = spec.learner.model_copy(update={"params": {**spec.learner.params, "seed": seed + offset}})
    return spec.model_copy(update={"learner": learner})


def level3(
    spec: AbstractionSpec, runs_dir: Path, metric: TransferMetric, say: Say = _quiet, seeds: int = 1
) -> dict[str, Any]:
    """Learn the candidate's policies in its NRD, one per learner seed, and transfer them (each reused
    when already done). The metric is the mean over the seeds; `spread` is their sample standard deviation.

    Returns:
        {"reused", "wall_s", "battery", "column", "direction", "value", "rows" (group -> mean value),
        "spread", "seeds" (per seed: "seed_offset", "value", "rows", "policy_dir", "reused"),
        "policy_dir", "log" (the first seed's)}.
    """
    started = time.perf_counter()
    runs = []
    for offset in range(seeds):
        if seeds > 1:
            say(f"  level 3, learner seed {offset + 1}/{seeds}")
        runs.append({"seed_offset": offset, **_level3_once(seeded(spec, offset), runs_dir, metric, say)})
    values = [run["value"] for run in runs]
    rows = {group: sum(run["rows"][group] for run in runs) / seeds for group in runs[0]["rows"]}
    mean = sum(values) / seeds
    spread = math.sqrt(sum((v - mean) ** 2 for v in values) / (seeds - 1)) if seeds > 1 else 0.0
    first = runs[0]
    return {
        "reused": all(run["reused"] for run in runs),
        "wall_s": time.perf_counter() - started,
        "battery": first["battery"],
        "column": metric.column,
        "direction": metric.direction,
        "value": mean,
        "rows": rows,
        "spread": spread,
        "seeds": [
            {k: run[k] for k in ("seed_offset", "value", "rows", "policy_dir", "reused")} for run in runs
        ],
        "policy_dir": first["policy_dir"],
        "log": first["log"],
    }


def _level3_once(spec: AbstractionSpec, runs_dir: Path, metric: TransferMetric, say: Say) -> dict[str, Any]:
    """One policy of `spec` learned and transferred, or read back from its cached transfer."""
    from abstractor.env.learn import learn_dir
    from abstractor.env.transfer import transfer_dir
    from abstractor.stages import ensure_policy, ensure_transfer

    policy = learn_dir(spec, runs_dir)
    cached = transfer_dir(spec, runs_dir) / "transfer.json"
    reused = cached.is_file()
    log = policy / "level3.log"
    if not reused:
        policy.mkdir(parents=True, exist_ok=True)
        # The learner's own console output (model summaries, per-iteration tables) goes to the log;
        # `say` keeps reporting progress on the caller's console.
        with log.open("a") as handle, contextlib.redirect_stdout(handle), contextlib.redirect_stderr(handle):
            ensure_policy(spec, runs_dir, say)
            cached = ensure_transfer(spec, runs_dir)
    value, rows, battery = transfer_value(json.loads(cached.read_text()), metric)
    return {"reused": reused, "battery": battery, "value": value, "rows": rows, "policy_dir": str(policy),
            "log": str(log)}  # fmt: skip


def transfer_value(data: dict[str, Any], metric: TransferMetric) -> tuple[float, dict[str, float], str]:
    """The metric of a `transfer.json`: the mean of `metric.column` over the chosen rows of a battery.

    Raises:
        UsageError: no such battery, row or column.
    """
    batteries = data.get("batteries") or {"references": {"summary": data["summary"]}}
    name = metric.battery or next(iter(batteries))
    if name not in batteries:
        raise UsageError(f"search.transfer_metric.battery: the transfer has no battery '{name}' "
                         f"(batteries: {', '.join(batteries)})")  # fmt: skip
    summary: dict[str, dict[str, Any]] = batteries[name]["summary"]
    groups = list(metric.groups) or list(summary)
    rows: dict[str, float] = {}
    for group in groups:
        if group not in summary:
            raise UsageError(f"search.transfer_metric.groups: battery '{name}' has no row '{group}' "
                             f"(rows: {', '.join(summary)})")  # fmt: skip
        if metric.column not in summary[group]:
            raise UsageError(f"search.transfer_metric.column: battery '{name}' has no column '{metric.column}' "
                             f"(columns: {', '.join(summary[group])})")  # fmt: skip
        value = summary[group][metric.column]
        rows[group] = float(value) if isinstance(value, int | float) and value is not None else math.nan
    return sum(rows.values()) / len(rows), rows, name


def transfer_spread(result: dict[str, Any] | None) -> float | None:
    """The standard deviation of a level-3 result over its learner seeds; None for one seed or none."""
    if not result or len(result.get("seeds") or ()) < 2:  # results of before level3_seeds have no "seeds"
        return None
    return float(result["spread"])


def transfer_text(result: dict[str, Any] | None) -> str:
    """A level-3 result's metric for a table: "0.388", or "0.388 ± 0.021" over several learner seeds."""
    if not result:
        return ""
    spread = transfer_spread(result)
    return f"{result['value']:.4g}" + ("" if spread is None else f" ± {spread:.2g}")


def transfer_error(result: dict[str, Any] | None) -> float:
    """A level-3 result as a lower-is-better number (NaN when there is none)."""
    if not result or not math.isfinite(result["value"]):
        return math.nan
    return result["value"] if result["direction"] == "minimize" else -result["value"]
