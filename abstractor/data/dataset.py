"""The on-disk dataset: a zarr v3 directory store, written atomically and read back validated.

Layout of ``runs/<spec>/data-<key>/``::

    dataset.zarr/
      zarr.json                 root attributes (see `abstractor.data.metadata.root_attrs`);
                                "complete" is false until every episode and the index are written
      episodes/<id:06d>/        one group per episode; attributes: its `EpisodeRecord` plus
                                "terminated_reason" and "discarded" (reasons of the discarded attempts)
        signals                 (T, n_signals) float64, the whole signal catalog, catalog order
        commands                (T, n_commands) float64, the command applied at each sample
      index/                    written last: one (N,) array per `EpisodeRecord` field; string fields
                                are codes into the lists in the index group's attributes
    .partial/                   work in progress, removed when the dataset is complete
    .lock                       held by the process collecting into this directory

An episode is written under ``.partial/<id>`` and renamed into ``episodes/`` when complete, so
``episodes/`` only ever holds whole episodes. Metadata is plain JSON and data is float64 with a
fixed codec, so equal data gives byte-identical files.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from abstractor.errors import UsageError

if TYPE_CHECKING:  # zarr is imported where it is used: collection workers never load it (0.4 s each)
    import zarr
    from zarr.codecs import BloscCodec

FORMAT = "abstractor.dataset"
FORMAT_VERSION = 1
CHUNK_ROWS = 4096
"""Samples per chunk along time; shorter episodes are one chunk."""
PARTIAL = ".partial"
ROOT_ENTRIES = frozenset({"zarr.json", "episodes", "index"})
REQUIRED_ATTRS = {
    "format": str, "format_version": int, "complete": bool, "collection_key": str,
    "signals": list, "commands": list, "regimes": list, "episodes": int, "sample_dt": float,
}  # fmt: skip


@dataclass(frozen=True)
class EpisodeRecord:
    """One row of the episode index.

    Attributes:
        id: Global episode id, 0..N-1.
        regime: Regime name.
        split: "train" or "val".
        family: Maneuver family.
        length: Number of samples T (T-1 transitions).
        seed: Seed of the kept attempt.
        attempt: Attempts discarded before it.
        terminated: The backend ended it early.
    """

    id: int
    regime: str
    split: str
    family: str
    length: int
    seed: int
    attempt: int
    terminated: bool


INDEX_CODED = ("regime", "split", "family")
"""Index fields stored as int32 codes into the lists named like them in the index attributes."""


def episode_name(episode_id: int) -> str:
    """The group name of an episode: its id, zero-padded to 6 digits."""
    return f"{episode_id:06d}"


def _codec() -> BloscCodec:
    from zarr.codecs import BloscCodec

    return BloscCodec(cname="zstd", clevel=5, shuffle="shuffle")


def _open(path: Path) -> zarr.Group:
    import zarr
    from zarr.storage import LocalStore

    return zarr.open_group(store=LocalStore(path, read_only=True), mode="r", zarr_format=3)


def read_root(path: Path) -> dict[str, Any]:
    """The validated root attributes of the dataset at `path`; never writes.

    Raises:
        UsageError: `path` is not a readable abstractor dataset of this format version.
    """
    if not path.is_dir():
        raise UsageError(f"{path} is not an abstractor dataset (not a directory)")
    try:
        attrs = _open(path).attrs.asdict()
    except Exception as exc:
        raise UsageError(
            f"{path} is not an abstractor dataset (its zarr metadata is unreadable: {_reason(exc)})"
        ) from None
    if attrs.get("format") != FORMAT:
        raise UsageError(f"{path} is not an abstractor dataset (its root attributes lack format '{FORMAT}')")
    if attrs.get("format_version") != FORMAT_VERSION:
        raise UsageError(
            f"{path} has dataset format version {attrs.get('format_version')!r}; this abstractor reads "
            f"version {FORMAT_VERSION}"
        )
    for key, kind in REQUIRED_ATTRS.items():
        value = attrs.get(key)
        if not isinstance(value, kind) and not (kind is float and isinstance(value, int)):
            raise UsageError(
                f"{path} is a corrupt dataset: root attribute '{key}' is missing or not a {kind.__name__}"
            )
    return attrs


def read_episode(
    path: Path, name: str, n_signals: int, n_commands: int
) -> tuple[EpisodeRecord, dict[str, Any]]:
    """The record and other attributes of episode group `episodes/<name>`, after checking its arrays.

    Raises:
        UsageError: the group is unreadable or inconsistent.
    """
    import zarr

    where = f"{path} is a corrupt dataset: episode {name}"
    try:
        group = _open(path / "episodes" / name)
        attrs: dict[str, Any] = dict(group.attrs.asdict())
        record = EpisodeRecord(**{f.name: attrs.pop(f.name) for f in fields(EpisodeRecord)})
        for f in fields(EpisodeRecord):  # f.type is the annotation's text: "int", "str" or "bool"
            value = getattr(record, f.name)
            if type(value).__name__ != f.type:
                raise TypeError(f"attribute '{f.name}' is {value!r}, not a {f.type}")
        if not isinstance(attrs.get("discarded"), list) or not isinstance(
            attrs.get("terminated_reason"), str
        ):
            raise KeyError("discarded or terminated_reason")
        arrays = {key: group[key] for key in ("signals", "commands")}
    except Exception as exc:
        raise UsageError(f"{where} is unreadable ({_reason(exc)})") from None
    if episode_name(record.id) != name:
        raise UsageError(f"{where} holds episode id {record.id!r}")
    for key, width in (("signals", n_signals), ("commands", n_commands)):
        array = arrays[key]
        if (
            not isinstance(array, zarr.Array)
            or array.shape != (record.length, width)
            or array.dtype != np.float64
        ):
            shape = getattr(array, "shape", None)
            raise UsageError(
                f"{where} has {key} of shape {shape}; expected ({record.length}, {width}) float64"
            )
    return record, attrs


class DatasetWriter:
    """Writes a dataset atomically: only this object (in the collecting process) writes.

    Args:
        path: The ``dataset.zarr`` directory; its parent holds ``.partial/``.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.partial = path.parent / PARTIAL

    def clear_partial(self) -> None:
        """Delete work in progress left by an interrupted run."""
        shutil.rmtree(self.partial, ignore_errors=True)
        self.partial.mkdir(parents=True)

    def _group(self, name: str, attrs: dict[str, Any]) -> tuple[Path, zarr.Group]:
        import zarr
        from zarr.storage import LocalStore

        tmp = self.partial / name
        shutil.rmtree(tmp, ignore_errors=True)
        return tmp, zarr.create_group(store=LocalStore(tmp), attributes=attrs, zarr_format=3)

    def create(self, attrs: dict[str, Any]) -> None:
        """Create the empty dataset with root attributes `attrs` (the path must not exist)."""
        tmp, root = self._group("root", attrs)
        root.create_group("episodes")
        os.rename(tmp, self.path)

    def write_episode(
        self, record: EpisodeRecord, signals: np.ndarray, commands: np.ndarray, extra: dict[str, Any]
    ) -> None:
        """Write one episode and move it into place.

        Args:
            record: Its index row.
            signals: Shape: (T, n_signals), float64.
            commands: Shape: (T, n_commands), float64.
            extra: More attributes of the episode group (JSON values).
        """
        name = episode_name(record.id)
        tmp, group = self._group(name, {**asdict(record), **extra})
        for key, data, dims in (("signals", signals, "signal"), ("commands", commands, "command")):
            array = group.create_array(
                key,
                shape=data.shape,
                dtype="float64",
                chunks=(min(len(data), CHUNK_ROWS), data.shape[1]),
                compressors=_codec(),
                fill_value=0.0,
                dimension_names=("time", dims),
            )
            array[...] = np.ascontiguousarray(data, dtype=np.float64)
        os.rename(tmp, self.path / "episodes" / name)

    def finish(self, records: list[EpisodeRecord], root_attrs: dict[str, Any]) -> None:
        """Write the index of `records` (sorted by id), then the final root attributes, atomically."""
        records = sorted(records, key=lambda r: r.id)
        vocab = {key: sorted({getattr(r, key) for r in records}) for key in INDEX_CODED}
        tmp, index = self._group("index", vocab)
        for f in fields(EpisodeRecord):
            if f.name in INDEX_CODED:
                codes = {value: i for i, value in enumerate(vocab[f.name])}
                values = np.array([codes[getattr(r, f.name)] for r in records], dtype=np.int32)
            else:
                values = np.array([getattr(r, f.name) for r in records], dtype=np.int64)
            array = index.create_array(
                f.name, shape=values.shape, dtype=values.dtype, chunks=(max(1, min(len(values), 65536)),),
                compressors=_codec(), fill_value=0, dimension_names=("episode",),
            )  # fmt: skip
            array[...] = values
        shutil.rmtree(self.path / "index", ignore_errors=True)
        os.rename(tmp, self.path / "index")
        tmp, _ = self._group("root", root_attrs)
        os.replace(tmp / "zarr.json", self.path / "zarr.json")
        shutil.rmtree(self.partial)


