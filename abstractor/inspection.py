"""What a dataset, a stage directory and a run folder say: the logic of `abstractor inspect` (nothing
here prints; `abstractor.inventory` finds the stage directories).
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from abstractor.errors import UsageError
from abstractor.inventory import (
    RECORDINGS,
    StageDir,
    _finite,
    _read_json,
    disk_usage,
    folder_dirs,
    human_size,
    parse_stage,
)

PRESSED = 0.1
"""A command is pressed where it is more than this fraction of its range away from its default."""

HISTOGRAM_BINS = 40
"""Bins of each signal's histogram in `dataset_figures`."""


def classify(path: Path) -> str:
    """What `path` is: "dataset" (a ``dataset.zarr`` or a directory holding one), "stage" (a stage
    directory or ``recordings/``) or "run" (a spec's run folder, ``<runs>/<name>/``).

    Raises:
        UsageError: it is none of them.
    """
    if not path.exists():
        raise UsageError(f"{path} does not exist")
    if path.is_dir():
        if path.suffix == ".zarr" or (path / "zarr.json").is_file() or (path / "dataset.zarr").is_dir():
            return "dataset"
        if path.name == RECORDINGS or parse_stage(path.name) is not None:
            return "stage"
        if any(child.is_dir() and parse_stage(child.name) is not None for child in path.iterdir()):
            return "run"
    raise UsageError(
        f"{path} is neither a dataset, a stage directory (<stage>-<key>/) nor a spec's run folder "
        "(runs/<name>/); `abstractor runs list` lists a whole runs directory"
    )


@dataclass
class DatasetSummary:
    """What `inspect_dataset` found in a dataset.

    Attributes:
        path: The ``dataset.zarr``.
        collection_key: The key it was collected under.
        sample_dt: Seconds between samples.
        episodes: regime -> split -> episodes.
        held_out: regime -> held out of training (None when the dataset does not say).
        durations: regime -> {"min", "mean", "max"} seconds from an episode's first sample to its last.
        signals: catalog signal -> {"unit", "kind", "min", "max", "mean"} over every sample.
        commands: command -> {"min", "max", "mean"} of the commands applied, over every sample.
        families: family -> regime -> episodes.
        terminated: regime -> episodes the backend ended early.
        discarded: regime -> reason -> attempts discarded by the collection; None when the dataset
            records none of its own (a refine slice carries its base's attributes).
        ranges: command -> {"range": [low, high], "default": value}: its bounds (the recorded extremes
            where it has none) and its default (`default_commands`).
        pressed: command -> fraction of the samples where it is pressed (`PRESSED`).
        pairs: "a + b" -> fraction of the samples where both are pressed, for every pair of commands.
        coverage: command -> every recorded value (for the figures; not in `to_json`).
    """

    path: Path
    collection_key: str
    sample_dt: float
    episodes: dict[str, dict[str, int]]
    held_out: dict[str, bool | None]
    durations: dict[str, dict[str, float]]
    signals: dict[str, dict[str, Any]]
    commands: dict[str, dict[str, float]]
    families: dict[str, dict[str, int]]
    terminated: dict[str, int]
    discarded: dict[str, dict[str, int]] | None
    ranges: dict[str, dict[str, Any]]
    pressed: dict[str, float]
    pairs: dict[str, float]
    coverage: dict[str, np.ndarray] = field(repr=False, default_factory=dict)

    @property
    def samples(self) -> int:
        """Samples over every episode."""
        return len(next(iter(self.coverage.values()), ()))

    def to_json(self) -> dict[str, Any]:
        return _finite({
            "kind": "dataset", "path": str(self.path), "collection_key": self.collection_key,
            "sample_dt": self.sample_dt, "samples": self.samples, "episodes": self.episodes,
            "held_out": self.held_out, "durations_s": self.durations, "signals": self.signals,
            "commands": self.commands, "families": self.families, "terminated": self.terminated,
            "discarded": self.discarded, "pressed_fraction": PRESSED, "command_ranges": self.ranges,
            "pressed": self.pressed, "pairs_pressed": self.pairs,
        })  # fmt: skip


def dataset_path_of(path: Path) -> Path:
    """The ``dataset.zarr`` that `path` is or holds."""
    return path / "dataset.zarr" if (path / "dataset.zarr").is_dir() else path


