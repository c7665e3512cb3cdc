"""Rewrite the result blocks of README.md from ``results/`` (and ``results/paper.json``).

    python scripts/results_tables.py [--readme README.md] [--results results] [--check]

A block is the text between ``<!-- results: NAME -->`` and ``<!-- /results: NAME -->``; its content
is generated from the recorded artifacts (``scripts/record_results.py``) with fixed formatting, so
the same artifacts always give the same text. A block whose artifacts are not recorded says which
commands record them. ``--check`` changes nothing: it prints one sentence per block that differs
from what the artifacts give and exits 1 when there is any (CI runs it).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

SPECS = {
    "hmmwv": "specs/hmmwv.yaml",
    "tracked_vehicle": "specs/tracked_vehicle.yaml",
    "arm": "specs/arm.yaml",
}
"""Spec name → the spec file that records it."""

PROFILES = ("default", "paper_rules")
"""The profiles the README reports, in this order."""

REGIME_ORDER = ("flat", "soft", "bumpy", "reach")
"""Regimes in this order first, any other after them, sorted."""

BLOCK = re.compile(
    r"<!-- results: (?P<name>[a-z0-9_-]+) -->\n(?P<body>.*?)<!-- /results: (?P=name) -->", re.S
)

DASH = "—"


# ------------------------------------------------------------------------------------------ loading


class Results:
    """The recorded artifacts under one results directory."""

    def __init__(self, root: Path, profiles: Sequence[str] = PROFILES) -> None:
        self.root, self.profiles = root, tuple(profiles)
        paper = root / "paper.json"
        self.paper: dict[str, Any] = json.loads(paper.read_text()) if paper.is_file() else {}

    def run(self, spec: str, profile: str, name: str) -> dict[str, Any] | None:
        """``<root>/<spec>/<profile>/<name>.json``, or None when it is not recorded."""
        path = self.root / spec / profile / f"{name}.json"
        return json.loads(path.read_text()) if path.is_file() else None

    def bench(self, spec: str) -> dict[str, Any] | None:
        path = self.root / spec / "bench.json"
        return json.loads(path.read_text()) if path.is_file() else None

    def refine(self, spec: str, profile: str) -> dict[int, dict[str, dict[str, Any]]]:
        """PPO seed → {"refine" | "control": the recorded rounds} of `spec`/`profile`'s refine runs."""
        out: dict[int, dict[str, dict[str, Any]]] = {}
        for path in sorted((self.root / spec / "refine" / profile).glob("seed-*/*.json")):
            data = json.loads(path.read_text())
            out.setdefault(int(data["ppo_seed"]), {})[path.stem] = data
        return dict(sorted(out.items()))

    def recorded_runs(self) -> list[tuple[str, str]]:
        """Every (spec, profile) with a ``stages.json``, sorted (the README's specs and profiles first)."""
        found = {(p.parent.parent.name, p.parent.name) for p in self.root.glob("*/*/stages.json")}
        order = list(SPECS)
        return sorted(found, key=lambda sp: (_rank(sp[0], order), _rank(sp[1], self.profiles), sp))


def _rank(value: str, order: Sequence[str]) -> tuple[int, str]:
    return (order.index(value), "") if value in order else (len(order), value)


def regimes(summary: dict[str, Any]) -> list[str]:
    return sorted(summary, key=lambda r: _rank(r, REGIME_ORDER))


def not_recorded(spec: str, profile: str) -> str:
    option = "" if profile == "default" else f" -p {profile}"
    return (
        f"Not recorded yet: run `abstractor run {SPECS[spec]}{option}` then "
        f"`python scripts/record_results.py {SPECS[spec]}{option}`."
    )


# --------------------------------------------------------------------------------------- formatting


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def num(value: Any, digits: int = 3, scale: float = 1.0) -> str:
    return f"{value * scale:.{digits}f}" if _finite(value) else DASH


