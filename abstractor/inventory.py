"""What a runs directory holds and what its artifacts say: the logic of `abstractor runs` and
`abstractor inspect` (nothing here prints).

Every stage writes ``<runs>/<spec name>/<stage>-<key>/`` (`parse_stage`); the rest-start recordings are
shared in ``<runs>/<spec name>/recordings/``. A stage directory is *current* for some spec files when
a stage key of one of their profiles (the default one and every one the file declares) points to it,
directly or through what a current directory names (`current_dirs`); `stale_dirs` is what
`abstractor runs clean` removes: the other stage directories of those specs' names, never
``recordings/``, never another spec name's folder, never an entry that is not a stage directory (a
transfer's temporary ``transfer-<key>.tmp-<pid>``, ``locks/``).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import shutil
import stat
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from abstractor.errors import UsageError
from abstractor.runs import KEY_LENGTH
from abstractor.spec import AbstractionSpec, SpecError, validate_all_profiles

if TYPE_CHECKING:
    from abstractor.search.space import SpecSource

RECORDINGS = "recordings"
"""The folder of rest-start recordings beside a spec's stage directories; always kept."""

STAGE_NAME = re.compile(rf"(?P<stage>[a-z][a-z0-9_]*(?:-[a-z][a-z0-9_]*)*)-(?P<key>[0-9a-f]{{{KEY_LENGTH}}})")
"""A stage directory's name: ``<stage>-<key>`` (``refine-control-<key>`` is stage ``refine-control``)."""

SEARCH_ENUMERATE_LIMIT = 256
"""Largest search space whose candidates `current_dirs` compiles; a larger one keeps every model,
policy, transfer, report and probe directory of its spec name."""

PRESSED = 0.1
"""A command is pressed where it is more than this fraction of its range away from its default."""

HISTOGRAM_BINS = 40
"""Bins of each signal's histogram in `dataset_figures`."""

Say = Callable[[str], None]


# ------------------------------------------------------------------------------------- formatting


def human_size(size: float) -> str:
    """`size` bytes as "512 B", "3.4 KiB", "1.2 GiB"."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(size) < 1024 or unit == "TiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    raise AssertionError("unreachable")


def human_age(seconds: float) -> str:
    """An age as "40 s", "12 min", "3 h", "5 d"."""
    seconds = max(0.0, seconds)
    for unit, length in (("d", 86400), ("h", 3600), ("min", 60)):
        if seconds >= length:
            return f"{seconds // length:.0f} {unit}"
    return f"{seconds:.0f} s"


def _finite(value: Any) -> Any:
    """JSON-safe data: non-finite floats become None, numpy scalars plain numbers, tuples lists."""
    if isinstance(value, Mapping):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, data: Any) -> Path:
    """`data` as indented JSON at `path` (non-finite numbers as null), its folder made."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_finite(data), indent=2, allow_nan=False) + "\n")
    return path


# -------------------------------------------------------------------------------- stage directories


def parse_stage(name: str) -> tuple[str, str] | None:
    """(stage, key) of a stage directory's name, or None when `name` is not one."""
    found = STAGE_NAME.fullmatch(name)
    return (found["stage"], found["key"]) if found else None


def disk_usage(path: Path) -> tuple[int, float]:
    """Bytes on disk (allocated blocks, each inode once, symlinks not followed) of `path` and everything
    below it, and the latest modification time among them (seconds since the epoch)."""
    st = os.lstat(path)
    seen = {(st.st_dev, st.st_ino)}
    size, latest = _blocks(st), st.st_mtime
    pending = [path] if stat.S_ISDIR(st.st_mode) else []
    while pending:
        try:
            entries = list(os.scandir(pending.pop()))
        except OSError:  # vanished or unreadable meanwhile
            continue
        for entry in entries:
            try:
                st = entry.stat(follow_symlinks=False)
            except OSError:
                continue
            latest = max(latest, st.st_mtime)
            if (st.st_dev, st.st_ino) not in seen:
                seen.add((st.st_dev, st.st_ino))
                size += _blocks(st)
            if stat.S_ISDIR(st.st_mode):
                pending.append(Path(entry.path))
    return size, latest


def _blocks(st: os.stat_result) -> int:
    blocks = getattr(st, "st_blocks", None)
    return int(blocks) * 512 if blocks is not None else int(st.st_size)


