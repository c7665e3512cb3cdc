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
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from abstractor.errors import UsageError
from abstractor.runs import stage_key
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
    from abstractor.dynamics.train import selected_checkpoint, train, train_dir, train_key

    started = time.perf_counter()
    out = train_dir(spec, runs_dir)
    reused = (out / "selection.json").is_file()
    if not reused:
        train(spec, runs_dir, progress)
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
    from abstractor.bench import step_flops
    from abstractor.dynamics.checkpoint import load_model
    from abstractor.dynamics.streaming import make_streamer

    model, _ = load_model(checkpoint)
    k = spec.learner.nrd_context if spec.learner is not None else None
    streamer = make_streamer(model, 1, "auto", k)
    with torch.inference_mode():
        streamer.reset(torch.arange(1), torch.zeros(1, model.context_length, model.token_dim))
        flops = step_flops(streamer, torch.zeros(1, model.token_dim))
    return float(flops), sum(p.numel() for p in model.parameters())


def transfer_key(spec: AbstractionSpec) -> str:
    """What a transfer result depends on beyond the policy: the transfer section and the derived truths."""
    return stage_key(spec, ("transfer", "derived", "backend", "regimes"))


def level3(
    spec: AbstractionSpec, runs_dir: Path, metric: TransferMetric, say: Say = _quiet
) -> dict[str, Any]:
    """Learn the candidate's policy in its NRD and transfer it (each reused when already done).

    Returns:
        {"reused", "wall_s", "battery", "column", "direction", "value", "rows" (group -> value),
        "policy_dir", "log" (the learner's console output)}.
    """
    from abstractor.env.learn import learn, learn_dir
    from abstractor.env.transfer import transfer

    started = time.perf_counter()
    policy = learn_dir(spec, runs_dir)
    cached = policy / f"transfer-{transfer_key(spec)}.json"
    reused = cached.is_file()
    log = policy / "level3.log"
    if not reused:
        policy.mkdir(parents=True, exist_ok=True)
        # The learner's own console output (model summaries, per-iteration tables) goes to the log;
        # `say` keeps reporting progress on the caller's console.
        with log.open("a") as handle, contextlib.redirect_stdout(handle), contextlib.redirect_stderr(handle):
            learn(spec, runs_dir, say)
            path = transfer(spec, runs_dir)
        tmp = cached.with_suffix(".json.tmp")
        shutil.copyfile(path, tmp)
        tmp.replace(cached)
    value, rows, battery = transfer_value(json.loads(cached.read_text()), metric)
    return {
        "reused": reused,
        "wall_s": time.perf_counter() - started,
        "battery": battery,
        "column": metric.column,
        "direction": metric.direction,
        "value": value,
        "rows": rows,
        "policy_dir": str(policy),
        "log": str(log),
    }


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


def transfer_error(result: dict[str, Any] | None) -> float:
    """A level-3 result as a lower-is-better number (NaN when there is none)."""
    if not result or not math.isfinite(result["value"]):
        return math.nan
    return result["value"] if result["direction"] == "minimize" else -result["value"]
