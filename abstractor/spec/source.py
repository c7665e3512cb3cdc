"""YAML with source positions, `extends:`, profiles and `-o key.path=value` overrides.

Every value read from a file remembers the file and line it came from, so that an error found after
merging bases, profiles and overrides still names the place a user has to edit.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from abstractor.errors import did_you_mean
from abstractor.spec.reader import MAX_EXTENDS, ReadProblem, parse, read_text

FieldPath = tuple[str | int, ...]


@dataclass(frozen=True)
class Location:
    """Where a value came from: a file and line, or a command-line override."""

    source: str
    line: int | None = None

    def __str__(self) -> str:
        return f"{self.source}:{self.line}" if self.line is not None else self.source


@dataclass(frozen=True)
class SpecIssue:
    """One problem with a spec: where, which field, what."""

    location: Location
    path: FieldPath
    message: str

    def __str__(self) -> str:
        return f"{self.location}: {format_path(self.path) or '<spec>'}: {self.message}"


class SpecError(Exception):
    """A spec failed to load or validate; `issues` has one entry per problem."""

    exit_code = 2

    def __init__(self, issues: list[SpecIssue]) -> None:
        self.issues = issues
        super().__init__("\n".join(str(issue) for issue in issues))


def format_path(path: FieldPath) -> str:
    """('state', 3, 'signal') -> 'state[3].signal'."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


@dataclass
class SourceTree:
    """Plain data (dicts, lists, scalars) plus the location of every path in it."""

    data: dict[str, Any]
    positions: dict[FieldPath, Location]
    file: str

    def locate(self, path: FieldPath) -> Location:
        """Location of `path`, or of its nearest ancestor that has one."""
        for end in range(len(path), -1, -1):
            location = self.positions.get(tuple(path[:end]))
            if location is not None:
                return location
        return Location(self.file)

    def issue(self, path: FieldPath, message: str) -> SpecIssue:
        """A `SpecIssue` at `path`."""
        return SpecIssue(self.locate(path), tuple(path), message)