def _stats(low: np.ndarray, high: np.ndarray, total: np.ndarray, count: np.ndarray) -> list[dict[str, float]]:
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
    return [{"min": float(a), "max": float(b), "mean": float(m)} if n else {"min": math.nan, "max": math.nan,
             "mean": math.nan} for a, b, m, n in zip(low, high, mean, count, strict=True)]  # fmt: skip


def inspect_dataset(path: Path, progress: Callable[[int, int], None] | None = None) -> DatasetSummary:
    """Episodes, durations, signal ranges, families, discarded attempts and command-pair coverage.

    Args:
        path: A ``dataset.zarr`` or a directory holding one (``data-<key>/``, a refine round's ``slice/``).
        progress: Told (episodes read, episodes) as the episodes are read.

    Raises:
        UsageError: it is not a complete abstractor dataset.
    """
    from abstractor.data.reader import open_dataset
    from abstractor.env.backend_provider import default_commands
    from abstractor.probe import action_coverage

    dataset = open_dataset(dataset_path_of(path))
    n_signals, n_commands = len(dataset.catalog), len(dataset.command_names)
    acc = {name: (np.full(n, np.inf), np.full(n, -np.inf), np.zeros(n), np.zeros(n, dtype=np.int64))
           for name, n in (("signals", n_signals), ("commands", n_commands))}  # fmt: skip
    rows: list[np.ndarray] = []
    for k, record in enumerate(dataset.episodes):
        arrays = dict(zip(("signals", "commands"), dataset.episode(record.id), strict=True))
        for name, (low, high, total, count) in acc.items():
            values = arrays[name]
            finite = np.isfinite(values)
            np.minimum(low, np.where(finite, values, np.inf).min(axis=0, initial=np.inf), out=low)
            np.maximum(high, np.where(finite, values, -np.inf).max(axis=0, initial=-np.inf), out=high)
            total += np.where(finite, values, 0.0).sum(axis=0)
            count += finite.sum(axis=0)
        rows.append(arrays["commands"])
        if progress is not None:
            progress(k + 1, len(dataset.episodes))
    signal_stats = _stats(*acc["signals"])
    command_stats = _stats(*acc["commands"])
    coverage = action_coverage(rows, dataset.command_names)
    catalog = dataset.catalog.of_kind("command")
    defaults = dict(zip(catalog.names, default_commands(catalog), strict=True))
    bounds = {s.name: s.bounds for s in catalog}
    ranges: dict[str, dict[str, Any]] = {}
    for name, stats in zip(dataset.command_names, command_stats, strict=True):
        span = bounds.get(name)
        if span is None or not all(math.isfinite(v) for v in span) or span[1] <= span[0]:
            lo, hi = stats["min"], stats["max"]  # no usable bounds: the recorded extremes
            span = (-1.0, 1.0) if not math.isfinite(lo) else (lo, hi if hi > lo else lo + 1.0)
        base = defaults.get(name, 0.0)
        ranges[name] = {"range": [float(span[0]), float(span[1])], "default": float(np.clip(base, *span))}
    pressed, pairs = pressed_fractions(coverage, ranges)
    records = dataset.episodes
    regimes = dataset.regimes
    splits = sorted({r.split for r in records})
    declared = {
        r["name"]: r.get("held_out") for r in dataset.attrs.get("regimes", []) if isinstance(r, Mapping)
    }
    durations = {}
    for regime in regimes:
        seconds = np.array([(r.length - 1) * dataset.sample_dt for r in records if r.regime == regime])
        durations[regime] = {
            "min": float(seconds.min()),
            "mean": float(seconds.mean()),
            "max": float(seconds.max()),
        }
    families: dict[str, dict[str, int]] = {}
    for r in records:
        families.setdefault(r.family, {}).setdefault(r.regime, 0)
        families[r.family][r.regime] += 1
    return DatasetSummary(
        path=dataset.path,
        collection_key=dataset.collection_key,
        sample_dt=dataset.sample_dt,
        episodes={g: {s: len(dataset.select(s, g)) for s in splits} for g in regimes},
        held_out={g: declared.get(g) for g in regimes},
        durations=durations,
        signals={s.name: {"unit": s.unit, "kind": s.kind, **v} for s, v in zip(dataset.catalog, signal_stats, strict=True)},
        commands=dict(zip(dataset.command_names, command_stats, strict=True)),
        families={f: dict(sorted(v.items())) for f, v in sorted(families.items())},
        terminated={g: sum(r.terminated for r in records if r.regime == g) for g in regimes},
        discarded=_discarded(dataset.attrs, records),
        ranges=ranges,
        pressed=pressed,
        pairs=pairs,
        coverage=coverage,
    )  # fmt: skip


