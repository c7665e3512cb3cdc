"""Helpers of the paper-profile tests (`tests/test_paper_profile_*.py`): a spec resolved as data, a value
at a dotted path, the leaves that two resolved profiles differ in, and `abstractor spec show` parsed."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from abstractor.spec import load_spec


@functools.cache
def _resolved(spec: Path, profile: str | None) -> str:
    return load_spec(spec, profile).model_dump_json(exclude={"extends"})


def resolved(spec: Path, profile: str | None) -> dict[str, Any]:
    """The spec at `profile` (None: the default) as JSON data, plugin defaults filled in; a fresh copy."""
    return yaml.safe_load(_resolved(spec, profile))


def lookup(tree: Any, path: str) -> Any:
    """The value at a dotted field path (a KeyError names the missing step)."""
    for key in path.split("."):
        tree = tree[key]
    return tree


def leaves(tree: Any, prefix: str = "") -> dict[str, Any]:
    """Every leaf of nested mappings by dotted path (lists are leaves)."""
    if not isinstance(tree, dict):
        return {prefix: tree}
    out: dict[str, Any] = {}
    for key, value in tree.items():
        out.update(leaves(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def changed_leaves(spec: Path, profile: str, base: str | None = None) -> set[str]:
    """The dotted paths whose values differ between `profile` and `base` (the profiles section aside)."""
    a, b = leaves(resolved(spec, base)), leaves(resolved(spec, profile))
    return {p for p in a.keys() | b.keys() if a.get(p) != b.get(p) and not p.startswith("profiles.")}


def spec_show(spec: Path, profile: str) -> tuple[dict[str, Any], str]:
    """`python -m abstractor spec show SPEC -p PROFILE` in a subprocess: the resolved spec parsed, and
    its text before the profiles it declares."""
    env = {**os.environ, "COLUMNS": "200", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-m", "abstractor", "spec", "show", str(spec), "-p", profile],
                          capture_output=True, text=True, env=env, check=False, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    own = done.stdout.split("\nprofiles:\n")[0]
    return yaml.safe_load(own), own
