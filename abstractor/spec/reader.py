"""Bounded reading of spec files: what a careful loader refuses before it parses, and while it parses.

A spec is a file a user downloads, edits or generates, so nothing in it may make loading slow, large or
unsafe. Each limit below has its own sentence: a file that is not a regular file (a directory, a FIFO,
a device, a socket), a file over `MAX_FILE_BYTES`, a control character, nesting deeper than
`MAX_DEPTH`, more than `MAX_VALUES` values (aliases counted as often as they are used, so the
"billion laughs" shape stops early), a number that is not finite (`.inf`, `.nan`) and an integer wider
than `MAX_INT_BITS`.
"""

from __future__ import annotations

import math
import os
import re
import stat
from pathlib import Path
from typing import Any

import yaml

FieldPath = tuple[str | int, ...]

MAX_FILE_BYTES = 1 << 20
"""The largest spec file read (1 MiB); the size is checked before reading."""
MAX_DEPTH = 64
"""The deepest nesting of mappings and lists, counted in the document and through aliases."""
MAX_VALUES = 100_000
"""The most values (mappings, lists and scalars) one file may hold, each alias counted as expanded."""
MAX_EXTENDS = 16
"""The longest chain of `extends:` bases below a spec."""
MAX_INT_BITS = 64
"""The widest integer (in bits, sign aside) a spec may hold; hexadecimal and sexagesimal ones included."""


class ReadProblem(Exception):
    """A spec file broke a limit or failed to parse; `line` and `path` locate it where known.

    `syntax` is True for a YAML syntax error, which an override's value treats as plain text.
    """

    def __init__(
        self, message: str, line: int | None = None, path: FieldPath = (), *, syntax: bool = False
    ) -> None:
        super().__init__(message)
        self.message, self.line, self.path, self.syntax = message, line, path, syntax


_KINDS = {
    stat.S_ISDIR: "a directory",
    stat.S_ISFIFO: "a FIFO (named pipe)",
    stat.S_ISCHR: "a character device",
    stat.S_ISBLK: "a block device",
    stat.S_ISSOCK: "a socket",
}


def _refuse_irregular(mode: int) -> None:
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _KINDS.items() if test(mode)), "not a plain file")
        raise ReadProblem(f"the spec file is {kind}, not a regular file")


def _refuse_large(size: int) -> None:
    if size > MAX_FILE_BYTES:
        raise ReadProblem(
            f"the spec file is larger than the limit of {MAX_FILE_BYTES // (1 << 20)} MiB "
            f"({MAX_FILE_BYTES} bytes)"
        )


def read_text(path: Path) -> str:
    """The UTF-8 text of a regular spec file no larger than `MAX_FILE_BYTES`.

    The file is checked with `stat` before it is opened (opening a FIFO would block), opened
    non-blocking, checked again on the open descriptor, and read to at most one byte over the limit.

    Raises:
        ReadProblem: missing or unreadable, not a regular file, too large, or not UTF-8.
    """
    try:
        _refuse_irregular(os.stat(path).st_mode)
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise ReadProblem(f"cannot read the spec file ({exc.strerror})") from None
    except ValueError:
        raise ReadProblem("cannot read the spec file (its path holds a NUL character)") from None
    try:
        info = os.fstat(fd)
        _refuse_irregular(info.st_mode)
        _refuse_large(info.st_size)
        chunks: list[bytes] = []
        left = MAX_FILE_BYTES + 1
        while left > 0 and (chunk := os.read(fd, min(left, 1 << 16))):
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as exc:
        raise ReadProblem(f"cannot read the spec file ({exc.strerror})") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    _refuse_large(len(data))
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise ReadProblem("the spec file is not UTF-8 text") from None


class _BoundedLoader(yaml.SafeLoader):
    """A SafeLoader whose composer stops at `MAX_DEPTH` levels and `MAX_VALUES` nodes."""

    def __init__(self, text: str) -> None:
        super().__init__(text)
        self.depth = 0
        self.nodes = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        if self.check_event(yaml.AliasEvent):
            return super().compose_node(parent, index)
        line = self.peek_event().start_mark.line + 1
        self.depth += 1
        self.nodes += 1
        try:
            if self.depth > MAX_DEPTH:
                raise ReadProblem(_too_deep(), line)
            if self.nodes > MAX_VALUES:
                raise ReadProblem(_too_many(), line)
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


# YAML 1.1 (PyYAML) reads `1e-5` and `3.0e5` as text: its floats need a dot and a signed exponent.
# Specs take them as numbers, as YAML 1.2 does.
_BoundedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?|[-+]?\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _too_deep() -> str:
    return f"the spec nests deeper than the limit of {MAX_DEPTH} levels"


def _too_many() -> str:
    return f"the spec holds more than the limit of {MAX_VALUES} values (aliases counted as expanded)"


