"""The tracking task's transfer figures: reference vs driven XY paths per regime, the median XY RMSE bars,
and the per-episode table `transfer.csv`."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def transfer_figures(transfer: dict[str, Any], out: Path) -> list[Path]:
    """XY paths of reference and policy per regime, and the median XY RMSE bar chart with IQR."""
    results, summary = transfer["references"], transfer["summary"]
    regimes = list(summary)
    fig, axes = plt.subplots(1, len(regimes), figsize=(5 * len(regimes), 4.5), squeeze=False)
    for ax, regime in zip(axes[0], regimes, strict=True):
        for r in [r for r in results if r["regime"] == regime][:8]:
            ref, path = np.array(r["reference"]), np.array(r["path"])
            line = ax.plot(ref[:, 0], ref[:, 1], linewidth=2.5, alpha=0.35)[0]
            if len(path):
                style = "-" if r["status"] == "completed" else ":"
                ax.plot(path[:, 0], path[:, 1], style, color=line.get_color(), linewidth=1.2)
        ax.set_title(f"{regime}: reference (wide) vs policy in the simulator")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.tight_layout()
    paths_png = out / "transfer_paths.png"
    fig.savefig(paths_png, dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(1.8 * len(regimes) + 2, 3.5))
    medians = [summary[r]["median_xy_rmse"] for r in regimes]
    low = [summary[r]["median_xy_rmse"] - summary[r]["iqr_low"] for r in regimes]
    high = [summary[r]["iqr_high"] - summary[r]["median_xy_rmse"] for r in regimes]
    ax.bar(regimes, medians, yerr=[low, high], capsize=6, color="#6a8caf")
    ax.set_ylabel("median XY RMSE (m), IQR whiskers")
    ax.set_title("closed-loop transfer")
    fig.tight_layout()
    bars_png = out / "transfer_bars.png"
    fig.savefig(bars_png, dpi=100)
    plt.close(fig)
    with (out / "transfer.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            ["regime", "seed", "status", "steps", "xy_rmse", "mean_error", "final_error", "yaw_rmse"]
        )
        for r in results:
            writer.writerow([r["regime"], r["seed"], r["status"], r["steps"], r["xy_rmse"], r["mean_error"],
                             r["final_error"], r["yaw_rmse"]])  # fmt: skip
    return [paths_png, bars_png]
