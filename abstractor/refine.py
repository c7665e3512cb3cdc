"""`abstractor refine`: on-policy refinement of the NRD where the policy goes.

Round r (1-based) starts from the policy and NRD of round r − 1 (round 0: the spec's own pipeline):

1. **slice** — the policy, with its learner's exploration noise × `refine.noise`, drives the simulator
   (one process per regime, up to `collection.workers`) from `refine.episodes_per_regime` fresh
   rest-start references per training regime (seed
   `refine.seed + r`, never the transfer battery's seed, never a held-out regime); every episode is
   recorded from the simulator's reset into its own dataset (`round-r/slice/dataset.zarr`, split
   by `collection.val_ratio`). The base dataset is never written. With `control`, the slice is the
   same number of episodes from the spec's ordinary excitation instead (the control run). The slice's
   collection and writing are in `abstractor.refine_slice`.
2. **nrd** — the NRD is fine-tuned from round r − 1's (or retrained) on the base data plus every slice
   so far, the slices drawing `refine.mix` of each regime's windows, for `refine.epochs`; the base's
   normalization is kept; selection scores validation episodes of the base and of the slices.
3. **policy** — the spec's learner trains a policy in the new NRD (the spec's task and learner, unchanged).
4. **transfer** — the spec's transfer batteries in the simulator.

Each round's ``round.json`` (written last) holds its transfer summary; the open-loop err/dist on the
slice's own trajectories (the error the policy met) of the NRD the policy was trained in (``before``: every
slice episode, none of which it has seen) and, in ``held_out``, of that NRD and the round's NRD on the
slice's validation episodes only (the round's NRD trained on the others, so only these score it out of
sample); and, for an ensemble, the per-regime Spearman correlation between the members' disagreement and
the real one-step error on every slice episode.
A round with a ``round.json`` is reused; an interrupted round resumes stage by stage.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor.data.reader import Dataset, open_dataset
from abstractor.dynamics.checkpoint import load_model
from abstractor.dynamics.ensemble import Ensemble, disagreement
from abstractor.dynamics.evaluate import dataset_episodes, evaluate_rollouts, teacher_forced_windows
from abstractor.dynamics.train import fit, prepare, selected_checkpoint
from abstractor.env.learn import learn, learn_key
from abstractor.env.references import recordings_dir
from abstractor.errors import UsageError
from abstractor.refine_slice import _excitation_episodes, _fan_out, write_slice
from abstractor.runs import run_dir, stage_key
from abstractor.spec import AbstractionSpec
from abstractor.stages import ensure_dataset, ensure_nrd, ensure_policy, ensure_prepared, ensure_transfer

Say = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


def refine_key(spec: AbstractionSpec, control: bool = False) -> str:
    """The refinement's key: its settings, the transfer battery, the base policy's key, and the mode."""
    return stage_key(spec, ("refine", "transfer"), exclude=("refine.rounds",),
                     extra={"upstream": learn_key(spec), "control": control})  # fmt: skip


def refine_dir(spec: AbstractionSpec, runs_dir: str | Path, control: bool = False) -> Path:
    name = "refine-control" if control else "refine"
    return run_dir(spec, runs_dir) / f"{name}-{refine_key(spec, control)}"


def trajectory_errors(spec: AbstractionSpec, checkpoint: Path, dataset: Dataset,
                      split: str | None = None) -> dict[str, Any]:  # fmt: skip
    """Open-loop err/dist of `checkpoint` on the episodes of `dataset` (every one, or one split's) per
    regime and horizon, and with an ensemble the Spearman correlation of its disagreement with its real
    one-step error."""
    model, meta = load_model(checkpoint)
    episodes = dataset_episodes(dataset, meta.projection, split)
    report, _ = evaluate_rollouts(spec, model, meta.projection, meta.normalization, episodes)
    out: dict[str, Any] = {
        "err_per_distance": {
            r: {str(h): v for h, v in d.items()} for r, d in report.err_per_distance.items()
        },
        "spearman": None,
    }
    if isinstance(model, Ensemble):
        out["spearman"] = calibration(model, meta, dataset, episodes)
    return out


def _ranks(x: np.ndarray) -> np.ndarray:
    ranks = np.empty(len(x))
    ranks[np.argsort(x, kind="stable")] = np.arange(len(x))
    return ranks


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (ties broken by order)."""
    if len(a) < 3:
        return float("nan")
    return float(np.corrcoef(_ranks(a), _ranks(b))[0, 1])


@torch.no_grad()
def calibration(model: Ensemble, meta: Any, dataset: Dataset, episodes: dict[str, Any]) -> dict[str, float]:
    """Per regime: Spearman(disagreement, real one-step error) over every teacher-forced position."""
    out = {}
    for regime, ep in episodes.items():
        windows = teacher_forced_windows(ep, model.context_length, meta.projection.context_codes[regime],
                                         meta.normalization.arrays())  # fmt: skip
        if windows is None:
            continue
        _, tokens, target = windows
        outputs = model.member_outputs(tokens)  # (members, windows, time, n_state)
        error = (outputs.mean(0) - target).pow(2).mean(-1).sqrt()
        out[regime] = spearman(disagreement(outputs).flatten().numpy(), error.flatten().numpy())
    return out


def _summary(path: Path) -> dict[str, Any]:
    data = json.loads(path.read_text())
    return {name: battery["summary"] for name, battery in data["batteries"].items()}


def _summary_in_nrd(path: Path) -> dict[str, Any] | None:
    """The first battery's summary inside the policy's NRD (`transfer.nrd_battery`), if it ran."""
    nrd = json.loads(path.read_text()).get("nrd_battery")
    return None if nrd is None else {nrd["battery"]: nrd["summary"]}


def round_training(spec: AbstractionSpec) -> Any:
    """The training section of a round's NRD: `refine.epochs`, `refine.lr` as the peak (its cosine
    ending at the smaller of it and `training.lr_min`), and no warm-up when fine-tuning."""
    t, settings = spec.training, spec.refine
    lr = settings.lr or t.lr
    return t.model_copy(update={"epochs": settings.epochs or t.epochs, "lr": lr, "lr_min": min(t.lr_min, lr),
                                "warmup_steps": 0 if settings.finetune else t.warmup_steps})  # fmt: skip


def refine(
    spec: AbstractionSpec,
    runs_dir: str | Path = "runs",
    rounds: int | None = None,
    control: bool = False,
    say: Say = _quiet,
) -> Path:
    """Run (or resume) the refinement rounds of `spec`; returns ``refine.json`` (every round's summary)."""
    if spec.task is None or spec.learner is None or spec.model is None or spec.collection is None:
        raise UsageError(f"spec '{spec.name}' needs collection, model, task and learner sections to refine")
    settings = spec.refine
    if settings.seed == spec.transfer.seed:
        raise UsageError(
            f"refine.seed equals transfer.seed ({spec.transfer.seed}): refinement must not drive the "
            "simulator from the evaluation references"
        )
    rounds = rounds or settings.rounds
    started = time.perf_counter()
    base_policy = ensure_policy(spec, runs_dir)
    base_nrd = ensure_nrd(spec, runs_dir)
    base_prep = ensure_prepared(spec, runs_dir, base_nrd)
    base_transfer = ensure_transfer(spec, runs_dir)
    out = refine_dir(spec, runs_dir, control)
    out.mkdir(parents=True, exist_ok=True)
    regimes = base_prep.regimes
    say(f"refine {'(control) ' if control else ''}{spec.name}: {rounds} round(s), "
        f"{settings.episodes_per_regime} episodes per regime ({', '.join(regimes)}) each, into {out}")  # fmt: skip
    summary: list[dict[str, Any]] = [{"round": 0, "policy": str(base_policy), "nrd": str(selected_checkpoint(base_nrd)),
                                      "transfer": _summary(base_transfer), "transfer_in_nrd": _summary_in_nrd(base_transfer),
                                      "wall_s": time.perf_counter() - started}]  # fmt: skip
    policy_dir, checkpoint = base_policy, selected_checkpoint(base_nrd)
    slices: list[Path] = []
    round_spec = spec.model_copy(update={"training": round_training(spec)})
    epochs = round_spec.training.epochs
    for r in range(1, rounds + 1):
        rdir = out / f"round-{r}"
        done = rdir / "round.json"
        slice_path = rdir / "slice" / "dataset.zarr"
        if done.is_file():
            record = json.loads(done.read_text())
            slices.append(slice_path)
            policy_dir, checkpoint = Path(record["policy"]), Path(record["nrd"])
            summary.append(record)
            say(_line(record))
            continue
        t0 = time.perf_counter()
        wall: dict[str, float] = {}
        try:
            open_dataset(slice_path)
        except UsageError:
            say(f"round {r}: {'excitation' if control else 'policy'} episodes in the simulator ...")
            if control:
                episodes = _excitation_episodes(spec, regimes, settings.episodes_per_regime, r)
            else:
                jobs = [(spec, base_prep.projection, _context(checkpoint), policy_dir, (regime,),
                         settings.episodes_per_regime, settings.seed + r, settings.noise, recordings_dir(spec, runs_dir))
                        for regime in regimes]  # fmt: skip
                episodes = [e for chunk in _fan_out(jobs, spec.collection.workers) for e in chunk]
            key = f"{base_prep.dataset.collection_key}/{refine_key(spec, control)}/round-{r}"
            write_slice(slice_path, base_prep.dataset, episodes, key, "control" if control else "policy",
                        spec.collection.val_ratio)  # fmt: skip
        wall["slice_s"] = time.perf_counter() - t0
        slices.append(slice_path)
        fresh = open_dataset(slice_path)
        t1 = time.perf_counter()
        before = trajectory_errors(spec, checkpoint, fresh)
        before_val = trajectory_errors(spec, checkpoint, fresh, "val")
        nrd_dir = rdir / "nrd"
        nrd_dir.mkdir(parents=True, exist_ok=True)
        if not (nrd_dir / "normalization.json").is_file():
            shutil.copyfile(base_nrd / "normalization.json", nrd_dir / "normalization.json")
        prep = prepare(round_spec, ensure_dataset(spec, runs_dir), nrd_dir, slices, settings.mix)
        if not (nrd_dir / "selection.json").is_file():
            say(f"round {r}: NRD on the base data and {len(slices)} slice(s), {epochs} epochs ...")
            init = None
            if settings.finetune:
                previous, _ = load_model(checkpoint)
                init = previous.state_dict()
            fit(round_spec, prep, nrd_dir, init=init)
        new_checkpoint = selected_checkpoint(nrd_dir)
        after_val = trajectory_errors(spec, new_checkpoint, fresh, "val")
        wall["nrd_s"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        say(f"round {r}: policy in the refined NRD ...")
        warm = _learner_checkpoint(policy_dir) if settings.warm_start else None
        new_policy = learn(spec, base_prep, new_checkpoint, rdir / "policy", say, expected=prep.meta,
                              init=warm, learner_params=settings.learner)  # fmt: skip
        wall["learn_s"] = time.perf_counter() - t2
        t3 = time.perf_counter()
        say(f"round {r}: transfer ...")
        result = ensure_transfer(spec, runs_dir, new_policy)
        wall["transfer_s"] = time.perf_counter() - t3
        record = {
            "round": r, "control": control, "policy_in": str(policy_dir), "policy": str(new_policy),
            "nrd_in": str(checkpoint), "nrd": str(new_checkpoint), "slice": str(slice_path),
            "policy_init": None if warm is None else str(warm), "learner_params": settings.learner,
            "slice_episodes": {reg_: len(fresh.select(regime=reg_)) for reg_ in fresh.regimes},
            "before": before, "held_out": {"before": before_val, "after": after_val},
            "transfer": _summary(result), "transfer_in_nrd": _summary_in_nrd(result),
            "wall_s": {**wall, "total_s": time.perf_counter() - t0},
        }  # fmt: skip
        tmp = done.with_name(done.name + ".tmp")
        tmp.write_text(json.dumps(record, indent=2))
        os.replace(tmp, done)
        summary.append(record)
        say(_line(record))
        policy_dir, checkpoint = new_policy, new_checkpoint
    path = out / "refine.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"spec": spec.name, "control": control, "rounds": summary}, indent=2))
    os.replace(tmp, path)
    write_round_report(out, spec.name, control, summary)
    return path


TRANSFER_COLUMNS = ("median_xy_rmse", "completed", "completed_paper", "successes", "successes_paper")
"""Transfer summary columns shown per round, where the task reports them."""


def round_rows(rounds: Sequence[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[str]]:
    """One row per round: the first battery's transfer columns per group (and its median XY RMSE from
    the same starts inside the policy's NRD, where it ran), the slice's err/dist at the
    longest horizon (by the NRD the policy was trained in on every slice episode; by it and by the round's
    NRD on the slice's validation episodes), the Spearman calibration, and the wall time."""
    rows: list[dict[str, Any]] = []
    columns: list[str] = ["round"]
    for record in rounds:
        row: dict[str, Any] = {"round": record["round"]}
        battery = next(iter(record["transfer"].values()))
        for group, values in battery.items():
            for column in TRANSFER_COLUMNS:
                if column in values:
                    row[f"{group} {column}"] = values[column]
        in_nrd: dict[str, Any] = next(iter((record.get("transfer_in_nrd") or {}).values()), {})
        for group, values in in_nrd.items():  # the same starts inside the policy's NRD
            if "median_xy_rmse" in values:
                row[f"{group} median_xy_rmse in the NRD"] = values["median_xy_rmse"]
        for label, scores in _scored(record):
            for regime, by_horizon in (scores.get("err_per_distance") or {}).items():
                if by_horizon:
                    horizon, value = max(by_horizon.items(), key=lambda kv: float(kv[0]))
                    row[f"{regime} err/dist {horizon} s {label}"] = value
        for regime, rho in ((record.get("before") or {}).get("spearman") or {}).items():
            row[f"{regime} Spearman"] = rho
        wall = record["wall_s"]
        row["wall s"] = wall["total_s"] if isinstance(wall, dict) else wall
        rows.append(row)
        columns += [c for c in row if c not in columns]
    columns.remove("wall s")
    return rows, [*columns, "wall s"]


def _scored(record: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """(label, trajectory errors) of a round record: ``before`` on every slice episode, then the held-out
    ``before val`` and ``after val``; a record written before the held-out split shows its ``after`` (on
    every slice episode, the round's NRD trained on most of them) as ``after in-sample``."""
    out = [("before", record.get("before") or {})]
    held = record.get("held_out") or {}
    out += [(f"{label} val", held[label]) for label in ("before", "after") if label in held]
    if "after" in record:
        out.append(("after in-sample", record["after"]))
    return out


def write_round_report(path: Path, spec_name: str, control: bool, rounds: Sequence[dict[str, Any]]) -> Path:
    """``report.html`` in the refinement's directory `path`: the per-round table."""
    from abstractor.report.html import table_html, write_report

    rows, columns = round_rows(rounds)
    title = f"{spec_name}: refinement{' (control)' if control else ''}"
    body = table_html(rows, columns) + (
        "<p>Transfer: the task's first battery. err/dist: open-loop, on the round's slice (the policy's "
        "own simulator episodes), by the NRD the policy was trained in (before: every slice episode) and, "
        "on the slice's validation episodes only, by it (before val) and by the round's NRD, which "
        "trained on the other slice episodes (after val). Spearman: members' disagreement against the "
        "real one-step error on the slice.</p>"
    )
    return write_report(path, title, [("Rounds", body, [])])


def _learner_checkpoint(policy_dir: Path) -> Path:
    """The final learner checkpoint of a finished policy stage (its ``done.json``)."""
    done = policy_dir / "done.json"
    if not done.is_file():
        raise UsageError(f"{policy_dir} holds no finished policy (no done.json) to warm start from")
    return Path(json.loads(done.read_text())["checkpoint"])


def _context(checkpoint: Path) -> int:
    model, _ = load_model(checkpoint)
    return model.context_length


def _line(record: dict[str, Any]) -> str:
    """One printed line per round: calibration and the slice's err/dist before and after."""
    parts: list[str] = []
    rho = record["before"].get("spearman")
    if rho:
        parts.append("Spearman(disagreement, one-step error) " +
                     ", ".join(f"{r} {v:.2f}" for r, v in rho.items()))  # fmt: skip
    for label, scores in _scored(record):
        errs = scores.get("err_per_distance") or {}
        cells = [
            f"{r} {100 * max(d.items(), key=lambda kv: float(kv[0]))[1]:.1f} %" for r, d in errs.items() if d
        ]
        parts.append(f"err/dist on the policy's own episodes {label}: {', '.join(cells) or '—'}")
    return f"round {record['round']}: " + "; ".join(parts)
