"""Figures of `abstractor probe`: the ranked probes, the worst paths, and the data's action coverage."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.colors import LogNorm

if TYPE_CHECKING:
    import numpy as np

    from abstractor.probe import ProbeResult

BARS = 60
"""Probes shown in the ranking, worst first."""

PATHS = 4
"""Worst probes whose paths are drawn."""


def probe_figure(result: ProbeResult, path: Path) -> Path:
    """Bar chart of the position error of the worst probes (disagreement on a second axis) and their paths."""
    ranked = result.outcomes[:BARS]
    worst = result.outcomes[:PATHS]
    fig = plt.figure(figsize=(max(8.0, 0.22 * len(ranked) + 2), 8.5))
    grid = fig.add_gridspec(2, max(1, len(worst)), height_ratios=[1.1, 1])
    bars = fig.add_subplot(grid[0, :])
    x = list(range(len(ranked)))
    colors = ["#c0504d" if o.start == "moving" else "#4f81bd" for o in ranked]
    bars.bar(x, [o.position_error for o in ranked], color=colors)
    bars.set_xticks(x, [f"{o.regime}/{o.start}: {o.label}" for o in ranked], rotation=90, fontsize=6)
    unit = "m" if not result.positions[0].endswith("/std") else "state std"
    bars.set_ylabel(f"final position error ({unit})")
    bars.set_title(f"{result.spec}: NRD vs simulator, probes held {result.seconds:g} s "
                   "(blue: from rest, red: moving)")  # fmt: skip
    spread = [o.disagreement for o in ranked]
    if any(s for s in spread):
        twin = bars.twinx()
        twin.plot(x, [float("nan") if s is None else s for s in spread], "k.", label="disagreement")
        twin.set_ylabel("ensemble disagreement (normalized Δz)")
        twin.set_ylim(bottom=0)
    for k, outcome in enumerate(worst):
        ax = fig.add_subplot(grid[1, k])
        ax.plot(outcome.path_sim[:, 0], outcome.path_sim[:, 1], "-", color="#333333", label="simulator")
        ax.plot(outcome.path_nrd[:, 0], outcome.path_nrd[:, 1], "--", color="#c0504d", label="NRD")
        ax.plot(outcome.path_sim[:1, 0], outcome.path_sim[:1, 1], "ko", markersize=3)
        ax.set_title(f"#{k + 1} {outcome.regime}/{outcome.start}\n{outcome.label}", fontsize=8)
        ax.set_xlabel(result.positions[0], fontsize=8)
        ax.set_ylabel(result.positions[1] if len(result.positions) > 1 else "", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        if k == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)
    return path


def coverage_figure(result: ProbeResult, path: Path) -> Path:
    """2-D histograms of every pair of action channels over the training episodes, the probes marked."""
    title = (f"{result.spec}: recorded action pairs of the training episodes (log counts); "
             "red x: the probes")  # fmt: skip
    return action_pairs_figure(
        result.coverage, result.actions, title, path, [o.command for o in result.outcomes]
    )


def action_pairs_figure(coverage: Mapping[str, np.ndarray], actions: Mapping[str, Mapping[str, Any]], title: str,
                        path: Path, marked: Sequence[Mapping[str, float]] = ()) -> Path:  # fmt: skip
    """2-D histograms (log counts) of every pair of action channels, with commands marked.

    Args:
        coverage: Channel name -> its recorded values (`abstractor.probe.action_coverage`).
        actions: Channel name -> {"range": [low, high], "default": value}, in the order drawn.
        title: The figure's title.
        path: The PNG written.
        marked: Commands drawn as red crosses; a channel a command does not name is at its default.
    """
    pairs = list(itertools.combinations(actions, 2))
    columns = min(3, max(1, len(pairs)))
    rows = -(-max(1, len(pairs)) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.8 * rows), squeeze=False)
    for ax in axes.flat[len(pairs) :]:
        ax.set_visible(False)
    for ax, (first, second) in zip(axes.flat, pairs, strict=False):
        u, v = coverage[first], coverage[second]
        span = [actions[first]["range"], actions[second]["range"]]
        if len(u):
            ax.hist2d(u, v, bins=30, range=span, norm=LogNorm(), cmap="viridis")
        base = (actions[first]["default"], actions[second]["default"])
        probed = {(c.get(first, base[0]), c.get(second, base[1])) for c in marked}
        probed.discard(base)
        if probed:
            pu, pv = zip(*sorted(probed), strict=True)
            ax.plot(pu, pv, "rx", markersize=7, clip_on=False)
        for limits, set_limits in ((span[0], ax.set_xlim), (span[1], ax.set_ylim)):
            pad = 0.04 * (limits[1] - limits[0])
            set_limits(limits[0] - pad, limits[1] + pad)
        ax.set_xlabel(first)
        ax.set_ylabel(second)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)
    return path
