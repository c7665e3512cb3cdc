"""The per-epoch validation of NRD training and the rollout-based checkpoint selection.

`_validate` scores an epoch's model on the held-out episodes (one-step losses, open-loop rollouts and
their score S, and for an ensemble `member_spread`: each member's loss and the members' disagreement);
`_select` writes ``selection.json`` from the epochs' records: the epoch of the lowest finite S, and of
the lowest one-step loss. `abstractor.dynamics.train.selected_checkpoint` reads it back.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.ensemble import Ensemble, disagreement
from abstractor.dynamics.evaluate import evaluate_rollouts, one_step_errors, teacher_forced_windows
from abstractor.errors import UsageError

if TYPE_CHECKING:
    from abstractor.dynamics.train import Prepared


def _validate(
    prep: Prepared, model: DynamicsModel, epoch: int, train_loss: float, train_time: float
) -> dict[str, Any]:
    t = prep.spec.training
    one_step = one_step_errors(model, prep.projection, prep.normalization, prep.eval_episodes, prep.weights,
                               t.loss, t.huber_delta, dt=prep.spec.sample_dt)  # fmt: skip
    started = time.perf_counter()
    rollout, _ = evaluate_rollouts(prep.spec, model, prep.projection, prep.normalization, prep.eval_episodes)
    losses = [v["loss"] for r, v in one_step.items() if r in prep.regimes] or [math.nan]
    record: dict[str, Any] = {}
    if isinstance(model, Ensemble):
        record["members"] = member_spread(prep, model)
    return {
        **record,
        "epoch": epoch,
        "train_loss": train_loss,
        "val_loss": sum(losses) / len(losses),
        "score": rollout.score,
        "one_step": one_step,
        "err_per_distance": {
            r: {str(h): v for h, v in d.items()} for r, d in rollout.err_per_distance.items()
        },
        "traj_rmse": {r: {str(h): v for h, v in d.items()} for r, d in rollout.traj_rmse.items()},
        "barely_moving": rollout.barely_moving,
        "train_time_s": train_time,
        "rollout_time_s": time.perf_counter() - started,
    }


def member_spread(prep: Prepared, model: Ensemble) -> dict[str, Any]:
    """Each member's one-step validation loss (mean over training regimes) and, per regime, the mean
    disagreement of the members' teacher-forced predictions on the validation windows."""
    t = prep.spec.training
    val_loss = []
    for i in range(model.n_members):
        one_step = one_step_errors(model.member(i), prep.projection, prep.normalization, prep.eval_episodes,
                                   prep.weights, t.loss, t.huber_delta, dt=prep.spec.sample_dt)  # fmt: skip
        losses = [v["loss"] for r, v in one_step.items() if r in prep.regimes] or [math.nan]
        val_loss.append(sum(losses) / len(losses))
    spread: dict[str, float] = {}
    with torch.no_grad():
        for regime, ep in prep.eval_episodes.items():
            windows = teacher_forced_windows(ep, model.context_length, prep.projection.context_codes[regime],
                                             prep.normalization.arrays())  # fmt: skip
            if windows is not None:
                spread[regime] = float(disagreement(model.member_outputs(windows[1])).mean())
    return {"val_loss": val_loss, "disagreement": spread}


def _select(out: Path, history: list[dict[str, Any]]) -> None:
    """Write ``selection.json``: the epoch of the lowest finite rollout score S, and of the lowest loss.

    Raises:
        UsageError: no epoch has a finite S, so no checkpoint is fit to learn a policy in.
    """

    def finite(v: float) -> float:
        return v if math.isfinite(v) else math.inf

    if not any(math.isfinite(h["score"]) for h in history):
        last = history[-1]
        why = (
            "no validation episode was scored (each recorded path is shorter than selection.min_distance_m "
            "within the first horizon)"
            if math.isnan(last["score"])
            else "the predicted paths barely move (train longer or raise training.lr)"
        )
        raise UsageError(
            f"NRD selection: none of the {len(history)} epochs has a finite rollout score S, {why}; "
            f"see barely_moving and err_per_distance in {out / 'metrics.jsonl'}"
        )
    best_rollout = min(history, key=lambda h: finite(h["score"]))
    best_one_step = min(history, key=lambda h: finite(h["val_loss"]))
    (out / "selection.json").write_text(json.dumps({
        "selected_epoch": best_rollout["epoch"],
        "selected_score": best_rollout["score"],
        "best_one_step_epoch": best_one_step["epoch"],
        "best_one_step_val_loss": best_one_step["val_loss"],
        "best_one_step_score": best_one_step["score"],
    }, indent=2))  # fmt: skip