def parse(text: str, file: str, root: FieldPath = ()) -> tuple[Any, dict[FieldPath, tuple[str, int]]]:
    """Parse one YAML document into plain data and the line of every key and list item.

    Args:
        text: The document.
        file: Its display name, stored beside each line.
        root: The field path the document sits at (an override's key), for error messages.

    Returns:
        The data (None for an empty document) and `{field path: (file, line)}`.

    Raises:
        ReadProblem: a YAML error (with its line where PyYAML gives one), a duplicate or non-scalar
            key, a non-finite number, or a limit.
    """
    try:
        loader = _BoundedLoader(text)
    except yaml.YAMLError as exc:
        raise _yaml_problem(exc, text) from None
    try:
        node = loader.get_single_node()
        walk = _Walk(loader, file)
        data = None if node is None else walk.construct(node, root)
    except yaml.YAMLError as exc:
        raise _yaml_problem(exc, text) from None
    finally:
        loader.dispose()
    return data, walk.positions


def _yaml_problem(exc: yaml.YAMLError, text: str) -> ReadProblem:
    """A `ReadProblem` for any PyYAML error, at its line where it has one."""
    if isinstance(exc, yaml.reader.ReaderError):
        at = text.count("\n", 0, exc.position) + 1
        what = f"#x{exc.character:04x}" if isinstance(exc.character, int) else repr(exc.character)
        return ReadProblem(f"YAML syntax error: control character {what} is not allowed", at, syntax=True)
    if isinstance(exc, yaml.MarkedYAMLError):
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        return ReadProblem(
            f"YAML syntax error: {exc.problem or exc.context or 'invalid YAML'}", line, syntax=True
        )
    return ReadProblem(f"YAML syntax error: {exc}", syntax=True)


class _Walk:
    """Builds plain data from a node graph, counting every node it visits (aliases as expanded)."""

    def __init__(self, loader: yaml.SafeLoader, file: str) -> None:
        self.loader, self.file = loader, file
        self.positions: dict[FieldPath, tuple[str, int]] = {}
        self.visited = 0

    def construct(self, node: yaml.Node, path: FieldPath, depth: int = 1) -> Any:
        line = node.start_mark.line + 1
        self.visited += 1
        if self.visited > MAX_VALUES:
            raise ReadProblem(_too_many(), *self._top(path, line))
        if depth > MAX_DEPTH:
            raise ReadProblem(_too_deep(), line)
        self.positions.setdefault(path, (self.file, line))
        if isinstance(node, yaml.MappingNode):
            out: dict[Any, Any] = {}
            for key_node, value_node in node.value:
                key_line = key_node.start_mark.line + 1
                if not isinstance(key_node, yaml.ScalarNode):
                    raise ReadProblem("a key must be a plain value, not a list or a mapping", key_line, path)
                key = str(key_node.value)  # a key is a name as written: `on`, `1`, `~` are not True, 1, None
                child = (*path, key)
                if key in out:
                    raise ReadProblem("duplicate key", key_line, child)
                self.positions[child] = (self.file, key_line)
                out[key] = self.construct(value_node, child, depth + 1)
            return out
        if isinstance(node, yaml.SequenceNode):
            return [self.construct(item, (*path, i), depth + 1) for i, item in enumerate(node.value)]
        return self.scalar(node, path)

    def scalar(self, node: yaml.Node, path: FieldPath) -> Any:
        """One scalar's value; a float must be finite, an integer must fit in `MAX_INT_BITS` bits."""
        line = node.start_mark.line + 1
        text = str(node.value)
        shown = text if len(text) <= 40 else text[:40] + "…"
        kind = node.tag.rpartition(":")[2]
        too_big = f"'{shown}' is an integer wider than the limit of {MAX_INT_BITS} bits"
        try:
            value = self.loader.construct_object(node, deep=False)
        except (ValueError, OverflowError, KeyError, IndexError, AttributeError, TypeError) as exc:
            # A resolved or explicitly tagged (`!!int`, `!!timestamp`) value that Python refuses.
            if kind == "int" and text.lstrip("+-").replace("_", "").isdigit():
                raise ReadProblem(too_big, line, path) from None
            reason = f" ({exc})" if isinstance(exc, ValueError) else ""
            raise ReadProblem(f"'{shown}' is not a valid {kind}{reason}", line, path) from None
        if isinstance(value, int) and value.bit_length() > MAX_INT_BITS:
            raise ReadProblem(too_big, line, path)
        if isinstance(value, float) and not math.isfinite(value):
            raise ReadProblem(f"'{shown}' is not a finite number; spec numbers must be finite", line, path)
        return value

    def _top(self, path: FieldPath, line: int) -> tuple[int, FieldPath]:
        """The line and path of the top-level entry being built, where the expansion grew too large."""
        top = path[:1]
        return (self.positions[top][1], top) if top in self.positions else (line, top)