def big(value: Any) -> str:
    """A rate, rounded to an integer, with thousands separators."""
    return f"{value:,.0f}" if _finite(value) else DASH


def pct(value: Any) -> str:
    return f"{100 * value:.2f} %" if _finite(value) else DASH


def count(value: Any, total: Any = None) -> str:
    if not _finite(value):
        return DASH
    return f"{value:g}" if total is None else f"{value:g}/{total:g}"


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _get(data: dict[str, Any] | None, *path: str) -> Any:
    for key in path:
        if not isinstance(data, dict) or key not in data:
            return None
        data = data[key]
    return data


def _horizon(h: str) -> str:
    return f"{float(h):g} s"


# ------------------------------------------------------------------------------------------- blocks


def _per_profile(
    results: Results, spec: str, name: str, rows_of: Callable[[str, dict[str, Any]], list[list[str]]]
) -> tuple[list[list[str]], list[str]]:
    """Rows from each recorded profile's `name`.json, and a line per profile not recorded."""
    rows, missing = [], []
    for profile in results.profiles:
        data = results.run(spec, profile, name)
        if data is None:
            missing.append(not_recorded(spec, profile))
        else:
            rows += rows_of(profile, data)
    return rows, missing


def paragraphs(lines: Sequence[str]) -> list[str]:
    """`lines` as separate Markdown paragraphs (a blank line between each two)."""
    out: list[str] = []
    for line in lines:
        out += ["", line] if out else [line]
    return out


def _compose(
    header: Sequence[str], rows: list[list[str]], missing: list[str], notes: Sequence[str] = ()
) -> list[str]:
    if not rows:
        return paragraphs(missing)
    return _join(table(header, rows), [*notes, *missing])


def _join(*parts: Sequence[str]) -> list[str]:
    """Tables and paragraphs, a blank line between each two non-empty parts; a part of plain lines is
    one paragraph per line."""
    out: list[str] = []
    for part in parts:
        if not part:
            continue
        block = list(part) if part[0].startswith("|") else paragraphs(part)
        out += ["", *block] if out else block
    return out


def hmmwv_transfer(results: Results) -> list[str]:
    paper = _get(results.paper, "hmmwv", "transfer") or {}

    def rows_of(profile: str, data: dict[str, Any]) -> list[list[str]]:
        summary = _get(data, "batteries", "references", "summary") or {}
        in_nrd = _get(data, "nrd_battery", "summary") or {}
        out = []
        for regime in regimes(summary):
            row = summary[regime]
            radius = row.get("termination_radius_m")
            own = count(row.get("completed"), row.get("references"))
            out.append([
                profile, regime,
                own if radius is None or own == DASH else f"{own} at {radius:g} m",
                count(row.get("completed_paper"), row.get("references")),
                count(_get(paper, "completed", regime), paper.get("references")),
                num(row.get("median_xy_rmse")),
                num(_get(paper, "median_xy_rmse_m", regime)),
                num(_get(in_nrd, regime, "median_xy_rmse")),
            ])  # fmt: skip
        return out

    header = ["profile", "regime", "completed (task's rule)", "completed at 1 m", "paper at 1 m",
              "median XY RMSE (m)", "paper (m)", "same starts in the NRD (m)"]  # fmt: skip
    return _compose(header, *_per_profile(results, "hmmwv", "transfer", rows_of))


def _longest(by_horizon: dict[str, Any] | None) -> Any:
    """The value at the longest horizon of a {horizon: value} mapping."""
    if not by_horizon:
        return None
    return max(by_horizon.items(), key=lambda kv: float(kv[0]))[1]


def _refine_cell(rmse: Any, completed: Any, total: Any) -> str:
    return f"{num(rmse)} ({count(completed, total)})"


def _slice_error(record: dict[str, Any]) -> str:
    held = record.get("held_out") or {}
    before = _get(held, "before", "err_per_distance") or {}
    after = _get(held, "after", "err_per_distance") or {}
    parts = [f"{regime} {pct(_longest(before.get(regime)))} → {pct(_longest(after.get(regime)))}"
             for regime in regimes(before)]  # fmt: skip
    return ", ".join(parts) or DASH


