"""The paper's 3 × 3 transfer table in one command: the generalist policy and one specialist policy per
training regime (each trained in its own NRD, trained on that regime alone) × every regime in the simulator.

    .venv/bin/python scripts/policy_table.py specs/hmmwv.yaml [--profile P] [--runs-dir runs]

Every stage is cached by its spec-section key, so models and policies that exist are reused.
"""

from __future__ import annotations

import argparse
import json

from rich.console import Console
from rich.table import Table

from abstractor.runs import regime_variants
from abstractor.spec import load_spec
from abstractor.stages import ensure_transfer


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
    summaries = {}
    for name, overrides in variants.items():
        spec = load_spec(args.spec, args.profile, [*args.override, *overrides])
        console.print(f"[bold]{name}[/]: NRD, policy and transfer (cached stages are reused)")
        path = ensure_transfer(spec, args.runs_dir)  # reused when done
        summaries[name] = json.loads(path.read_text())["summary"]
    regimes = list(next(iter(summaries.values())))
    table = Table(title=f"median XY RMSE in the simulator (completed/references), {base.name}")
    table.add_column("policy")
    for regime in regimes:
        table.add_column(regime, justify="right")
    for name, summary in summaries.items():
        best = {r: min(s[r]["median_xy_rmse"] for s in summaries.values()) for r in regimes}
        cells = []
        for r in regimes:
            s = summary[r]
            mark = " *" if s["median_xy_rmse"] == best[r] else ""
            cells.append(f"{s['median_xy_rmse']:.3f} m ({s['completed']}/{s['references']}){mark}")
        table.add_row(name, *cells)
    console.print(table)
    console.print("* lowest median on that terrain")
    print(json.dumps(summaries))


if __name__ == "__main__":
    main()
