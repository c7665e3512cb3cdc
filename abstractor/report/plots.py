"""PNG figures of the paper's kinds: loss and rollout error per epoch, rollouts against ground truth."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch


def training_curves(
    history: Sequence[Mapping[str, Any]], selected: int, best_one_step: int, path: Path
) -> Path:
    """One-step losses and open-loop err/dist per epoch, the selected epochs marked.

    `selected`, `best_one_step` and the history's "epoch" count from 0 (`selection.json`); the figure
    numbers epochs from 1, like the progress lines and the tables.
    """
    epochs = [h["epoch"] + 1 for h in history]
    selected, best_one_step = selected + 1, best_one_step + 1
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    left.plot(epochs, [h["train_loss"] for h in history], label="train (one-step)")
    left.plot(epochs, [h["val_loss"] for h in history], label="validation (one-step)")
    left.set_yscale("log")
    left.set_xlabel("epoch")
    left.set_ylabel("loss")
    left.axvline(best_one_step, color="grey", linestyle=":", label=f"best one-step (epoch {best_one_step})")
    left.legend()
    regimes = sorted(history[-1]["err_per_distance"])
    for regime in regimes:
        horizon = next(iter(history[-1]["err_per_distance"][regime]))
        values = [100 * h["err_per_distance"][regime][horizon] for h in history]
        right.plot(epochs, values, marker="o", label=f"{regime} @ {horizon} s")
    right.axvline(selected, color="k", linestyle="--", label=f"selected (epoch {selected})")
    right.set_xlabel("epoch")
    right.set_ylabel("open-loop err/dist (%)")
    right.set_yscale("log")
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def rollout_figure(
    traces: Mapping[str, Mapping[str, torch.Tensor]],
    state_names: Sequence[str],
    path: Path,
    channels: Sequence[str] = (),
    episodes: int = 4,
) -> Path:
    """Per regime: XY paths of prediction vs truth, and a few state channels of the first episode."""
    channels = [c for c in channels if c in state_names] or list(state_names[:3])
    fig, axes = plt.subplots(len(traces), 1 + len(channels), figsize=(4 * (1 + len(channels)), 3.6 * len(traces)),
                             squeeze=False)  # fmt: skip
    for row, (regime, trace) in enumerate(traces.items()):
        ax = axes[row][0]
        for k in range(min(episodes, trace["true_xy"].shape[0])):
            valid = trace["valid"][k]
            true, pred = trace["true_xy"][k][valid], trace["pred_xy"][k][valid]
            line = ax.plot(true[:, 0], true[:, 1], linewidth=2, alpha=0.6)[0]
            ax.plot(pred[:, 0], pred[:, 1], "--", color=line.get_color())
        ax.set_title(f"{regime}: XY (solid truth, dashed NRD)")
        ax.set_aspect("equal", adjustable="datalim")
        for col, name in enumerate(channels, start=1):
            j = list(state_names).index(name)
            ax = axes[row][col]
            ax.plot(trace["true_z"][0, :, j], label="truth")
            ax.plot(trace["pred_z"][0, :, j], "--", label="NRD open-loop")
            ax.set_title(f"{regime}: {name}")
            ax.set_xlabel("step")
            ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