def _discarded(attrs: Mapping[str, Any], records: Sequence[Any]) -> dict[str, dict[str, int]] | None:
    """The collection's discarded attempts per regime and reason, when the summary is this dataset's own
    (its transition count matches the episodes')."""
    summary = attrs.get("summary")
    if not isinstance(summary, Mapping) or not isinstance(summary.get("discarded"), Mapping):
        return None
    if summary.get("transitions") != sum(r.length - 1 for r in records):
        return None
    return {
        str(g): {str(k): int(v) for k, v in reasons.items()} for g, reasons in summary["discarded"].items()
    }


def pressed_fractions(coverage: Mapping[str, np.ndarray], ranges: Mapping[str, Mapping[str, Any]],
                      fraction: float = PRESSED) -> tuple[dict[str, float], dict[str, float]]:  # fmt: skip
    """How often each command, and each pair of commands together, is pressed.

    A command is pressed at a sample where it is more than `fraction` of its range away from its default.

    Args:
        coverage: Command -> its recorded values (`abstractor.probe.action_coverage`).
        ranges: Command -> {"range": [low, high], "default": value}.

    Returns:
        Command -> fraction of the samples; "a + b" -> fraction of the samples where both are pressed
        (every pair, in `ranges` order). NaN without samples.
    """
    held = {}
    for name, spec in ranges.items():
        low, high = spec["range"]
        held[name] = np.abs(np.asarray(coverage[name]) - spec["default"]) > fraction * (high - low)

    def share(mask: np.ndarray) -> float:
        return float(mask.mean()) if len(mask) else math.nan

    singles = {name: share(mask) for name, mask in held.items()}
    pairs = {f"{a} + {b}": share(held[a] & held[b]) for a, b in itertools.combinations(held, 2)}
    return singles, pairs