def _mean(values: Sequence[Any]) -> Any:
    return sum(values) / len(values) if values and all(_finite(v) for v in values) else None


def _total(values: Sequence[Any]) -> Any:
    return sum(values) if values and all(_finite(v) for v in values) else None


def hmmwv_refine(results: Results) -> list[str]:
    """Per PPO seed, run (base, refine or control) and round: the first battery's median XY RMSE with
    the references completed at 1 m per regime, the same starts' median XY RMSE inside the policy's own
    NRD (`transfer.nrd_battery`), the slice's held-out err/dist before → after, the wall time; then, for each run and round that two or more seeds recorded, the mean RMSE over the seeds
    (and the references completed at 1 m summed over them)."""
    rows: list[list[str]] = []
    by_round: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    names: list[str] = []
    for profile in results.profiles:
        for seed, recorded in results.refine("hmmwv", profile).items():
            for name in ("refine", "control"):
                for record in (recorded.get(name) or {}).get("rounds", []):
                    if record["round"] == 0 and name == "control" and "refine" in recorded:
                        continue  # the refine run's round 0 is the same base
                    summary: dict[str, Any] = next(iter(record["transfer"].values()), {})
                    names = names or regimes(summary)
                    run = "base" if record["round"] == 0 else name
                    wall = record.get("wall_s")
                    cells = [_refine_cell(_get(summary, r, "median_xy_rmse"), _get(summary, r, "completed_paper"),
                                          _get(summary, r, "references")) for r in names]  # fmt: skip
                    in_nrd: dict[str, Any] = next(iter((record.get("transfer_in_nrd") or {}).values()), {})
                    rows.append([profile, str(seed), run, str(record["round"]), *cells,
                                 " / ".join(num(_get(in_nrd, r, "median_xy_rmse"), 3) for r in names),
                                 _slice_error(record) if record["round"] else DASH,
                                 num(wall.get("total_s") if isinstance(wall, dict) else None, 1, 1 / 60)])  # fmt: skip
                    by_round.setdefault((profile, run, record["round"]), []).append(summary)
    if not rows:
        return [
            "Not recorded yet: run `abstractor refine specs/hmmwv.yaml` and `abstractor refine "
            "specs/hmmwv.yaml --control`, then `python scripts/record_results.py specs/hmmwv.yaml --refine`."
        ]
    for (profile, run, r), summaries in by_round.items():
        if len(summaries) < 2:
            continue
        cells = [_refine_cell(_mean([_get(s, n, "median_xy_rmse") for s in summaries]),
                              _total([_get(s, n, "completed_paper") for s in summaries]),
                              _total([_get(s, n, "references") for s in summaries])) for n in names]  # fmt: skip
        rows.append([profile, f"mean of {len(summaries)}", run, str(r), *cells, DASH, DASH, DASH])
    header = ["profile", "PPO seed", "run", "round", *(f"{r}: median XY RMSE (m) (completed at 1 m)" for r in names),
              f"in the policy's NRD: median XY RMSE (m), {' / '.join(names)}",
              "slice err/dist, held out: before → after", "wall (min)"]  # fmt: skip
    return table(header, rows)


def _nrd_rows(
    results: Results, spec: str, paper_value: Callable[[str, str], tuple[str, ...]], columns: int
) -> tuple[list[list[str]], list[str]]:
    """One row per regime and horizon of each distinct NRD (profiles sharing a train key share a row)."""
    groups: dict[str, tuple[list[str], dict[str, Any]]] = {}
    missing = []
    for profile in results.profiles:
        data = results.run(spec, profile, "nrd")
        if data is None:
            missing.append(not_recorded(spec, profile))
            continue
        key = _get(data, "provenance", "keys", "train") or profile
        groups.setdefault(key, ([], data))[0].append(profile)
    rows = []
    for profiles, data in groups.values():
        selected = data.get("selected") or {}
        epoch = f"{selected.get('epoch', -1) + 1}/{len(data.get('epochs') or [])}"
        errs, rmses = selected.get("err_per_distance") or {}, selected.get("traj_rmse") or {}
        for regime in regimes(errs):
            for h in sorted(errs[regime], key=float):
                values = (pct(errs[regime][h]), num(_get(rmses, regime, h)))
                rows.append(
                    [", ".join(profiles), epoch, regime, _horizon(h), *values, *paper_value(regime, h)]
                )
    assert all(len(r) == columns for r in rows)
    return rows, missing


