"""`abstractor run`: collect → train → select → learn → transfer → report, each stage cached by its
key (the spec sections it reads and the keys of the stages it reads), each resumable."""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from abstractor.data import dataset_path
from abstractor.dynamics.train import selected_checkpoint, train_dir
from abstractor.env.build import build_backend
from abstractor.env.learn import learn_dir
from abstractor.env.transfer import transfer_dir, transfer_key
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.report.html import learning_curve, table_html, write_report
from abstractor.report.plots import training_curves
from abstractor.runs import run_dir
from abstractor.spec import AbstractionSpec
from abstractor.stages import ensure_dataset, ensure_nrd, ensure_policy, ensure_transfer

STAGES = ("collect", "train", "learn", "transfer", "report")
"""The stages of `run`, in order; `--redo` takes one of them."""


def report_dir(spec: AbstractionSpec, runs_dir: str | Path) -> Path:
    """``<runs>/<name>/report-<key>``, keyed like the transfer it reports."""
    return run_dir(spec, runs_dir) / f"report-{transfer_key(spec)}"


def stage_dirs(spec: AbstractionSpec, runs_dir: str | Path) -> dict[str, Path]:
    """The directory of each of `STAGES` under this spec's keys."""
    return {
        "collect": dataset_path(spec, runs_dir).parent,
        "train": train_dir(spec, runs_dir),
        "learn": learn_dir(spec, runs_dir),
        "transfer": transfer_dir(spec, runs_dir),
        "report": report_dir(spec, runs_dir),
    }


def redo(spec: AbstractionSpec, runs_dir: str | Path, stage: str, say: Callable[[str], None] = print) -> None:
    """Delete `stage`'s directory and those of the stages after it, under this spec's keys only.

    Raises:
        UsageError: `stage` is not one of `STAGES`.
    """
    if stage not in STAGES:
        raise UsageError(f"--redo: unknown stage '{stage}'; the stages are {', '.join(STAGES)}")
    dirs = stage_dirs(spec, runs_dir)
    for name in STAGES[STAGES.index(stage) :]:
        if dirs[name].exists():
            say(f"redo {name}: removing {dirs[name]}")
            shutil.rmtree(dirs[name])


def backend_steps_per_second(spec: AbstractionSpec, seconds: float = 1.0) -> dict[str, float]:
    """Single-process steps/s of the backend per regime, after a short untimed warm-up."""
    backend = build_backend(spec)
    commands = backend.catalog().of_kind("command")
    mid = np.array(
        [0.0 if s.bounds is None else 0.3 * (s.bounds[1] - s.bounds[0]) + s.bounds[0] for s in commands]
    )
    out = {}
    for name, regime in spec.regimes.items():
        sim = backend.make(validate_params(backend.regime_params, regime.backend), 0, spec.sample_dt)
        sim.reset()
        for _ in range(20):
            sim.step(mid)
        steps = max(1, round(seconds / spec.sample_dt))
        started = time.perf_counter()
        for _ in range(steps):
            sim.step(mid)
        out[name] = steps / (time.perf_counter() - started)
        sim.close()
    return out


def run(
    spec: AbstractionSpec,
    runs_dir: str | Path = "runs",
    say: Callable[[str], None] = print,
    redo_from: str | None = None,
) -> tuple[Path, dict[str, float]]:
    """The whole pipeline; returns the report path and the wall time of each stage (s).

    Args:
        spec: The resolved spec.
        runs_dir: Root of the run directories.
        say: Where progress lines go.
        redo_from: A stage of `STAGES` to redo, with every stage after it (see `redo`).
    """
    if redo_from is not None:
        redo(spec, runs_dir, redo_from, say)
    times: dict[str, float] = {}

    def stage(name: str, work: Callable[[], Any]) -> Any:
        say(f"stage {name} ...")
        started = time.perf_counter()
        result = work()
        times[name] = time.perf_counter() - started
        say(f"stage {name} done in {times[name]:.1f} s")
        return result

    stage("collect", lambda: ensure_dataset(spec, runs_dir))

    def epoch_line(kind: str, epoch: int, k: int, values: dict[str, float]) -> None:
        if kind == "epoch":
            say(f"  NRD epoch {epoch + 1}/{spec.training.epochs}: val loss {values['val_loss']:.4f}, "
                f"rollout score S {values['score']:.4f}")  # fmt: skip

    nrd = stage("train + select", lambda: ensure_nrd(spec, runs_dir, epoch_line))
    policy = stage("learn", lambda: ensure_policy(spec, runs_dir, say))
    result = stage("transfer", lambda: ensure_transfer(spec, runs_dir, say=say))
    report = stage("report", lambda: build_report(spec, runs_dir, nrd, policy, result, times))
    return report, times