def read_index(path: Path, expected: int) -> list[EpisodeRecord]:
    """The episode index of a complete dataset, in id order.

    Raises:
        UsageError: the index is missing, unreadable or does not list `expected` episodes.
    """
    try:
        index = _open(path / "index")
        vocab: dict[str, Any] = dict(index.attrs.asdict())
        columns: dict[str, list[Any]] = {}
        for f in fields(EpisodeRecord):
            values = np.asarray(index[f.name][...]).tolist()  # type: ignore[index]
            columns[f.name] = [vocab[f.name][code] for code in values] if f.name in INDEX_CODED else values
        if any(len(column) != expected for column in columns.values()):
            raise ValueError(f"it does not list {expected} episodes")
        rows = [EpisodeRecord(**{key: column[i] for key, column in columns.items()}) for i in range(expected)]
    except Exception as exc:
        raise UsageError(f"{path} is a corrupt dataset: its index is unreadable ({_reason(exc)})") from None
    if [row.id for row in rows] != list(range(expected)):
        raise UsageError(f"{path} is a corrupt dataset: its index does not list episodes 0..{expected - 1}")
    return [EpisodeRecord(**{**asdict(row), "terminated": bool(row.terminated)}) for row in rows]


def _reason(exc: Exception) -> str:
    """An exception as one short line for an error message."""
    lines = str(exc).strip().splitlines() or [""]
    text = f"{type(exc).__name__}: {lines[0]}"
    return text if len(text) <= 160 else text[:157] + "..."