def _paper_at(paper: dict[str, Any], regime: str | None, h: str, key: str, fmt: Callable[[Any], str]) -> str:
    if not _finite(paper.get("horizon_s")) or abs(float(h) - paper["horizon_s"]) > 1e-9:
        return DASH
    value = paper.get(key)
    return fmt(value.get(regime) if isinstance(value, dict) else value)


def hmmwv_nrd(results: Results) -> list[str]:
    paper = _get(results.paper, "hmmwv", "nrd") or {}
    header = [
        "profiles",
        "selected epoch",
        "regime",
        "horizon",
        "err/dist",
        "position RMSE (m)",
        "paper err/dist",
    ]
    rows, missing = _nrd_rows(
        results, "hmmwv", lambda r, h: (_paper_at(paper, r, h, "err_per_distance", pct),), 7
    )
    return _compose(header, rows, missing)


def tracked_nrd(results: Results) -> list[str]:
    paper = _get(results.paper, "tracked_vehicle", "nrd") or {}
    header = ["profiles", "selected epoch", "regime", "horizon", "err/dist", "position RMSE (m)",
              "paper err/dist", "paper RMSE (m)"]  # fmt: skip
    rows, missing = _nrd_rows(
        results, "tracked_vehicle",
        lambda r, h: (_paper_at(paper, None, h, "err_per_distance", pct), _paper_at(paper, None, h, "traj_rmse_m", num)),
        8,
    )  # fmt: skip
    note = "err/dist divides by a different path length here than in the paper; compare the metres."
    return _compose(header, rows, missing, [note] if rows else [])


def arm_nrd(results: Results) -> list[str]:
    paper = _get(results.paper, "arm", "nrd") or {}
    drift = paper.get("err_per_distance") or {}

    def at(regime: str, h: str) -> tuple[str]:
        match = [v for k, v in drift.items() if abs(float(k) - float(h)) < 1e-9]
        return (pct(match[0]) if match else DASH,)

    header = [
        "profiles",
        "selected epoch",
        "regime",
        "horizon",
        "ee drift err/dist",
        "ee RMSE (m)",
        "paper err/dist",
    ]
    rows, missing = _nrd_rows(results, "arm", at, 7)
    if not rows:  # no full run recorded: the NRD's own evaluation, when it is
        rows = _evaluate_rows(results, "arm", at)
    return _compose(header, rows, missing, one_step_lines(results, "arm", paper.get("one_step_ee_rmse_m")))


def _evaluate_rows(
    results: Results, spec: str, paper_value: Callable[[str, str], tuple[str, ...]]
) -> list[list[str]]:
    """Rows like `_nrd_rows`' from ``evaluate.json`` (`record_results.py --evaluate`): the selected
    checkpoint on the spec's evaluation episodes."""
    rows = []
    for profile in results.profiles:
        data = results.run(spec, profile, "evaluate") or {}
        own: dict[str, Any] = next(iter((data.get("results") or {}).values()), {})
        match = re.search(r"epoch-(\d+)", str(data.get("checkpoint", "")))
        epoch = f"{int(match[1]) + 1} (evaluated)" if match else DASH
        for regime in regimes(own):
            errs, rmses = own[regime].get("err_per_distance") or {}, own[regime].get("traj_rmse") or {}
            for h in sorted(errs, key=float):
                rows.append(
                    [
                        profile,
                        epoch,
                        regime,
                        _horizon(h),
                        pct(errs[h]),
                        num(rmses.get(h)),
                        *paper_value(regime, h),
                    ]
                )
    return rows


