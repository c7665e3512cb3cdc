"""Run directories and stage keys.

Every stage writes under ``<runs_dir>/<spec.name>/<stage>-<key>/``, where the key hashes only the
spec sections the stage depends on: changing ``model`` does not re-collect, changing ``task`` does
not retrain. A key is the first `KEY_LENGTH` hex digits of the sha256 of a canonical JSON text
(sorted keys, no whitespace, ASCII), so it does not depend on the order of keys in the YAML file.

Sections are dotted paths into the resolved spec; ``*`` matches every key of a mapping, e.g.
``regimes.*.backend`` selects the backend settings of every regime and nothing else of them.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from abstractor.spec.models import AbstractionSpec

KEY_LENGTH = 16
DEFAULT_RUNS_DIR = Path("runs")

COLLECTION_SECTIONS = (
    "backend",
    "regimes.*.backend",
    "regimes.*.excitation",
    "regimes.*.held_out",
    "sample_dt",
    "collection",
)
"""What a dataset depends on. Regime contexts and descriptions are labels, not data."""

COLLECTION_EXCLUDED = ("collection.workers",)
"""Inside `COLLECTION_SECTIONS` but without effect on the data."""

_MISSING = object()


def canonical_json(data: Any) -> str:
    """JSON text that is equal for equal data: sorted keys, no whitespace, ASCII only."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def _select(node: Any, path: Sequence[str]) -> Any:
    """The part of `node` at `path` (keeping the enclosing structure), or `_MISSING`."""
    if not path:
        return node
    if not isinstance(node, Mapping):
        return _MISSING
    head, rest = path[0], path[1:]
    keys = list(node) if head == "*" else [head] if head in node else []
    picked = {key: _select(node[key], rest) for key in keys}
    picked = {key: value for key, value in picked.items() if value is not _MISSING}
    return picked if picked or head == "*" else _MISSING


def _merge(into: dict[str, Any], part: Mapping[str, Any]) -> None:
    for key, value in part.items():
        if isinstance(value, Mapping) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def _drop(node: dict[str, Any], path: Sequence[str]) -> None:
    if not path:
        return
    keys = list(node) if path[0] == "*" else [path[0]]
    for key in keys:
        if key not in node:
            continue
        if len(path) == 1:
            del node[key]
        elif isinstance(node[key], dict):
            _drop(node[key], path[1:])


def stage_key(
    spec: AbstractionSpec,
    sections: Sequence[str],
    *,
    exclude: Sequence[str] = (),
    extra: Mapping[str, Any] | None = None,
) -> str:
    """The key of a stage that depends on `sections` of `spec`.

    Args:
        spec: The resolved spec.
        sections: Dotted paths of the sections the stage reads (``*`` matches any mapping key).
        exclude: Dotted paths inside `sections` that do not affect the stage's output.
        extra: Other inputs of the stage that are not in the spec (a plugin's version, a format).

    Returns:
        `KEY_LENGTH` lowercase hex digits.
    """
    data = spec.model_dump(mode="json")
    selected: dict[str, Any] = {}
    for section in sections:
        part = _select(data, section.split("."))
        if part is not _MISSING:
            _merge(selected, part)
    for path in exclude:
        _drop(selected, path.split("."))
    payload = {"spec": selected, "extra": dict(extra or {})}
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()[:KEY_LENGTH]


def spec_hash(spec: AbstractionSpec) -> str:
    """The full sha256 hex of the resolved spec (without `extends` and `profiles`, already applied)."""
    data = spec.model_dump(mode="json", exclude={"extends", "profiles"})
    return hashlib.sha256(canonical_json(data).encode()).hexdigest()


def run_dir(spec: AbstractionSpec, runs_dir: str | Path = DEFAULT_RUNS_DIR) -> Path:
    """``<runs_dir>/<spec.name>``: every stage of this abstraction writes below it."""
    return Path(runs_dir) / spec.name


def stage_dir(spec: AbstractionSpec, stage: str, key: str, runs_dir: str | Path = DEFAULT_RUNS_DIR) -> Path:
    """``<runs_dir>/<spec.name>/<stage>-<key>``."""
    return run_dir(spec, runs_dir) / f"{stage}-{key}"


def regime_variants(spec: AbstractionSpec) -> dict[str, list[str]]:
    """The generalist and one specialist per training regime, as `-o` overrides of `spec`.

    A specialist is trained, and its checkpoint selected, on its regime alone.
    """
    mix = spec.training.domain_mix or {r: 1 / len(spec.training_regimes) for r in spec.training_regimes}
    variants: dict[str, list[str]] = {"generalist": []}
    for regime in mix:
        variants[f"{regime}-only"] = [
            f"training.domain_mix={{{regime}: 1.0}}",
            f"selection.balance={{{regime}: 1.0}}",
        ]
    return variants