@dataclass
class StageDir:
    """One stage directory (or ``recordings/``) under a runs directory.

    Attributes:
        spec: The spec name (its folder under the runs directory).
        stage: The stage ("data", "nrd", "refine-control", …; "recordings").
        key: The stage key; empty for ``recordings/``.
        path: The directory.
        size: Bytes on disk.
        modified: The latest modification time of anything in it (seconds since the epoch).
        current: Whether a current stage key of the given specs points to it; None when no spec of
            this name was given.
        why: Why it is current (or kept), when it is.
    """

    spec: str
    stage: str
    key: str
    path: Path
    size: int
    modified: float
    current: bool | None = None
    why: str | None = None

    @property
    def age_s(self) -> float:
        """Seconds since anything in it was modified."""
        return max(0.0, time.time() - self.modified)

    def to_json(self) -> dict[str, Any]:
        return {
            "spec": self.spec,
            "stage": self.stage,
            "key": self.key,
            "path": str(self.path),
            "size_bytes": self.size,
            "size": human_size(self.size),
            "modified": self.modified,
            "age_s": self.age_s,
            "age": human_age(self.age_s),
            "current": self.current,
            "why": self.why,
        }


def folder_dirs(folder: Path) -> list[StageDir]:
    """The stage directories and ``recordings/`` of one spec's run folder ``<runs>/<name>/``, sorted."""
    out = []
    for child in sorted(folder.iterdir()):
        if child.is_symlink() or not child.is_dir():
            continue
        parsed = (RECORDINGS, "") if child.name == RECORDINGS else parse_stage(child.name)
        if parsed is None:
            continue
        try:
            size, modified = disk_usage(child)
        except OSError:  # removed meanwhile
            continue
        out.append(StageDir(folder.name, parsed[0], parsed[1], child, size, modified))
    return sorted(out, key=lambda d: (d.stage, d.key))


def scan(runs_dir: str | Path) -> list[StageDir]:
    """Every stage directory ``<runs>/<name>/<stage>-<key>/`` and every ``recordings/`` under `runs_dir`.

    Raises:
        UsageError: `runs_dir` is not a directory.
    """
    runs = Path(runs_dir)
    if not runs.is_dir():
        raise UsageError(f"{runs} is not a runs directory (no such directory)")
    return [d for folder in sorted(runs.iterdir()) if folder.is_dir() and not folder.is_symlink()
            for d in folder_dirs(folder)]  # fmt: skip


# ---------------------------------------------------------------------------- current directories


@dataclass
class Current:
    """The stage directories that current stage keys of some spec files point to.

    Attributes:
        names: The spec names covered: only their folders are judged.
        dirs: (spec name, directory name) -> why it is current (the first reason found).
        uncertain: spec name -> stage -> why every directory of that stage is kept (what is current
            could not be told).
    """

    names: set[str] = field(default_factory=set)
    dirs: dict[tuple[str, str], str] = field(default_factory=dict)
    uncertain: dict[str, dict[str, str]] = field(default_factory=dict)

    def add(self, path: Path, why: str) -> bool:
        """Mark ``<runs>/<name>/<dir>`` current; True when it was not yet."""
        entry = (path.parent.name, path.name)
        if entry in self.dirs:
            return False
        self.dirs[entry] = why
        return True

    def keep_stages(self, name: str, stages: Sequence[str], why: str) -> None:
        """Keep every directory of `stages` of spec name `name`."""
        for stage in stages:
            self.uncertain.setdefault(name, {}).setdefault(stage, why)

    def why(self, stage_dir: StageDir) -> str | None:
        """Why `stage_dir` is kept, or None when it is stale (or of a name not covered)."""
        if stage_dir.spec not in self.names:
            return None
        if stage_dir.stage == RECORDINGS:
            return "recordings are always kept"
        found = self.dirs.get((stage_dir.spec, stage_dir.path.name))
        return found or self.uncertain.get(stage_dir.spec, {}).get(stage_dir.stage)

    def mark(self, dirs: Sequence[StageDir]) -> list[StageDir]:
        """`dirs` with `current` and `why` filled in (None for names not covered)."""
        for d in dirs:
            d.why = self.why(d)
            d.current = None if d.spec not in self.names else (d.why is not None)
        return list(dirs)