def display_path(path: Path) -> str:
    """`path` relative to the working directory when it lies below it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def read_yaml(path: Path) -> SourceTree:
    """Parse one spec file within the loader's limits, recording the line of every key and list item.

    The limits (regular files only, size, nesting, expanded values, finite numbers) are those of
    `abstractor.spec.reader`.

    Raises:
        SpecError: unreadable or irregular file, a limit, YAML syntax error, duplicate key, non-finite
            number, or a top level that is not a mapping.
    """
    shown = display_path(path)
    try:
        data, lines = parse(read_text(path), shown)
    except ReadProblem as exc:
        raise SpecError([SpecIssue(Location(shown, exc.line), exc.path, exc.message)]) from None
    positions = {p: Location(file, line) for p, (file, line) in lines.items()}
    if data is None:
        data = {}
    if not isinstance(data, dict):
        line = positions[()].line if () in positions else 1
        raise SpecError([SpecIssue(Location(shown, line), (), "a spec must be a YAML mapping of sections")])
    return SourceTree(data, positions, shown)


def merge(base: SourceTree, top: dict[str, Any], top_positions: dict[FieldPath, Location]) -> SourceTree:
    """Deep-merge `top` over `base`: mappings merge key by key, everything else is replaced."""
    data = copy.deepcopy(base.data)
    positions = dict(base.positions)

    def walk(target: dict[str, Any], source: dict[str, Any], path: FieldPath) -> None:
        for key, value in source.items():
            child = (*path, key)
            if isinstance(value, dict) and isinstance(target.get(key), dict):
                walk(target[key], value, child)
            else:
                for stale in [p for p in positions if p[: len(child)] == child]:
                    del positions[stale]
                target[key] = copy.deepcopy(value)
            positions.update({p: loc for p, loc in top_positions.items() if p[: len(child)] == child})

    walk(data, top, ())
    return SourceTree(data, positions, base.file)


def load_tree(path: Path, _stack: tuple[Path, ...] = ()) -> SourceTree:
    """Read `path` and the chain of specs it `extends`, merged base-first.

    Every base passes the same checks as the spec itself; the chain is at most `MAX_EXTENDS` bases.

    Raises:
        SpecError: any file in the chain is malformed, missing or refused, or the chain is cyclic or
            too long.
    """
    resolved = path.resolve()
    tree = read_yaml(path)
    base_ref = tree.data.get("extends")
    if base_ref is None:
        return tree
    if not isinstance(base_ref, str) or not base_ref or "\0" in base_ref:
        raise SpecError([tree.issue(("extends",), "extends must be the path of a spec file")])
    base_path = (path.parent / base_ref).resolve()
    chain = (*_stack, resolved)
    if base_path in chain:
        cycle = " -> ".join(display_path(p) for p in (*chain, base_path))
        raise SpecError([tree.issue(("extends",), f"cyclic extends: {cycle}")])
    if len(chain) > MAX_EXTENDS:
        message = f"the extends chain is longer than the limit of {MAX_EXTENDS} bases"
        raise SpecError([tree.issue(("extends",), message)])
    if _missing(base_path):
        raise SpecError([tree.issue(("extends",), f"base spec '{base_ref}' does not exist")])
    base = load_tree(base_path, chain)
    top = {key: value for key, value in tree.data.items() if key != "extends"}
    merged = merge(base, top, tree.positions)
    merged.file = tree.file
    merged.data.pop("extends", None)
    return merged


def _missing(path: Path) -> bool:
    """True when nothing is at `path`; any other problem is left for `read_yaml` to report."""
    try:
        os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return True
    except OSError:
        return False
    return False


def apply_profile(tree: SourceTree, profile: str) -> SourceTree:
    """Merge `profiles.<profile>` over the spec; its values keep their own locations.

    Raises:
        SpecError: no such profile.
    """
    profiles = tree.data.get("profiles")
    known = list(profiles) if isinstance(profiles, dict) else []
    if profile not in known:
        message = (
            f"no profile '{profile}'{did_you_mean(profile, known)} (known: {', '.join(known) or 'none'})"
        )
        raise SpecError([tree.issue(("profiles",), message)])
    body = profiles[profile]  # type: ignore[index]
    prefix: FieldPath = ("profiles", profile)
    if not isinstance(body, dict):
        raise SpecError([tree.issue(prefix, "a profile must be a mapping of spec sections")])
    if "profiles" in body or "extends" in body:
        raise SpecError([tree.issue(prefix, "a profile cannot set 'profiles' or 'extends'")])
    shifted = {p[len(prefix) :]: loc for p, loc in tree.positions.items() if p[: len(prefix)] == prefix}
    merged = merge(tree, body, shifted)
    merged.file = tree.file
    return merged


def apply_override(tree: SourceTree, override: str) -> SourceTree:
    """Apply one `dotted.key=value` override; the value is parsed as YAML (`4`, `true`, `[1, 2]`).

    Raises:
        SpecError: no '=' or an empty key.
    """
    location = Location(f"override '-o {override}'")
    key, sep, raw = override.partition("=")
    if not sep or not key.strip():
        raise SpecError([SpecIssue(location, (), "an override must look like dotted.key=value")])
    parts: list[str | int] = [int(p) if p.lstrip("-").isdigit() else p for p in key.strip().split(".")]
    value = _override_value(raw, location, tuple(parts))
    data = copy.deepcopy(tree.data)
    target: Any = data
    for i, part in enumerate(parts):
        here = tuple(parts[: i + 1])
        last = i == len(parts) - 1
        if isinstance(target, list):
            if not isinstance(part, int) or not -len(target) <= part < len(target):
                raise SpecError([SpecIssue(location, here, "no such list item")])
        elif not isinstance(target, dict):
            raise SpecError([SpecIssue(location, here, "cannot set a key inside a scalar value")])
        elif not last and not isinstance(target.get(part), dict | list):
            target[part] = {}
        if last:
            target[part] = value
        else:
            target = target[part]
    full = tuple(parts)
    positions = {p: loc for p, loc in tree.positions.items() if p[: len(full)] != full}
    positions[full] = location
    return SourceTree(data, positions, tree.file)


def _override_value(raw: str, location: Location, path: FieldPath) -> Any:
    """An override's value parsed as YAML within the loader's limits; text that is not YAML stays text.

    Raises:
        SpecError: the value breaks a limit or is a non-finite number.
    """
    if not raw.strip():
        return ""
    try:
        value, _ = parse(raw, location.source, path)
    except ReadProblem as exc:
        if exc.syntax:
            return raw
        raise SpecError([SpecIssue(location, exc.path or path, exc.message)]) from None
    return value
