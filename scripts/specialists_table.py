"""The paper's "terrain-conditioned generalist vs specialists" table, in one command.

    .venv/bin/python scripts/specialists_table.py specs/hmmwv.yaml [--profile P] [--runs-dir runs]

Trains (or reuses, by stage key) the spec's generalist, trained on its `training.domain_mix`, and one
specialist per regime of that mix, trained and selected on that regime alone. Every model is then
evaluated on every training regime: one-step loss and open-loop err/dist at the first horizon.
"""

from __future__ import annotations

import argparse
import json

from rich.console import Console
from rich.table import Table

from abstractor.dynamics.checkpoint import load_model
from abstractor.dynamics.evaluate import evaluate_rollouts, one_step_errors
from abstractor.dynamics.train import selected_checkpoint
from abstractor.runs import regime_variants
from abstractor.spec import load_spec
from abstractor.stages import ensure_nrd, ensure_prepared


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec")
    parser.add_argument("--profile", default=None)
    parser.add_argument("--runs-dir", default="runs")
    parser.add_argument("-o", "--override", action="append", default=[])
    args = parser.parse_args()
    console = Console()
    base = load_spec(args.spec, args.profile, args.override)
    variants = regime_variants(base)
    rows = []
    for name, overrides in variants.items():
        spec = load_spec(args.spec, args.profile, [*args.override, *overrides])
        console.print(f"[bold]{name}[/]: training (cached if done before)")
        out = ensure_nrd(spec, args.runs_dir)
        prep = ensure_prepared(spec, args.runs_dir, out)
        model, meta = load_model(selected_checkpoint(out), prep.meta)
        t = spec.training
        one_step = one_step_errors(model, prep.projection, meta.normalization, prep.eval_episodes, prep.weights,
                                   t.loss, t.huber_delta, dt=spec.sample_dt)  # fmt: skip
        report, _ = evaluate_rollouts(spec, model, prep.projection, meta.normalization, prep.eval_episodes)
        horizon = spec.selection.horizons_s[0]
        rows.append((name, {r: one_step[r]["loss"] for r in one_step},
                     {r: report.err_per_distance[r][horizon] for r in report.err_per_distance}))  # fmt: skip
    regimes = sorted(rows[0][1])
    table = Table(
        title=f"generalist vs specialists ({base.name}, err/dist at {base.selection.horizons_s[0]:g} s)"
    )
    table.add_column("model")
    for regime in regimes:
        table.add_column(f"one-step loss {regime}", justify="right")
    for regime in regimes:
        table.add_column(f"err/dist {regime}", justify="right")
    for name, losses, errs in rows:
        table.add_row(
            name, *[f"{losses[r]:.4f}" for r in regimes], *[f"{100 * errs[r]:.2f} %" for r in regimes]
        )
    console.print(table)
    print(json.dumps({name: {"one_step": losses, "err_per_distance": errs} for name, losses, errs in rows}))


if __name__ == "__main__":
    main()