def one_step_lines(results: Results, spec: str, paper_m: float | None = None) -> list[str]:
    """Per recorded profile, the teacher-forced one-step position RMSE of `abstractor evaluate` (mm)."""
    lines = []
    for profile in results.profiles:
        data = results.run(spec, profile, "evaluate")
        own: dict[str, Any] = next(
            iter(((data or {}).get("results") or {}).values()), {}
        )  # the spec's own evaluation episodes
        values = {
            r: row["one_step_position_rmse"]
            for r, row in own.items()
            if _finite(row.get("one_step_position_rmse"))
        }
        if values:
            shown = ", ".join(f"{r} {1000 * v:.2f} mm" for r, v in values.items())
            paper = f" (paper: {1000 * paper_m:.1f} mm)" if paper_m is not None and _finite(paper_m) else ""
            lines.append(
                f"One-step end-effector RMSE, teacher-forced on the spec's evaluation episodes ({profile}): {shown}{paper}."
            )
    return lines


def tracked_transfer(results: Results) -> list[str]:
    paper = _get(results.paper, "tracked_vehicle", "transfer") or {}
    paper8 = _get(results.paper, "tracked_vehicle", "figure8") or {}

    def goal_rows(profile: str, data: dict[str, Any]) -> list[list[str]]:
        summary = _get(data, "batteries", "goals", "summary") or {}
        out = []
        for regime in regimes(summary):
            row, n = summary[regime], summary[regime].get("goals")
            out.append([
                profile, regime, count(row.get("successes"), n), count(row.get("successes_paper"), n),
                count(row.get("successes_stop"), n), count(row.get("within_0.3m"), n),
                num(row.get("median_closest_approach")), num(row.get("median_time_to_success"), 1),
                num(row.get("median_time_to_success_paper"), 1), num(row.get("median_path_efficiency")),
            ])  # fmt: skip
        return out

    header = ["profile", "regime", "successes (task's rule)", "within 0.75 m, any speed",
              "within 0.75 m, below 1 m/s", "within 0.3 m", "median closest approach (m)",
              "median time to success (s)", "same, paper's rule (s)", "median path efficiency"]  # fmt: skip
    rows, missing = _per_profile(results, "tracked_vehicle", "transfer", goal_rows)
    if rows:
        rows.append([
            "paper (Chrono)", DASH, DASH, count(paper.get("successes"), paper.get("goals")), DASH, DASH,
            num(paper.get("median_closest_approach_m")), DASH, num(paper.get("median_time_to_success_s"), 1),
            num(paper.get("median_path_efficiency")),
        ])  # fmt: skip

    def figure_rows(profile: str, data: dict[str, Any]) -> list[list[str]]:
        out = []
        for battery in ("figure8", "figure8_paper"):
            summary = _get(data, "batteries", battery, "summary") or {}
            for regime in regimes(summary):
                row = summary[regime]
                x, y = row.get("course_x_m"), row.get("course_y_m")
                extent = f"±{x:g} × ±{y:g} m" if _finite(x) and _finite(y) else DASH
                out.append([profile, f"`{battery}`", extent, count(row.get("waypoints"), 8),
                            count(row.get("waypoints_paper"), 8), num(row.get("median_final_distance"))])  # fmt: skip
        return out

    figure, _ = _per_profile(results, "tracked_vehicle", "transfer", figure_rows)
    if figure:
        extent = paper8.get("extent_m")
        figure.append(["paper (Chrono)", DASH, f"±{extent:g} m" if _finite(extent) else DASH, DASH,
                       count(paper8.get("reached"), paper8.get("waypoints")), DASH])  # fmt: skip
    if not rows and not figure:
        return paragraphs(missing)
    figure_header = ["profile", "figure-8 battery", "extent", "waypoints (task's rule)", "waypoints (paper's rule)",
                     "final distance (m)"]  # fmt: skip
    return _join(table(header, rows) if rows else [], table(figure_header, figure) if figure else [], missing)