def load_profiles(path: Path) -> dict[str | None, AbstractionSpec]:
    """The resolved spec of the default profile (None) and of every profile the file declares.

    Raises:
        UsageError: the spec does not load (with its first issue).
    """
    try:
        return validate_all_profiles(path)
    except SpecError as exc:
        first = exc.issues[0] if exc.issues else "unknown issue"
        more = f" (and {len(exc.issues) - 1} more issues)" if len(exc.issues) > 1 else ""
        raise UsageError(f"spec {path} does not load: {first}{more}") from None


def current_dirs(spec_files: Sequence[Path], runs_dir: str | Path, say: Say | None = None) -> Current:
    """The stage directories current for `spec_files` under `runs_dir`.

    For the default profile and every declared profile of each file: the directories of
    `abstractor.pipeline.stage_dirs`, both refinements (`refine_dir`, control or not), the probe and the
    search directory; every stage directory a path in a current refinement's ``refine.json``,
    ``round-*/round.json`` or ``round-*/policy/done.json`` lies in, and the transfer of each round's policy;
    for a current search directory, the stages of every candidate of its space (compiled with and
    without the search's training budget, one per level-3 learner seed; a space larger than
    `SEARCH_ENUMERATE_LIMIT` keeps every model, policy, transfer, report and probe directory). Then, until
    nothing is added, the directories a current policy's ``done.json`` names; last, the probe of every
    current NRD and the report of every current transfer (they share the key).

    Raises:
        UsageError: a spec does not load or its keys cannot be computed.
    """
    from abstractor.pipeline import stage_dirs
    from abstractor.probe import probe_dir
    from abstractor.refine import refine_dir
    from abstractor.search.run import search_dir
    from abstractor.search.space import SpecSource

    runs = Path(runs_dir)
    say = say or (lambda _: None)
    current = Current()
    loaded = [(Path(file), load_profiles(Path(file))) for file in spec_files]  # all load before any key
    for file, profiles in loaded:
        for profile, spec in profiles.items():
            label = f"{file}" + (f" -p {profile}" if profile else "")
            say(f"stage keys of {label}")
            current.names.add(spec.name)
            for stage, path in stage_dirs(spec, runs).items():
                current.add(path, f"{label}: {stage}")
            current.add(probe_dir(spec, runs), f"{label}: probe")
            for control in (False, True):
                refine = refine_dir(spec, runs, control)
                current.add(refine, f"{label}: refine" + (" --control" if control else ""))
                _refine_refs(current, spec, runs, refine, label)
            search = search_dir(spec, runs)
            current.add(search, f"{label}: search")
            if search.is_dir() and spec.search is not None:
                say(f"search candidates of {label}")
                _search_candidates(current, SpecSource(file, profile), spec, runs, label)
    _follow_policies(current, runs)
    for (name, directory), why in list(current.dirs.items()):
        parsed = parse_stage(directory)
        if parsed and parsed[0] in ("nrd", "transfer"):
            partner = "probe" if parsed[0] == "nrd" else "report"
            current.add(runs / name / f"{partner}-{parsed[1]}", f"{why} ({partner} of {directory})")
    return current


def stale_dirs(dirs: Sequence[StageDir], current: Current, older_than_s: float = 0.0) -> list[StageDir]:
    """The directories of `dirs` of a covered spec name that nothing current points to (``recordings/``
    never), untouched for at least `older_than_s` seconds. Fills in `current` and `why` of `dirs`."""
    current.mark(dirs)
    return [d for d in dirs if d.current is False and d.age_s >= older_than_s]


def remove_dirs(dirs: Sequence[StageDir], say: Say | None = None) -> int:
    """Remove each of `dirs` (stage directories only, never a symlink); returns the bytes they held."""
    freed = 0
    for d in dirs:
        if d.stage == RECORDINGS or parse_stage(d.path.name) is None or d.path.is_symlink():
            raise UsageError(f"{d.path} is not a stage directory; refusing to remove it")
        if say is not None:
            say(f"removing {d.path}")
        shutil.rmtree(d.path)
        freed += d.size
    return freed


