"""What a runs directory holds: its stage directories, their sizes and ages, and their removal (nothing
here prints; which of them are current, for `abstractor runs`, is in `abstractor.staleness`; what the
artifacts say, for `abstractor inspect`, is in `abstractor.inspection`).

Every stage writes ``<runs>/<spec name>/<stage>-<key>/`` (`parse_stage`); the rest-start recordings are
shared in ``<runs>/<spec name>/recordings/``.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import stat
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from abstractor.errors import UsageError
from abstractor.runs import KEY_LENGTH

RECORDINGS = "recordings"
"""The folder of rest-start recordings beside a spec's stage directories; always kept."""

STAGE_NAME = re.compile(rf"(?P<stage>[a-z][a-z0-9_]*(?:-[a-z][a-z0-9_]*)*)-(?P<key>[0-9a-f]{{{KEY_LENGTH}}})")
"""A stage directory's name: ``<stage>-<key>`` (``refine-control-<key>`` is stage ``refine-control``)."""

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
