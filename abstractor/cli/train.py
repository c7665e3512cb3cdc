"""`abstractor train` and `abstractor evaluate`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from abstractor.cli.common import console, handles_errors
from abstractor.cli.spec import OverrideOpt, ProfileOpt, SpecPath
from abstractor.spec import AbstractionSpec, load_spec

RunsOpt = Annotated[Path, typer.Option("--runs-dir", help="Root of the run directories.")]


@handles_errors
def train_command(
    spec: SpecPath, profile: ProfileOpt = None, override: OverrideOpt = None, runs_dir: RunsOpt = Path("runs")
) -> None:
    """Train the NRD model (collecting first if needed), select by rollout error, plot."""
    from abstractor.stages import ensure_nrd

    resolved = load_spec(spec, profile, override or [])
    t = resolved.training
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), console=console, transient=False) as bar:  # fmt: skip
        task = bar.add_task("training", total=t.epochs * t.batches_per_epoch, info="")

        def progress(kind: str, epoch: int, k: int, values: dict[str, float]) -> None:
            if kind == "train":
                bar.update(task, completed=epoch * t.batches_per_epoch + k,
                           description=f"epoch {epoch + 1}/{t.epochs}", info=f"loss {values['loss']:.4f}")  # fmt: skip
            else:
                bar.console.print(
                    f"epoch {epoch + 1}: val loss {values['val_loss']:.4f}, score S {values['score']:.4f}"
                )

        out = ensure_nrd(resolved, runs_dir, progress)
    summarize(out)
    report(resolved, runs_dir, None)


def summarize(out: Path) -> None:
    """Print the per-epoch table and write the training-curve PNG."""
    from abstractor.report.plots import training_curves

    history = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    selection = json.loads((out / "selection.json").read_text())
    regimes = sorted(history[-1]["err_per_distance"])
    table = Table(title=f"NRD training ({out})")
    for column in ["epoch", "train loss", "val loss", *[f"{r} err/dist" for r in regimes], "score S"]:
        table.add_column(column, justify="right")
    for h in history:
        mark = " *" if h["epoch"] == selection["selected_epoch"] else ""
        errs = [f"{100 * next(iter(h['err_per_distance'][r].values())):.2f} %" for r in regimes]
        table.add_row(
            f"{h['epoch'] + 1}{mark}",
            f"{h['train_loss']:.4f}",
            f"{h['val_loss']:.4f}",
            *errs,
            f"{h['score']:.4f}",
        )
    console.print(table)
    console.print(f"selected epoch {selection['selected_epoch'] + 1} (rollout score); best one-step epoch "
                  f"{selection['best_one_step_epoch'] + 1}")  # fmt: skip
    path = training_curves(
        history, selection["selected_epoch"], selection["best_one_step_epoch"], out / "training.png"
    )
    console.print(f"wrote {path}", highlight=False)


@handles_errors
def evaluate_command(
    spec: SpecPath,
    profile: ProfileOpt = None,
    override: OverrideOpt = None,
    runs_dir: RunsOpt = Path("runs"),
    checkpoint: Annotated[Path | None, typer.Option(help="A checkpoint; default: the selected one.")] = None,
    data: Annotated[
        list[Path] | None,
        typer.Option(
            "--data",
            help="Also evaluate on this dataset.zarr (e.g. a refine round's slice: the policy's own "
            "simulator episodes); repeatable.",
        ),
    ] = None,
    split: Annotated[
        str, typer.Option(help="With --data: the episodes evaluated, train, val or all.")
    ] = "all",
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Write every table's numbers here (JSON).")
    ] = None,
) -> None:
    """Evaluate a trained NRD: one-step error and open-loop err/dist per regime and horizon."""
    if split not in ("train", "val", "all"):
        raise typer.BadParameter(f"--split must be train, val or all, not '{split}'")
    report(load_spec(spec, profile, override or []), runs_dir, checkpoint, data or [], split, json_path)


def report(
    resolved: AbstractionSpec,
    runs_dir: Path,
    checkpoint: Path | None,
    data: list[Path] | None = None,
    split: str = "all",
    json_path: Path | None = None,
) -> None:
    """Print the level-1 and level-2 table of a checkpoint on the spec's evaluation episodes (and on
    the episodes of every dataset in `data`) and write the rollout PNG."""
    from abstractor.data.reader import open_dataset
    from abstractor.dynamics.checkpoint import load_model
    from abstractor.dynamics.ensemble import Ensemble
    from abstractor.dynamics.evaluate import (
        dataset_episodes,
        evaluate_rollouts,
        one_step_derived_rmse,
        one_step_errors,
        trajectory_plugin,
    )
    from abstractor.dynamics.train import selected_checkpoint, train_dir
    from abstractor.errors import UsageError
    from abstractor.refine import calibration
    from abstractor.report.plots import rollout_figure
    from abstractor.stages import ensure_prepared

    out = train_dir(resolved, runs_dir)
    if checkpoint is None and resolved.model is not None:
        selected_checkpoint(out)  # fails fast, before any collection, when nothing was trained
    prep = ensure_prepared(resolved, runs_dir, out if (out / "normalization.json").is_file() else None)
    path = checkpoint or selected_checkpoint(out)
    model, meta = load_model(path, prep.meta)
    sources: list[tuple[str, dict, Any]] = [
        ("the spec's evaluation episodes", dict(prep.eval_episodes), prep.dataset)
    ]
    for extra in data or []:
        dataset = open_dataset(extra)
        names = set(dataset.catalog.names) | set(dataset.command_names)
        missing = [
            s for s in (*meta.projection.state_signals, *meta.projection.action_signals) if s not in names
        ]
        if missing:
            raise UsageError(f"{extra} lacks the signals {missing} that the NRD {path} reads")
        episodes = dataset_episodes(dataset, meta.projection, None if split == "all" else split)
        if not episodes:
            raise UsageError(f"{extra} has no {split} episodes")
        sources.append((f"{extra} ({split} episodes)", episodes, dataset))
    t = resolved.training
    results: dict[str, dict] = {}
    traces = None
    for label, episodes, dataset in sources:
        one_step = one_step_errors(model, prep.projection, meta.normalization, episodes, prep.weights,
                                   t.loss, t.huber_delta, dt=resolved.sample_dt)  # fmt: skip
        rollouts, run_traces = evaluate_rollouts(
            resolved, model, prep.projection, meta.normalization, episodes
        )
        traces = traces if traces is not None else run_traces
        entry = trajectory_plugin(resolved)[0]
        position = one_step_derived_rmse(resolved, model, prep.projection, meta.normalization, episodes)
        # An ensemble: Spearman of the members' disagreement against the real one-step error.
        rho = calibration(model, meta, dataset, episodes) if isinstance(model, Ensemble) else {}
        table = Table(title=f"evaluation of {path} on {label}")
        table.add_column("regime")
        table.add_column("episodes", justify="right")
        table.add_column("one-step loss", justify="right")
        for horizon in resolved.selection.horizons_s:
            table.add_column(f"err/dist @ {horizon:g} s", justify="right")
            table.add_column(f"traj RMSE @ {horizon:g} s", justify="right")
        if rho:
            table.add_column("Spearman", justify="right")
        rows: dict[str, dict] = {}
        for regime in episodes:
            if regime not in rollouts.err_per_distance:
                continue
            row = [
                regime,
                str(len(episodes[regime].ids)),
                f"{one_step.get(regime, {}).get('loss', float('nan')):.4f}",
            ]
            for horizon in resolved.selection.horizons_s:
                row += [
                    f"{100 * rollouts.err_per_distance[regime][horizon]:.2f} %",
                    f"{rollouts.traj_rmse[regime][horizon]:.2f} m",
                ]
            if rho:
                row.append(f"{rho[regime]:.3f}" if regime in rho else "-")
            table.add_row(*row)
            rows[regime] = {
                "spearman": rho.get(regime),
                "episodes": len(episodes[regime].ids),
                "one_step_loss": one_step.get(regime, {}).get("loss"),
                "one_step_position_rmse": position.get(regime),
                "err_per_distance": {str(h): v for h, v in rollouts.err_per_distance[regime].items()},
                "traj_rmse": {str(h): v for h, v in rollouts.traj_rmse[regime].items()},
            }
        console.print(table)
        if position:  # a line of its own: the table is as wide as 80 columns allow
            console.print(f"one-step {entry} position RMSE (teacher-forced): "
                          + ", ".join(f"{r} {_length(v)}" for r, v in position.items()), highlight=False)  # fmt: skip
        results[label] = rows
        if label == sources[0][0]:
            console.print(f"balanced score S = {rollouts.score:.4f}")
    assert traces is not None  # the spec's own evaluation episodes always come first
    figure = rollout_figure(traces, prep.projection.state_names, out / "rollout.png", ("vx", "wz", "Fz_fl"))
    console.print(f"wrote {figure}", highlight=False)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps({"checkpoint": str(path), "results": results}, indent=2))
        console.print(f"wrote {json_path}", highlight=False)


def _length(metres: float) -> str:
    """A length in mm below 10 cm, else in m."""
    if metres != metres:
        return "-"
    return f"{1000 * metres:.2f} mm" if metres < 0.1 else f"{metres:.3f} m"