def arm_transfer(results: Results) -> list[str]:
    paper = _get(results.paper, "arm", "transfer") or {}

    def rows_of(profile: str, data: dict[str, Any]) -> list[list[str]]:
        batteries = data.get("batteries") or {}
        out = []
        for battery in sorted(batteries, key=lambda b: (b != "goals", b)):
            rule = _get(batteries[battery], "shield", "params", "fallback") or DASH
            summary = batteries[battery].get("summary") or {}
            for regime in regimes(summary):
                row = summary[regime]
                out.append([
                    profile, f"`{battery}`", f"`{rule}`", count(row.get("successes"), row.get("goals")),
                    count(row.get("contacts")), count(row.get("limit_violations")),
                    num(row.get("median_final_distance"), 1, 100), num(row.get("median_time_to_success_s"), 2),
                ])  # fmt: skip
        return out

    header = ["profile", "battery", "shield fallback", "within 0.05 m", "contacts", "limit violations",
              "median final distance (cm)", "median time to success (s)"]  # fmt: skip
    rows, missing = _per_profile(results, "arm", "transfer", rows_of)
    if rows:
        rows.append([
            "paper (Chrono)", DASH, f"`{paper.get('shield_fallback', DASH)}`",
            count(paper.get("successes"), paper.get("goals")), count(paper.get("contacts")),
            count(paper.get("limit_violations")), num(paper.get("median_final_distance_m"), 1, 100),
            num(paper.get("median_time_to_success_s"), 2),
        ])  # fmt: skip
    return _compose(header, rows, missing)


def throughput(results: Results) -> list[str]:
    paper = _get(results.paper, "throughput") or {}
    nrd_rows, pass_rows, sim_rows, members_rows, missing = [], [], [], [], []
    for spec in SPECS:
        bench = results.bench(spec)
        if bench is None:
            missing.append(
                f"Not recorded yet: run `abstractor bench {SPECS[spec]} --json bench-{spec}.json` then "
                f"`python scripts/record_results.py {SPECS[spec]} --bench bench-{spec}.json`."
            )
            continue
        env = bench.get("env") or {}
        nrd_rows.append([
            spec, str(_get(bench, "provenance", "profile") or DASH), f"{bench.get('device')}, {bench.get('threads')} threads",
            num(bench.get("matmul_peak_flops"), 0, 1e-9), count(env.get("num_envs")),
            "streaming" if env.get("streaming") else "recompute" if env else DASH,
            big(env.get("dynamics_steps_per_s")),
            big(_get(paper, "nrd_dynamics_steps_per_s", spec)),
            count(_get(paper, "nrd_envs", spec)),
        ])  # fmt: skip
        members = bench.get("ensemble") or {}
        if members:
            members_rows.append([
                spec, count(members.get("members")), count(_get(members, "single", "num_envs")),
                big(_get(members, "single", "dynamics_steps_per_s")), big(_get(members, "ensemble", "dynamics_steps_per_s")),
                num(members.get("ratio")), num(members.get("ratio_to_ideal"), 2),
            ])  # fmt: skip
        modes = {(r.get("context"), r.get("batch"), r.get("mode")): r for r in bench.get("passes") or []}
        for context, batch in sorted({(c, b) for c, b, _ in modes}):
            stream, recompute = (
                modes.get((context, batch, "stream")),
                modes.get((context, batch, "recompute")),
            )
            ratio = (stream or {}).get("passes_per_s", math.nan) / (recompute or {}).get(
                "passes_per_s", math.nan
            )
            pass_rows.append([
                spec, count(context), count(batch), big(_get(stream, "passes_per_s")),
                big(_get(recompute, "passes_per_s")), num(ratio, 1), pct(_get(stream, "fraction_of_peak")),
            ])  # fmt: skip
        for regime, b in sorted(
            (bench.get("backend") or {}).items(), key=lambda kv: _rank(kv[0], REGIME_ORDER)
        ):
            sim_rows.append([
                spec, regime, big(b.get("steps_per_s")), num(b.get("real_time_factor")),
                num(_get(bench, "nrd_over_backend", regime), 1),
                big(_get(paper, "simulator_steps_per_s", spec, regime)),
                num(_get(paper, "simulator_real_time_factor", spec, regime), 3),
            ])  # fmt: skip
    if not nrd_rows:
        return paragraphs(missing)
    nrd = table(["spec", "profile", "device", "matmul peak (GFLOP/s)", "envs", "NRD mode", "NRD dynamics steps/s",
                 "paper (RTX 4090)", "paper envs"], nrd_rows)  # fmt: skip
    sim = table(["spec", "regime", "backend steps/s", "real-time factor", "NRD / backend",
                 "paper Chrono steps/s", "paper real-time factor"], sim_rows) if sim_rows else []  # fmt: skip
    passes = table(["spec", "context", "batch", "streaming passes/s", "recompute passes/s", "speed-up",
                    "streaming % of matmul peak"], pass_rows) if pass_rows else []  # fmt: skip
    ensemble = table(["spec", "ensemble members", "envs", "one model: NRD dynamics steps/s",
                      "ensemble: NRD dynamics steps/s", "ensemble / one model", "× the ideal 1/members"],
                     members_rows) if members_rows else []  # fmt: skip
    return _join(nrd, passes, sim, ensemble, missing)


