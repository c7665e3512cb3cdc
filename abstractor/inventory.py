"""What a runs directory holds: the logic of `abstractor runs` (nothing here prints; what the artifacts
say, for `abstractor inspect`, is in `abstractor.inspection`).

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