def transfer_sections(
    spec: AbstractionSpec, data: dict[str, Any], out: Path
) -> list[tuple[str, str, list[Path]]]:
    """One report section per transfer battery: its summary table and the task's figures."""
    from abstractor import registry as reg

    task_cls = reg.tasks.get(spec.task.plugin).obj if spec.task is not None else None
    batteries = data.get("batteries") or {
        "references": {"episodes": data["references"], "summary": data["summary"]}
    }
    sections = []
    for name, battery in batteries.items():
        summary = battery["summary"]
        rows = [{"group": group, **values} for group, values in summary.items()]
        columns = list(dict.fromkeys(k for row in rows for k in row))
        figures = task_cls.figures(name, battery["episodes"], summary, out) if task_cls is not None else []
        title = "Closed-loop transfer in the simulator" + ("" if len(batteries) == 1 else f": {name}")
        sections.append((title, table_html(rows, columns), figures))
    nrd = data.get("nrd_battery")
    if nrd is not None:
        rows = [{"group": group, **values} for group, values in nrd["summary"].items()]
        columns = list(dict.fromkeys(k for row in rows for k in row))
        note = (f"<p>The {nrd['battery']} battery from the same starts, with the same policy, task and shield, "
                f"inside the NRD the policy was trained in ({nrd['nrd']}): the gap to the simulator's table is "
                "what the NRD got wrong where the policy went.</p>")  # fmt: skip
        sections.append(("The same battery inside the NRD", note + table_html(rows, columns), []))
    return sections


def selection_text(selection: dict[str, Any], checkpoint: str) -> str:
    """The report's line on checkpoint selection.

    Epochs are numbered from 1, as in the "NRD epoch k/n" progress lines and the `abstractor train`
    table; `selection.json` and the checkpoint file names (``epoch-NNNN``) count from 0.
    """
    return (
        f"selected epoch {selection['selected_epoch'] + 1} ({checkpoint}, rollout score S "
        f"{selection['selected_score']:.4f}); best one-step epoch {selection['best_one_step_epoch'] + 1} "
        f"(val loss {selection['best_one_step_val_loss']:.4f})."
    )


def learn_divergence(policy: Path) -> dict[str, Any]:
    """Totals of a policy's ``learn_summary.json`` (env steps, diverged, non-finite rewards), and the
    worst iteration's diverged fraction; empty when it has none."""
    path = policy / "learn_summary.json"
    if not path.is_file():
        return {}
    iterations = json.loads(path.read_text())["iterations"]
    totals: dict[str, Any] = {
        k: sum(int(r[k]) for r in iterations) for k in ("env_steps", "diverged", "nonfinite_reward")
    }
    totals["worst_diverged_fraction"] = max((float(r["diverged_fraction"]) for r in iterations), default=0.0)
    return totals


def divergence_text(totals: dict[str, Any]) -> str:
    """The report's line on diverged NRD states during learning."""
    return (
        f"{totals['diverged']} of {totals['env_steps']} env steps had a diverged NRD state or a non-finite "
        f"reward ({totals['nonfinite_reward']} non-finite rewards); worst iteration "
        f"{100 * totals['worst_diverged_fraction']:.2f} %."
    )


def build_report(spec: AbstractionSpec, runs_dir: str | Path, nrd: Path, policy: Path, transfer_json: Path,
                 times: dict[str, float]) -> Path:  # fmt: skip
    out = Path(runs_dir) / spec.name / f"report-{transfer_json.parent.name.removeprefix('transfer-')}"
    out.mkdir(parents=True, exist_ok=True)
    data = json.loads(transfer_json.read_text())
    sections: list[tuple[str, str, list[Path]]] = []
    stage_rows = [{"stage": k, "wall time (s)": v} for k, v in times.items()]
    sections.append(("Stages", table_html(stage_rows, ["stage", "wall time (s)"]), []))
    selection = json.loads((nrd / "selection.json").read_text())
    history = [json.loads(line) for line in (nrd / "metrics.jsonl").read_text().splitlines()]
    curves = training_curves(history, selection["selected_epoch"], selection["best_one_step_epoch"],
                             out / "training.png")  # fmt: skip
    sections.append((
        "NRD training and selection",
        f"<p>{selection_text(selection, selected_checkpoint(nrd).name)}</p>",
        [curves, *(p for p in (nrd / "rollout.png",) if p.is_file())],
    ))  # fmt: skip
    curve = learning_curve(policy / "learner", out)
    divergence = learn_divergence(policy)
    sections.append(("Policy learning (PPO in the frozen NRD)", f"<p>{divergence_text(divergence)}</p>" if divergence else "",
                     [curve] if curve else []))  # fmt: skip
    sections += transfer_sections(spec, data, out)
    frames = sorted((transfer_json.parent / "frames").glob("*.png"))
    if frames:
        (out / "frames").mkdir(exist_ok=True)
        copies = [Path(shutil.copy(frame, out / "frames" / frame.name)) for frame in frames]
        sections.append(("Rendered frames of transfer rollouts", "", copies))
    throughput = (
        json.loads((policy / "throughput.json").read_text()) if (policy / "throughput.json").is_file() else {}
    )
    backend = backend_steps_per_second(spec)
    speed_rows = [{"provider": "NRD (during PPO)", "dynamics steps/s": throughput.get("dynamics_steps_per_s", float("nan")),
                   "num_envs": throughput.get("num_envs", "")}]  # fmt: skip
    speed_rows += [
        {"provider": f"backend, {r} (1 process)", "dynamics steps/s": v, "num_envs": 1}
        for r, v in backend.items()
    ]
    sections.append(
        (
            "Throughput: NRD environment vs simulator",
            table_html(speed_rows, ["provider", "dynamics steps/s", "num_envs"]),
            [],
        )
    )
    (out / "summary.json").write_text(
        json.dumps(
            {
                "times": times,
                "transfer": {k: v["summary"] for k, v in data.get("batteries", {}).items()}
                or data["summary"],
                "throughput": speed_rows,
                "learn": divergence,
            },
            indent=2,
        )
    )
    return write_report(out, f"abstractor run: {spec.name}", sections)