def _read_json(path: Path) -> Any:
    """The JSON in `path`, or None when it is missing or unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _named(data: Any) -> Iterator[tuple[str, str, tuple[str, ...]]]:
    """(spec name, stage directory, the rest of the path) of every path string in JSON `data` that goes
    through ``<name>/<stage>-<key>/`` (the last such part: where the runs directory lies is the user's,
    what a stage writes inside its directory is never named like a stage)."""
    if isinstance(data, Mapping):
        for value in data.values():
            yield from _named(value)
    elif isinstance(data, list):
        for value in data:
            yield from _named(value)
    elif isinstance(data, str) and "/" in data:
        parts = Path(data).parts
        for k in range(len(parts) - 1, 0, -1):
            if parse_stage(parts[k]) is not None:
                yield parts[k - 1], parts[k], parts[k + 1 :]
                return


def _keep_named(current: Current, data: Any, runs: Path, why: str) -> None:
    for name, directory, _ in _named(data):
        current.add(runs / name / directory, why)


def _relocated(recorded: str, runs: Path) -> Path:
    """A recorded path moved under `runs` (the runs directory may have moved since it was written)."""
    for name, directory, rest in _named(recorded):
        return runs.joinpath(name, directory, *rest)
    return Path(recorded)


def _refine_refs(current: Current, spec: AbstractionSpec, runs: Path, refine: Path, label: str) -> None:
    """What a current refinement directory names, and the transfer of each round's policy."""
    from abstractor.env.transfer import transfer_dir

    if not refine.is_dir():
        return
    why = f"{label}: named by {refine.name}"
    _keep_named(current, _read_json(refine / "refine.json"), runs, why)
    policies: dict[Path, bool] = {}  # policy -> named by a finished round
    for round_dir in sorted(p for p in refine.glob("round-*") if p.is_dir()):
        record = _read_json(round_dir / "round.json")
        _keep_named(current, record, runs, f"{why}/{round_dir.name}")
        _keep_named(current, _read_json(round_dir / "policy" / "done.json"), runs, f"{why}/{round_dir.name}")
        if isinstance(record, Mapping) and isinstance(record.get("policy"), str):
            policies[_relocated(record["policy"], runs)] = True
        policies.setdefault(round_dir / "policy", False)
    for policy, finished in policies.items():
        if (policy / "policy.pt").is_file():
            current.add(
                transfer_dir(spec, runs, policy), f"{label}: transfer of {refine.name}'s {policy.parent.name}"
            )
        elif finished:  # a finished round's policy is gone: its transfer cannot be told apart
            current.keep_stages(spec.name, ("transfer", "report"),
                                f"{label}: {policy} of a finished round is missing")  # fmt: skip


def _search_candidates(
    current: Current, source: SpecSource, spec: AbstractionSpec, runs: Path, label: str
) -> None:
    """The stage directories of every candidate of a current search's space."""
    from abstractor.pipeline import stage_dirs
    from abstractor.search.hierarchy import seeded
    from abstractor.search.space import SearchSpace, compile_candidate

    space = SearchSpace.of(spec)
    if space.size > SEARCH_ENUMERATE_LIMIT:
        current.keep_stages(spec.name, ("nrd", "policy", "transfer", "report", "probe"),
                            f"{label}: its search space ({space.size} candidates) is too large to enumerate")  # fmt: skip
        return
    names = [d.name for d in space.dimensions]
    for values in itertools.product(*(d.choices for d in space.dimensions)):
        params = dict(zip(names, values, strict=True))
        for budget in (True, False):
            try:
                candidate = compile_candidate(source, space, params, budget)
            except UsageError:  # not a valid spec: never trained
                continue
            for offset in range(max(1, space.search.level3_seeds)):
                try:
                    seeded_spec = seeded(candidate, offset)
                except UsageError:  # no learner seed: one policy only
                    break
                for stage, path in stage_dirs(seeded_spec, runs).items():
                    current.add(path, f"{label}: search candidate '{space.label(params)}' ({stage})")


def _follow_policies(current: Current, runs: Path) -> None:
    """Until nothing is added: the directories each current policy's ``done.json`` names."""
    done: set[tuple[str, str]] = set()
    while True:
        todo = [(entry, why) for entry, why in current.dirs.items()
                if entry not in done and (parse_stage(entry[1]) or ("",))[0] == "policy"]  # fmt: skip
        if not todo:
            return
        for (name, directory), why in todo:
            done.add((name, directory))
            record = _read_json(runs / name / directory / "done.json")
            _keep_named(current, record, runs, f"named by {directory}/done.json ({why})")


# ----------------------------------------------------------------------------------------- inspect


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
