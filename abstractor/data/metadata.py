"""What a dataset is of: its collection key, its path, its root attributes, its complete episodes.

The root attributes make a dataset self-describing: format and version, the collection key and
the full spec that created it, the backend (plugin, params, version), the excitation, the whole
signal catalog (names, units, kinds, circular flags, bounds, descriptions), the command names,
every regime with its context values and held-out flag, sample_dt, warm-up, seed and val_ratio.
They hold nothing that varies between runs of the same spec (no timestamps, no host names): the
`--workers` option changes nothing on disk (``-o collection.workers=N`` does, as part of the spec).
A dataset keeps the attributes it was created with when a run under an equal key resumes it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from abstractor import registry as reg
from abstractor.contracts.backend import Backend
from abstractor.data.dataset import (
    FORMAT,
    FORMAT_VERSION,
    ROOT_ENTRIES,
    EpisodeRecord,
    episode_name,
    read_episode,
)
from abstractor.data.episodes import PlannedEpisode, episode_seed
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.runs import (
    COLLECTION_EXCLUDED,
    COLLECTION_SECTIONS,
    DEFAULT_RUNS_DIR,
    spec_hash,
    stage_dir,
    stage_key,
)
from abstractor.spec.models import AbstractionSpec, Collection

KEY_EXCLUDED = ("collection.max_discarded",)
"""Collection settings that decide whether collection goes on, not what it writes."""


def require_collection(spec: AbstractionSpec) -> Collection:
    """The spec's collection section.

    Raises:
        UsageError: the spec has none.
    """
    if spec.collection is None:
        raise UsageError(f"spec '{spec.name}' has no collection section; add one to collect data")
    return spec.collection


def collection_key(spec: AbstractionSpec) -> str:
    """The key of the collection stage.

    It hashes the collection's spec sections (without settings that change no data), the format, the
    backend's `version` and, per regime, `Backend.fingerprint` (for the MuJoCo backends: the generated
    MJCF, the numbers the simulator is built from and MuJoCo's version).
    """
    info = reg.backends.get(spec.backend.plugin)
    backend: Backend = info.obj(validate_params(info.params, spec.backend.params))
    fingerprints = {
        name: backend.fingerprint(validate_params(backend.regime_params, regime.backend))
        for name, regime in sorted(spec.regimes.items())
    }
    extra = {
        "backend_version": str(backend.version),
        "backend_fingerprints": fingerprints,
        "format": f"{FORMAT}/{FORMAT_VERSION}",
    }
    exclude = (*COLLECTION_EXCLUDED, *KEY_EXCLUDED)
    return stage_key(spec, COLLECTION_SECTIONS, exclude=exclude, extra=extra)


def dataset_path(spec: AbstractionSpec, runs_dir: str | Path = DEFAULT_RUNS_DIR) -> Path:
    """``<runs_dir>/<spec.name>/data-<key>/dataset.zarr``."""
    return stage_dir(spec, "data", collection_key(spec), runs_dir) / "dataset.zarr"


def root_attrs(spec: AbstractionSpec, key: str) -> dict[str, Any]:
    """The root attributes of a new dataset of `spec` ("complete" false, "summary" null)."""
    collection = require_collection(spec)
    info = reg.backends.get(spec.backend.plugin)
    backend: Backend = info.obj(validate_params(info.params, spec.backend.params))
    einfo = reg.excitations.get(collection.excitation.plugin)
    excitation = einfo.obj(validate_params(einfo.params, collection.excitation.params))
    catalog = backend.catalog()
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "complete": False,
        "collection_key": key,
        "spec_sha256": spec_hash(spec),
        "spec": spec.model_dump(mode="json", exclude={"extends", "profiles"}),
        "backend": {
            "plugin": spec.backend.plugin,
            "params": spec.backend.params,
            "version": str(backend.version),
        },
        "excitation": {
            "plugin": collection.excitation.plugin,
            "params": collection.excitation.params,
            "families": list(excitation.families()),
        },
        "sample_dt": spec.sample_dt,
        "warmup_s": collection.warmup_s,
        "seed": collection.seed,
        "val_ratio": collection.val_ratio,
        "dtype": "float64",
        "signals": [
            {
                "name": s.name,
                "unit": s.unit,
                "kind": s.kind,
                "circular": s.circular,
                "bounds": None if s.bounds is None else list(s.bounds),
                "description": s.description,
            }
            for s in catalog
        ],
        "commands": list(catalog.of_kind("command").names),
        "regimes": [
            {
                "name": name,
                "context": dict(regime.context),
                "held_out": regime.held_out,
                "episodes": collection.episodes.get(name, 0),
            }
            for name, regime in spec.regimes.items()
        ],
        "episodes": sum(collection.episodes.values()),
        "summary": None,
    }


def complete_episodes(
    path: Path, attrs: dict[str, Any], plan: tuple[PlannedEpisode, ...], seed: int
) -> dict[int, tuple[EpisodeRecord, dict[str, Any]]]:
    """The complete episodes of an incomplete dataset, validated against the plan; never writes.

    Args:
        path: The ``dataset.zarr`` directory.
        attrs: Its validated root attributes.
        plan: The collection plan of the spec.
        seed: The collection seed.

    Returns:
        Per episode id: its record and its other attributes ("terminated_reason", "discarded").

    Raises:
        UsageError: an entry that this collection would not have written, or an inconsistent episode.
    """
    if attrs["episodes"] != len(plan):
        raise UsageError(
            f"{path} is a corrupt dataset: it plans {attrs['episodes']} episodes, not {len(plan)}"
        )
    for entry in sorted(p.name for p in path.iterdir()):
        if entry not in ROOT_ENTRIES:
            raise UsageError(
                f"{path} holds an unexpected entry '{entry}'; it is not a dataset this tool wrote"
            )
    by_name = {episode_name(p.id): p for p in plan}
    found: dict[int, tuple[EpisodeRecord, dict[str, Any]]] = {}
    episodes = path / "episodes"
    entries = sorted(p.name for p in episodes.iterdir()) if episodes.is_dir() else []
    for name in entries:
        if name == "zarr.json":
            continue
        planned = by_name.get(name)
        if planned is None:
            raise UsageError(
                f"{path} holds an unexpected entry 'episodes/{name}'; it is not a dataset of this spec"
            )
        record, extra = read_episode(path, name, len(attrs["signals"]), len(attrs["commands"]))
        if (
            (record.regime, record.split) != (planned.regime, planned.split)
            or record.seed != episode_seed(seed, record.id, record.attempt)
            or len(extra["discarded"]) != record.attempt
        ):
            raise UsageError(
                f"{path} is a corrupt dataset: episode {name} does not match the collection plan"
            )
        found[record.id] = (record, extra)
    return found
