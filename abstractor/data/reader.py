"""Reading a complete dataset: its catalog, its episode table and episodes, out of core."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from abstractor.contracts.backend import Signal, SignalCatalog
from abstractor.data.dataset import EpisodeRecord, episode_name, read_index, read_root
from abstractor.errors import UsageError

if TYPE_CHECKING:  # imported where used, as in `abstractor.data.dataset`
    import zarr


def catalog_from_attrs(signals: Sequence[dict[str, Any]]) -> SignalCatalog:
    """The `SignalCatalog` stored in a dataset's root attribute "signals"."""
    return SignalCatalog(
        tuple(
            Signal(
                name=s["name"],
                unit=s["unit"],
                description=s["description"],
                kind=s["kind"],
                circular=s["circular"],
                bounds=None if s["bounds"] is None else (float(s["bounds"][0]), float(s["bounds"][1])),
            )
            for s in signals
        )
    )


class Dataset:
    """A complete, validated dataset opened read-only; episode arrays are read on demand.

    Args:
        path: The ``dataset.zarr`` directory.
        key: The collection key it must have been collected under (`collection_key(spec)`), if any.

    Raises:
        UsageError: `path` is not a complete abstractor dataset, or not one of `key`.
    """

    def __init__(self, path: str | Path, key: str | None = None) -> None:
        self.path = Path(path)
        self.attrs: dict[str, Any] = read_root(self.path)
        if key is not None and self.attrs["collection_key"] != key:
            raise UsageError(
                f"{self.path} was collected for another spec (collection key "
                f"{self.attrs['collection_key']}, expected {key})"
            )
        if not self.attrs["complete"]:
            raise UsageError(
                f"dataset {self.path} is incomplete; run `abstractor collect` again to finish it"
            )
        try:
            self.catalog = catalog_from_attrs(self.attrs["signals"])
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise UsageError(
                f"{self.path} is a corrupt dataset: its signal catalog is unreadable ({exc})"
            ) from None
        self.command_names: tuple[str, ...] = tuple(self.attrs["commands"])
        self.episodes: tuple[EpisodeRecord, ...] = tuple(read_index(self.path, self.attrs["episodes"]))
        import zarr
        from zarr.storage import LocalStore

        self._root = zarr.open_group(store=LocalStore(self.path, read_only=True), mode="r", zarr_format=3)

    @property
    def sample_dt(self) -> float:
        """Seconds between samples."""
        return float(self.attrs["sample_dt"])

    @property
    def regimes(self) -> tuple[str, ...]:
        """Names of the regimes that have episodes, sorted."""
        return tuple(sorted({record.regime for record in self.episodes}))

    @property
    def collection_key(self) -> str:
        """The key of the collection stage that wrote it."""
        return str(self.attrs["collection_key"])

    def __len__(self) -> int:
        return len(self.episodes)

    def select(self, split: str | None = None, regime: str | None = None) -> tuple[EpisodeRecord, ...]:
        """Episodes of one split and/or one regime, in id order."""
        return tuple(
            r
            for r in self.episodes
            if (split is None or r.split == split) and (regime is None or r.regime == regime)
        )

    def arrays(self, episode_id: int) -> tuple[zarr.Array, zarr.Array]:
        """The lazy zarr arrays of an episode, for reading windows without loading it.

        Returns:
            signals of shape (T, n_signals) and commands of shape (T, n_commands).
        """
        import zarr

        record = self.episodes[episode_id]
        group = self._root[f"episodes/{episode_name(episode_id)}"]
        signals, commands = group["signals"], group["commands"]  # type: ignore[index]
        expected = ((record.length, len(self.catalog)), (record.length, len(self.command_names)))
        if not isinstance(signals, zarr.Array) or not isinstance(commands, zarr.Array):
            raise UsageError(f"{self.path} is a corrupt dataset: episode {episode_id} lacks its arrays")
        if (signals.shape, commands.shape) != expected:
            raise UsageError(f"{self.path} is a corrupt dataset: episode {episode_id} has the wrong shape")
        return signals, commands

    def episode(
        self, episode_id: int, start: int = 0, stop: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Samples ``start:stop`` of an episode.

        Returns:
            signals of shape (T, n_signals) and commands of shape (T, n_commands), float64.
        """
        signals, commands = self.arrays(episode_id)
        window = slice(start, stop)
        return np.asarray(signals[window]), np.asarray(commands[window])


def open_dataset(path: str | Path, key: str | None = None) -> Dataset:
    """Open and validate a complete dataset (see `Dataset`)."""
    return Dataset(path, key)


class CombinedDataset(Dataset):
    """Several complete datasets of one catalog read as one: episode ids run on from part to part.

    The first part is the base; `part[id]` says which part an episode comes from. Nothing is written.

    Raises:
        UsageError: the parts differ in signals, commands or sample period.
    """

    def __init__(self, parts: Sequence[Dataset]) -> None:
        base = parts[0]
        for other in parts[1:]:
            if other.catalog.names != base.catalog.names or other.command_names != base.command_names:
                raise UsageError(
                    f"{other.path} records other signals than {base.path}; they cannot be combined"
                )
            if other.sample_dt != base.sample_dt:
                raise UsageError(
                    f"{other.path} is sampled every {other.sample_dt} s, {base.path} every {base.sample_dt} s"
                )
        self.parts = tuple(parts)
        self.path = base.path
        self.attrs = dict(base.attrs)
        self.catalog = base.catalog
        self.command_names = base.command_names
        records: list[EpisodeRecord] = []
        self._where: list[tuple[int, int]] = []
        for k, part in enumerate(parts):
            for record in part.episodes:
                records.append(replace(record, id=len(records)))
                self._where.append((k, record.id))
        self.episodes = tuple(records)
        self.part = np.array([k for k, _ in self._where], dtype=np.int64)

    @property
    def collection_key(self) -> str:
        return "+".join(part.collection_key for part in self.parts)

    def arrays(self, episode_id: int) -> tuple[zarr.Array, zarr.Array]:
        k, local = self._where[episode_id]
        return self.parts[k].arrays(local)