def stage_times(results: Results) -> list[str]:
    stages = ("collect", "train + select", "learn", "transfer")
    rows = []
    for spec, profile in results.recorded_runs():
        times = (results.run(spec, profile, "stages") or {}).get("times_s") or {}
        learn = results.run(spec, profile, "learn") or {}
        total = sum(v for v in times.values() if _finite(v)) if times else None
        rows.append([spec, profile, *(num(times.get(s), 1, 1 / 60) for s in stages), num(total, 1, 1 / 60),
                     count(learn.get("iterations")), pct(learn.get("diverged_fraction"))])  # fmt: skip
    if not rows:
        return [not_recorded("hmmwv", "default")]
    header = ["spec", "profile", *(f"{s} (min)" for s in stages), "total (min)", "PPO iterations",
              "diverged NRD steps"]  # fmt: skip
    return table(header, rows)


PROBE_ROWS = 5
"""Probes shown per recorded ranking, worst first."""


def _presses(probe: dict[str, Any], *names: str) -> bool:
    command = probe.get("command") or {}
    return all(_finite(command.get(n)) and command[n] != 0 for n in names)


def hmmwv_probe(results: Results) -> list[str]:
    """Per profile with a recorded ``probe.json``: its worst probes (the NRD's position error after the
    held command, the simulator's distance, their ratio, the ensemble's disagreement), then the rank of
    the worst probe pressing throttle and braking together from each start. Every recorded profile is
    shown (a probe's profile, e.g. ``no_pedal_mix``, need not be one of the README's), `results.profiles`
    first."""
    rows: list[list[str]] = []
    notes: list[str] = []
    found = sorted(path.parent.name for path in (results.root / "hmmwv").glob("*/probe.json"))
    for profile in sorted(found, key=lambda name: _rank(name, results.profiles)):
        data = results.run("hmmwv", profile, "probe") or {}
        probes = data.get("probes") or []
        for probe in probes[:PROBE_ROWS]:
            rows.append([profile, str(probe.get("rank")), str(probe.get("regime")), str(probe.get("start")),
                         str(probe.get("label")), num(probe.get("position_error"), 2), num(probe.get("distance"), 2),
                         pct(probe.get("err_per_distance")), num(probe.get("disagreement"))])  # fmt: skip
        worst: dict[str, dict[str, Any]] = {}
        for probe in probes:
            if _presses(probe, "throttle", "braking"):
                worst.setdefault(probe.get("start"), probe)
        if worst:
            notes.append(f"`{profile}` ({len(probes)} probes held {num(data.get('seconds'), 1)} s): the worst pressing "
                         "throttle and braking together " + "; ".join(
                             f"from {start}: rank {p.get('rank')} ({p.get('regime')}, {p.get('label')}: "
                             f"{num(p.get('position_error'), 2)} m off after {num(p.get('distance'), 2)} m)"
                             for start, p in worst.items()) + ".")  # fmt: skip
    if not rows:
        return [
            f"Not recorded yet: run `abstractor probe {SPECS['hmmwv']} -p no_pedal_mix` then "
            f"`python scripts/record_results.py {SPECS['hmmwv']} -p no_pedal_mix --probe`."
        ]
    header = ["profile", "rank", "regime", "start", "held command", "NRD position error (m)",
              "simulator distance (m)", "err/dist", "disagreement"]  # fmt: skip
    return _join(table(header, rows), notes)


