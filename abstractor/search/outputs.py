"""What a search writes: the best spec as YAML, the trial table (CSV/JSON), the deletion table, the report."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import yaml

from abstractor.report.html import table_html, write_report
from abstractor.search.hierarchy import transfer_spread, transfer_text
from abstractor.search.results import TrialRow
from abstractor.search.space import SearchSpace, SpecSource


def _atomic_text(path: Path, text: str) -> Path:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")  # concurrent workers write the same files
    tmp.write_text(text)
    tmp.replace(path)
    return path


def _clean(value: Any) -> Any:
    """JSON-safe: non-finite floats become None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def write_json(path: Path, data: Any) -> Path:
    return _atomic_text(path, json.dumps(_clean(data), indent=2))


def write_best_spec(source: SpecSource, space: SearchSpace, best: TrialRow, study: str, path: Path) -> Path:
    """The best candidate as a full, self-contained spec (the spec's own training, no profiles, no search)."""
    overrides = space.overrides(best.params)
    spec = source.load(overrides)
    data = spec.model_dump(mode="json", exclude={"extends", "profiles", "search"})
    budget = space.search.training
    header = [
        f"# Best candidate of abstractor search study '{study}' (trial {best.number}): {best.label}.",
        f"# Open-loop score S {best.score:.4g}, state dim {best.state_dim}, level {best.level} reached"
        + (f", transfer {best.transfer['column']} {transfer_text(best.transfer)}." if best.transfer else "."),
        f"# From {source.path}" + (f" -p {source.profile}" if source.profile else "")
        + "".join(f" -o '{o}'" for o in (*source.overrides, *overrides)) + ".",
    ]  # fmt: skip
    if budget:
        header.append(
            f"# Trials trained with search.training {json.dumps(budget)}; this spec keeps its own training."
        )
    header.append("# `abstractor run` on this file trains it and learns and transfers its policy.")
    text = "\n".join(header) + "\n" + yaml.safe_dump(data, sort_keys=False, width=110)
    return _atomic_text(path, text)


def write_trials_csv(rows: list[TrialRow], regimes: list[str], path: Path) -> Path:
    columns = ["number", "state", "front", "level", "candidate", "state_dim", "step_flops", "score",
               *[f"err_per_distance_{r}" for r in regimes], "one_step_loss", "transfer", "transfer_spread", "gate", "error"]  # fmt: skip
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for r in rows:
            spread = transfer_spread(r.transfer)
            writer.writerow([r.number, r.state, r.front, r.level, r.label, r.state_dim, r.step_flops, r.score,
                             *[r.err_per_distance.get(g, "") for g in regimes], r.one_step_loss,
                             r.transfer["value"] if r.transfer else "", "" if spread is None else spread,
                             r.gate, r.error])  # fmt: skip
    tmp.replace(path)
    return path


def percent(value: float) -> str:
    return f"{100 * value:.2f} %" if math.isfinite(value) else "—"


def change(value: float) -> str:
    return f"{100 * value:+.0f} %" if math.isfinite(value) else ""


def write_html(out: Path, title: str, rows: list[TrialRow], regimes: list[str], deletion: list[dict[str, Any]],
               figures: list[Path]) -> Path:  # fmt: skip
    ranking = [
        {"trial": r.number, "state": r.state, "front": r.front or "", "level": r.level if r.level is not None else "",
         "candidate": r.label, "state dim": r.state_dim or "", "MFLOP/step": r.step_flops / 1e6, "S": r.score,
         **{f"{g} err/dist": percent(r.err_per_distance.get(g, math.nan)) for g in regimes},
         "transfer": transfer_text(r.transfer), "gate / error": r.error or r.gate}
        for r in rows
    ]  # fmt: skip
    columns = list(ranking[0]) if ranking else []
    deletion_table = [
        {"deleted": d["deleted"] or "(best)", "candidate": d["candidate"], "state dim": d["state_dim"],
         "S": f"{d['metrics']['score']:.4g} {change(d['change'].get('score', math.nan))}",
         **{f"{g} err/dist": f"{percent(d['metrics'].get(f'err_per_distance.{g}', math.nan))} "
                             f"{change(d['change'].get(f'err_per_distance.{g}', math.nan))}" for g in regimes},
         "error": d["error"]}
        for d in deletion
    ]  # fmt: skip
    sections: list[tuple[str, str, list[Path]]] = [
        ("Ranking (Pareto front first)", table_html(ranking, columns), [])
    ]
    if deletion_table:
        sections.append(
            ("Deletion tests of the best candidate", table_html(deletion_table, list(deletion_table[0])), [])
        )
    sections.append(("Figures", "", figures))
    return write_report(out, title, sections)
