"""Training windows streamed from a dataset with bounded memory, in fixed-ratio regime sub-batches.

Memory bound: the projected episodes held in an LRU cache never exceed `cache_bytes` (default
256 MiB) plus one episode, whatever the dataset size; a batch adds batch × (window + 1) × token width
floats. Episodes are read from zarr when they are not cached.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from abstractor.data.reader import Dataset
from abstractor.dynamics.projection import Normalization, Projection
from abstractor.errors import UsageError


class EpisodeCache:
    """Projected episodes (z, a) in float32, least recently used evicted beyond `max_bytes`."""

    def __init__(self, dataset: Dataset, projection: Projection, max_bytes: int = 256 << 20) -> None:
        self.dataset = dataset
        self.projection = projection
        self.max_bytes = max_bytes
        self.bytes = 0
        self._items: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self.loads = 0

    def get(self, episode_id: int) -> tuple[np.ndarray, np.ndarray]:
        item = self._items.get(episode_id)
        if item is not None:
            self._items.move_to_end(episode_id)
            return item
        item = self.projection.project(self.dataset, episode_id)
        self.loads += 1
        self._items[episode_id] = item
        self.bytes += item[0].nbytes + item[1].nbytes
        while self.bytes > self.max_bytes and len(self._items) > 1:
            _, old = self._items.popitem(last=False)
            self.bytes -= old[0].nbytes + old[1].nbytes
        return item


@dataclass
class Batch:
    """Normalized model inputs and targets.

    Attributes:
        tokens: [z, a, c] per position. Shape: (batch, window, n_state + n_action + n_context).
        targets: Normalized residuals (z[t+1] − z[t] − μ_Δ) / σ_Δ. Shape: (batch, window, n_state).
        regime: Index into the sampler's regime list per row. Shape: (batch,).
    """

    tokens: torch.Tensor
    targets: torch.Tensor
    regime: torch.Tensor


def make_tokens(
    z: np.ndarray, a: np.ndarray, code: Sequence[float], norm: Mapping[str, np.ndarray]
) -> np.ndarray:
    """Normalized tokens of one or many sequences. z: (..., T, n_state), a: (..., T, n_action)."""
    zn = (z - norm["state_mean"]) / norm["state_std"]
    an = (a - norm["action_mean"]) / norm["action_std"]
    c = np.broadcast_to(np.asarray(code, dtype=np.float32), (*z.shape[:-1], len(code)))
    return np.concatenate([zn, an, c], axis=-1).astype(np.float32)


def split_batch(batch_size: int, mix: Mapping[str, float]) -> dict[str, int]:
    """Rows per regime: `mix` fractions of `batch_size`, largest remainder, every regime at least 1."""
    raw = {r: batch_size * f for r, f in mix.items()}
    rows = {r: max(1, int(np.floor(v))) for r, v in raw.items()}
    for r in sorted(raw, key=lambda r: raw[r] - np.floor(raw[r]), reverse=True):
        if sum(rows.values()) >= batch_size:
            break
        rows[r] += 1
    return rows


class WindowSampler:
    """Draws windows of `window` transitions uniformly over all valid positions of each regime.

    Args:
        cache: Source of projected episodes.
        norm: Normalization statistics.
        episodes: Episode ids per regime (training split).
        mix: Fraction of each batch per regime (keys ⊆ `episodes`).
        batch_size: Rows per batch.
        window: Transitions per row (the model's training context).
        seed: Seeds the generator; its state is `state()` / `set_state()` for resuming.
        episode_weights: Multiplies each listed episode's chance of being drawn (default 1): an
            episode is drawn in proportion to its valid window starts times its weight.
    """

    def __init__(
        self,
        cache: EpisodeCache,
        norm: Normalization,
        episodes: Mapping[str, Sequence[int]],
        mix: Mapping[str, float],
        batch_size: int,
        window: int,
        seed: int,
        episode_weights: Mapping[int, float] | None = None,
    ) -> None:
        self.cache, self.window = cache, window
        self.norm = norm.arrays()
        self.regimes = tuple(mix)
        self.rows = split_batch(batch_size, mix)
        self.codes = {r: cache.projection.context_codes[r] for r in self.regimes}
        self.rng = np.random.default_rng(seed)
        self.ids: dict[str, np.ndarray] = {}
        self.weights: dict[str, np.ndarray] = {}
        lengths = {record.id: record.length for record in cache.dataset.episodes}
        for regime in self.regimes:
            ids = np.array([i for i in episodes.get(regime, ()) if lengths[i] > window], dtype=np.int64)
            if ids.size == 0:
                raise UsageError(
                    f"regime '{regime}' has no training episode longer than the window of {window} steps"
                )
            starts = np.array([lengths[i] - window for i in ids], dtype=np.float64)
            if episode_weights is not None:
                starts *= np.array([episode_weights.get(int(i), 1.0) for i in ids], dtype=np.float64)
            self.ids[regime] = ids
            self.weights[regime] = starts / starts.sum()

    def state(self) -> dict[str, object]:
        """The generator state (JSON-serialisable)."""
        return dict(self.rng.bit_generator.state)

    def set_state(self, state: dict[str, object]) -> None:
        self.rng.bit_generator.state = state

    def sample(self) -> Batch:
        tokens, targets, regimes = [], [], []
        delta_mean, delta_std = self.norm["delta_mean"], self.norm["delta_std"]
        for k, regime in enumerate(self.regimes):
            picks = self.rng.choice(self.ids[regime], size=self.rows[regime], p=self.weights[regime])
            for episode_id in picks:
                z, a = self.cache.get(int(episode_id))
                start = int(self.rng.integers(0, len(z) - self.window))
                zw, aw = z[start : start + self.window + 1], a[start : start + self.window]
                tokens.append(make_tokens(zw[:-1], aw, self.codes[regime], self.norm))
                targets.append((zw[1:] - zw[:-1] - delta_mean) / delta_std)
                regimes.append(k)
        return Batch(
            torch.from_numpy(np.stack(tokens)),
            torch.from_numpy(np.stack(targets).astype(np.float32)),
            torch.tensor(regimes),
        )