BLOCKS: dict[str, Callable[[Results], list[str]]] = {
    "hmmwv-transfer": hmmwv_transfer,
    "hmmwv-nrd": hmmwv_nrd,
    "tracked-transfer": tracked_transfer,
    "tracked-nrd": tracked_nrd,
    "arm-transfer": arm_transfer,
    "arm-nrd": arm_nrd,
    "hmmwv-refine": hmmwv_refine,
    "hmmwv-probe": hmmwv_probe,
    "throughput": throughput,
    "stage-times": stage_times,
}


# ------------------------------------------------------------------------------------------ rewrite


def render(name: str, results: Results) -> str:
    """The body of block `name` (each line ends with a newline)."""
    return "".join(line + "\n" for line in BLOCKS[name](results))


def rewrite(text: str, results: Results) -> tuple[str, list[str], list[str]]:
    """`text` with every block regenerated; the names of the blocks that changed, and unknown names."""
    changed, unknown = [], []

    def replace(match: re.Match[str]) -> str:
        name = match["name"]
        if name not in BLOCKS:
            unknown.append(name)
            return match[0]
        body = render(name, results)
        if body != match["body"]:
            changed.append(name)
        return f"<!-- results: {name} -->\n{body}<!-- /results: {name} -->"

    return BLOCK.sub(replace, text), changed, unknown


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--readme", type=Path, default=Path("README.md"), help="the file with the blocks")
    parser.add_argument("--results", type=Path, default=Path("results"), help="the recorded results")
    parser.add_argument("--profiles", default=",".join(PROFILES), help="comma-separated profiles to report")
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 when a block differs")
    args = parser.parse_args(argv)
    if not args.readme.is_file():
        print(f"results_tables: {args.readme} does not exist", file=sys.stderr)
        return 1
    text = args.readme.read_text()
    profiles = [p for p in args.profiles.split(",") if p]
    new, changed, unknown = rewrite(text, Results(args.results, profiles))
    for name in unknown:
        print(f"{args.readme} block '{name}' is not a known block ({', '.join(BLOCKS)})", file=sys.stderr)
    if args.check:
        fix = "scripts/results_tables.py" + "".join(
            f" {flag} {value}" for flag, value, default in
            (("--readme", args.readme, "README.md"), ("--results", args.results, "results"),
             ("--profiles", args.profiles, ",".join(PROFILES)))
            if str(value) != default
        )  # fmt: skip
        for name in changed:
            print(f"{args.readme} block '{name}' differs from what {args.results}/ gives; run {fix}")
        return 1 if changed or unknown else 0
    if new != text:
        args.readme.write_text(new)
    print(
        f"{args.readme}: {len(changed)} of {len(BLOCK.findall(text))} blocks rewritten from {args.results}/"
    )
    return 1 if unknown else 0


if __name__ == "__main__":
    sys.exit(main())