def dataset_figures(summary: DatasetSummary, out: Path) -> list[Path]:
    """``coverage.png`` (every pair of commands, as `abstractor probe` draws its data's) and
    ``signals.png`` (a histogram of each catalog signal over every sample) in `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from abstractor.data.reader import open_dataset
    from abstractor.report.probe import action_pairs_figure

    out.mkdir(parents=True, exist_ok=True)
    label = "/".join(summary.path.parts[-3:-1])  # e.g. hmmwv/data-<key>
    title = f"{label}: recorded command pairs, every episode (log counts)"
    paths = [action_pairs_figure(summary.coverage, summary.ranges, title, out / "coverage.png")]
    dataset = open_dataset(summary.path)
    names = list(summary.signals)
    edges = []
    for name in names:
        low, high = summary.signals[name]["min"], summary.signals[name]["max"]
        if not (math.isfinite(low) and math.isfinite(high)):
            low, high = 0.0, 1.0
        edges.append(np.linspace(low, high if high > low else low + 1.0, HISTOGRAM_BINS + 1))
    counts = np.zeros((len(names), HISTOGRAM_BINS), dtype=np.int64)
    for record in dataset.episodes:
        signals, _ = dataset.episode(record.id)
        for j in range(len(names)):
            counts[j] += np.histogram(signals[:, j][np.isfinite(signals[:, j])], bins=edges[j])[0]
    columns = min(6, max(1, len(names)))
    rows = -(-max(1, len(names)) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(2.8 * columns, 2.1 * rows), squeeze=False)
    for ax in axes.flat[len(names) :]:
        ax.set_visible(False)
    for ax, name, count, edge in zip(axes.flat, names, counts, edges, strict=False):
        ax.stairs(count, edge, fill=True, color="#4f81bd")
        unit = summary.signals[name]["unit"]
        ax.set_title(f"{name}" + (f" ({unit})" if unit else ""), fontsize=7)
        ax.set_yticks([])  # counts differ in scale from panel to panel; the shape is what matters
        ax.locator_params(axis="x", nbins=4)
        ax.tick_params(labelsize=6)
    fig.suptitle(f"{label}: every signal over every sample (counts)", fontsize=9)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.03, top=1 - 0.5 / rows, hspace=0.55, wspace=0.12)
    fig.savefig(out / "signals.png", dpi=90, format="png")
    plt.close(fig)
    paths.append(out / "signals.png")
    return paths


def _files(path: Path) -> list[dict[str, Any]]:
    out = []
    for child in sorted(path.iterdir()):
        size, modified = disk_usage(child)
        out.append({"name": child.name + ("/" if child.is_dir() else ""), "size_bytes": size,
                    "size": human_size(size), "modified": modified})  # fmt: skip
    return out


def _last_line(path: Path) -> tuple[int, Any]:
    """(lines, the last line's JSON) of a JSON-lines file; (0, None) when it is missing."""
    try:
        lines = [line for line in path.read_text().splitlines() if line.strip()]
    except OSError:
        return 0, None
    try:
        return len(lines), json.loads(lines[-1]) if lines else None
    except ValueError:
        return len(lines), None


def stage_metrics(stage: str, path: Path) -> dict[str, Any]:
    """The key metrics a stage directory holds.

    nrd: ``selection.json`` and the last line of ``metrics.jsonl``; policy: ``done.json``,
    ``throughput.json`` and the iterations of ``learn_summary.json`` (with their totals); transfer: each
    battery's summary in ``transfer.json`` (and the NRD battery's); refine: one row per
    ``round-*/round.json`` (`abstractor.refine.round_rows`); report: ``summary.json``. A file that is
    missing or unreadable is left out.
    """
    metrics: dict[str, Any] = {}
    if stage == "nrd":
        metrics["selection"] = _read_json(path / "selection.json")
        metrics["epochs_logged"], metrics["last_epoch"] = _last_line(path / "metrics.jsonl")
    elif stage == "policy":
        from abstractor.pipeline import learn_divergence

        metrics["done"] = _read_json(path / "done.json")
        metrics["throughput"] = _read_json(path / "throughput.json")
        summary = _read_json(path / "learn_summary.json")
        if isinstance(summary, Mapping) and isinstance(summary.get("iterations"), list):
            metrics["iterations"] = len(summary["iterations"])
            metrics["divergence"] = learn_divergence(path)
    elif stage == "transfer":
        data = _read_json(path / "transfer.json")
        if isinstance(data, Mapping):
            batteries = data.get("batteries") or {"references": {"summary": data.get("summary", {})}}
            metrics["batteries"] = {name: b.get("summary", {}) for name, b in batteries.items()}
            nrd = data.get("nrd_battery")
            if isinstance(nrd, Mapping):
                metrics["nrd_battery"] = {"battery": nrd.get("battery"), "nrd": nrd.get("nrd"),
                                          "summary": nrd.get("summary", {})}  # fmt: skip
    elif stage.startswith("refine"):
        metrics.update(_refine_rounds(path))
    elif stage == "report":
        metrics["summary"] = _read_json(path / "summary.json")
    return {k: v for k, v in metrics.items() if v is not None}


def _refine_rounds(path: Path) -> dict[str, Any]:
    from abstractor.refine import round_rows

    records: list[dict[str, Any]] = []
    for round_json in path.glob("round-*/round.json"):
        record = _read_json(round_json)
        if isinstance(record, dict) and isinstance(record.get("round"), int):
            records.append(record)
    records.sort(key=lambda r: r["round"])
    if not records:
        return {}
    try:
        rows, columns = round_rows(records)
    except (KeyError, TypeError, AttributeError, StopIteration, ValueError):  # a record of another layout
        return {"rounds": [{"round": r["round"], "transfer": r.get("transfer")} for r in records]}
    return {"rounds": rows, "columns": columns}


def inspect_stage(path: Path) -> dict[str, Any]:
    """A stage directory's (or ``recordings/``'s) size, age, files and key metrics (`stage_metrics`)."""
    stage, key = (RECORDINGS, "") if path.name == RECORDINGS else parse_stage(path.name) or ("", "")
    size, modified = disk_usage(path)
    entry = StageDir(path.parent.name, stage, key, path, size, modified).to_json()
    return {"kind": "stage", **entry, "files": _files(path), "metrics": _finite(stage_metrics(stage, path))}


def inspect_run_folder(path: Path) -> dict[str, Any]:
    """A spec's run folder: each stage directory (and ``recordings/``) with its size and age."""
    dirs = folder_dirs(path)
    return {"kind": "run", "path": str(path), "spec": path.name, "size_bytes": sum(d.size for d in dirs),
            "stages": [d.to_json() for d in dirs]}  # fmt: skip
