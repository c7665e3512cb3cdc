"""The first two levels of the validation hierarchy: one-step error and open-loop rollout error.

Level 1 (one-step): teacher-forced residual error on held-out windows, per regime and per channel.
Level 2 (open-loop): each held-out episode is seeded with its first `context` recorded states and then
driven by its recorded actions, the model's predictions fed back (ẑ_{t+1} = ẑ_t + Δẑ_t). The derived
trajectory output (planar pose, end-effector) is integrated from the predicted and from the recorded
states alike, and compared by err/dist = traj_rmse / mean ground-truth path length.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
import torch

from abstractor import registry as reg
from abstractor.contracts.derived import Derived
from abstractor.contracts.model import DynamicsModel
from abstractor.data.reader import Dataset
from abstractor.dynamics.metrics import balanced_score, barely_moves, err_per_distance
from abstractor.dynamics.projection import Normalization, Projection
from abstractor.dynamics.sampler import EpisodeCache, make_tokens
from abstractor.dynamics.streaming import Mode, make_streamer
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.spec import AbstractionSpec


@dataclass
class EvalEpisodes:
    """Held-out episodes of one regime, padded to a common length.

    Attributes:
        ids: Episode ids. Shape: (E,).
        z: States. Shape: (E, T, n_state).
        a: Actions. Shape: (E, T, n_action).
        length: Valid samples per episode. Shape: (E,).
    """

    ids: list[int]
    z: torch.Tensor
    a: torch.Tensor
    length: torch.Tensor


def round_robin(dataset: Dataset, regime: str, count: int, split: str = "val") -> list[int]:
    """Up to `count` episode ids of `regime`, taken in turn from each maneuver family."""
    by_family: dict[str, list[int]] = {}
    for record in dataset.select(split=split, regime=regime):
        by_family.setdefault(record.family, []).append(record.id)
    picked: list[int] = []
    queues = [by_family[f] for f in sorted(by_family)]
    while len(picked) < count and any(queues):
        for queue in queues:
            if queue and len(picked) < count:
                picked.append(queue.pop(0))
    return picked


def load_episodes(cache: EpisodeCache, ids: Sequence[int]) -> EvalEpisodes:
    series = [cache.get(i) for i in ids]
    longest = max(len(z) for z, _ in series)
    z = np.zeros((len(ids), longest, cache.projection.n_state), dtype=np.float32)
    a = np.zeros((len(ids), longest, cache.projection.n_action), dtype=np.float32)
    for k, (zk, ak) in enumerate(series):
        z[k, : len(zk)], a[k, : len(ak)] = zk, ak
    lengths = torch.tensor([len(zk) for zk, _ in series])
    return EvalEpisodes(list(ids), torch.from_numpy(z), torch.from_numpy(a), lengths)


@torch.no_grad()
def dataset_episodes(
    dataset: Dataset, projection: Projection, split: str | None = None
) -> dict[str, EvalEpisodes]:
    """Per regime, every episode of `dataset` (of one split, or all) loaded through `projection`."""
    cache = EpisodeCache(dataset, projection)
    out = {}
    for regime in dataset.regimes:
        ids = [e.id for e in dataset.select(split=split, regime=regime)]
        if ids:
            out[regime] = load_episodes(cache, ids)
    return out


def open_loop(
    model: DynamicsModel,
    norm: Normalization,
    z: torch.Tensor,
    a: torch.Tensor,
    code: Sequence[float],
    seed_len: int,
    steps: int,
    mode: Mode = "auto",
    bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
    integrate: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
) -> torch.Tensor:
    """Roll the model open-loop from recorded history, driven by recorded actions.

    Args:
        z: Recorded states; the first `seed_len` seed the rollout. Shape: (E, ≥ seed_len + steps, n).
        a: Recorded actions. Shape: like z with n_action.
        seed_len: Recorded states fed before predictions start.
        steps: Predicted steps.
        mode: How the model is stepped (`abstractor.dynamics.streaming.make_streamer`); streaming and
            recomputing the receptive field give the same rollout.
        bounds: (low, high) each predicted state is clipped into (`Projection.state_bounds`).
        integrate: (z_t, ẑ_{t+1}) -> ẑ_{t+1} with the integrated channels filled in, applied before the
            bounds (`Projection.integrate` at the spec's sample_dt).

    Returns:
        Seed states followed by predictions. Shape: (E, seed_len + steps, n_state).
    """
    stats = {k: torch.from_numpy(v) for k, v in norm.arrays().items()}
    pred = z[:, : seed_len + steps].clone()
    c = torch.tensor(list(code), dtype=torch.float32)
    an = (a - stats["action_mean"]) / stats["action_std"]

    def tokens(lo: int, hi: int) -> torch.Tensor:
        zn = (pred[:, lo:hi] - stats["state_mean"]) / stats["state_std"]
        return torch.cat([zn, an[:, lo:hi], c.expand(*zn.shape[:2], len(c))], dim=-1)

    streamer = make_streamer(model, len(z), mode)
    streamer.reset(torch.arange(len(z)), tokens(0, seed_len - 1))
    for t in range(seed_len - 1, seed_len - 1 + steps):
        delta = streamer.step(tokens(t, t + 1)[:, 0]) * stats["delta_std"] + stats["delta_mean"]
        pred[:, t + 1] = pred[:, t] + delta
        if integrate is not None:
            pred[:, t + 1] = integrate(pred[:, t], pred[:, t + 1])
        if bounds is not None:
            pred[:, t + 1] = torch.clamp(pred[:, t + 1], *bounds)
    return pred


def trajectory_plugin(spec: AbstractionSpec) -> tuple[str, Derived, list[str], list[int]]:
    """The derived output used for rollout error: (name, plugin, input channels, position columns)."""
    names = [spec.selection.trajectory] if spec.selection.trajectory else list(spec.derived)
    for name in names:
        section = spec.derived[name]
        info = reg.derived.get(section.plugin)
        plugin: Derived = info.obj(validate_params(info.params, section.params), spec.sample_dt)
        outputs = plugin.outputs()
        if "x" in outputs and "y" in outputs:
            positions = [outputs.index(k) for k in ("x", "y", "z") if k in outputs]
            return name, plugin, [section.inputs[k] for k in plugin.inputs()], positions
    raise UsageError(
        f"spec '{spec.name}' has no derived output with x and y outputs to measure rollout error on; "
        "add one (e.g. planar_pose) or set selection.trajectory"
    )


def integrate(plugin: Derived, channels: torch.Tensor, start: int) -> torch.Tensor:
    """Derived outputs from position `start` on, starting from zeros. channels: (E, T, n_inputs)."""
    n_out = len(plugin.outputs())
    plugin.reset(torch.zeros(channels.shape[0], n_out, dtype=channels.dtype))
    return torch.stack([plugin.step(channels[:, t]) for t in range(start, channels.shape[1])], dim=1)


@dataclass
class RolloutReport:
    """Level-2 result of one checkpoint."""

    err_per_distance: dict[str, dict[float, float]] = field(default_factory=dict)
    traj_rmse: dict[str, dict[float, float]] = field(default_factory=dict)
    mean_distance: dict[str, dict[float, float]] = field(default_factory=dict)
    barely_moving: dict[str, float] = field(default_factory=dict)
    score: float = math.nan


def evaluate_rollouts(
    spec: AbstractionSpec,
    model: DynamicsModel,
    projection: Projection,
    norm: Normalization,
    episodes: Mapping[str, EvalEpisodes],
) -> tuple[RolloutReport, dict[str, dict[str, torch.Tensor]]]:
    """Open-loop err/dist per regime at every horizon of the spec, and the balanced score S.

    Returns:
        The report and, per regime, the predicted and true trajectories of the longest horizon
        (keys "pred_xy", "true_xy", "pred_z", "true_z", "valid") for plots.
    """
    _, plugin, inputs, positions = trajectory_plugin(spec)
    names = list(projection.state_names) + list(projection.action_names)
    columns = [names.index(name) for name in inputs]
    dt = spec.sample_dt
    seed_len = model.context_length
    horizons = spec.selection.horizons_s
    steps = round(max(horizons) / dt)
    report = RolloutReport()
    traces: dict[str, dict[str, torch.Tensor]] = {}
    model.eval()
    for regime, ep in episodes.items():
        available = int(ep.length.max()) - seed_len
        n = max(1, min(steps, available))
        pad = seed_len + n - ep.z.shape[1]
        z, a = ep.z, ep.a
        if pad > 0:
            z = torch.cat([z, z[:, -1:].expand(-1, pad, -1)], dim=1)
            a = torch.cat([a, torch.zeros(a.shape[0], pad, a.shape[2])], dim=1)
        pred = open_loop(model, norm, z, a, projection.context_codes[regime], seed_len, n,
                         bounds=projection.state_bounds(), integrate=partial(projection.integrate, dt=dt))  # fmt: skip
        truth = z[:, : seed_len + n]
        pred_xy = integrate(
            plugin, torch.cat([pred, a[:, : seed_len + n]], -1)[..., columns].double(), seed_len
        )
        true_xy = integrate(
            plugin, torch.cat([truth, a[:, : seed_len + n]], -1)[..., columns].double(), seed_len
        )
        pred_xy, true_xy = pred_xy[..., positions], true_xy[..., positions]
        valid = torch.arange(seed_len, seed_len + n)[None, :] < ep.length[:, None]
        report.err_per_distance[regime], report.traj_rmse[regime], report.mean_distance[regime] = {}, {}, {}
        for horizon in horizons:
            h = min(round(horizon / dt), n)
            result = err_per_distance(
                pred_xy[:, :h], true_xy[:, :h], valid[:, :h], min_distance=spec.selection.min_distance_m
            )
            report.err_per_distance[regime][horizon] = float(result.err_per_distance)
            report.traj_rmse[regime][horizon] = float(result.traj_rmse)
            report.mean_distance[regime][horizon] = float(result.mean_distance)
        report.barely_moving[regime] = float(barely_moves(pred_xy, true_xy, valid=valid).float().mean())
        traces[regime] = {
            "pred_xy": pred_xy,
            "true_xy": true_xy,
            "pred_z": pred,
            "true_z": truth,
            "valid": valid,
        }
    first = horizons[0]
    weights = spec.selection.balance or {r: 1 / len(episodes) for r in episodes}
    score = balanced_score({r: v[first] for r, v in report.err_per_distance.items()}, dict(weights))
    # Guard: a model whose predicted paths are mostly far shorter than the truth does not get selected.
    if any(fraction > 0.5 for fraction in report.barely_moving.values()):
        score = math.inf
    report.score = float(score)
    return report, traces


def teacher_forced_windows(
    ep: EvalEpisodes, window: int, codes: Any, stats: Mapping[str, np.ndarray]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """Every episode cut into back-to-back windows of `window` samples, each with its next-state
    targets: what a teacher-forced (one-step) evaluation feeds the model.

    Args:
        ep: One regime's episodes.
        window: Samples per window (the model's context); the last partial window is left out.
        codes: The regime's context codes (`Projection.context_codes[regime]`).
        stats: `Normalization.arrays()`.

    Returns:
        (states, tokens, targets): the raw states (float64), the tokens, and the normalized residuals
        (z_{t+1} − z_t − mean) / std (float32), or None when no episode is longer than `window`.
        Shape: (n_windows, window, n_state | token_dim | n_state).
    """
    states, tokens, targets = [], [], []
    for k in range(len(ep.ids)):
        length = int(ep.length[k])
        z, a = ep.z[k, :length].numpy(), ep.a[k, :length].numpy()
        for start in range(0, length - window, window):
            now = z[start : start + window]
            states.append(now)
            tokens.append(make_tokens(now, a[start : start + window], codes, stats))
            targets.append(
                (z[start + 1 : start + window + 1] - now - stats["delta_mean"]) / stats["delta_std"]
            )
    if not tokens:
        return None
    return (torch.from_numpy(np.stack(states)), torch.from_numpy(np.stack(tokens)),
            torch.from_numpy(np.stack(targets).astype(np.float32)))  # fmt: skip


@torch.no_grad()
def one_step_errors(
    model: DynamicsModel,
    projection: Projection,
    norm: Normalization,
    episodes: Mapping[str, EvalEpisodes],
    weights: torch.Tensor,
    loss_fn: str,
    huber_delta: float,
    dt: float | None = None,
) -> dict[str, dict[str, float]]:
    """Level 1: teacher-forced loss per regime, and per-channel RMSE of Δz in physical units.

    With `dt`, the deltas of integrated channels (`Projection.integrals`) are the trapezoidal steps from
    the predicted rates, as rollouts take them, not the model's own (untrained) outputs.

    Returns:
        regime -> {"loss": weighted loss, "<channel>": RMSE of its one-step delta}.
    """
    stats = norm.arrays()
    out: dict[str, dict[str, float]] = {}
    model.eval()
    for regime, ep in episodes.items():
        windows = teacher_forced_windows(ep, model.context_length, projection.context_codes[regime], stats)
        if windows is None:
            continue
        states, tokens, target = windows
        pred = model(tokens)
        if dt is not None and projection.integrals:
            mean, std = (torch.from_numpy(stats[k]) for k in ("delta_mean", "delta_std"))
            stepped = projection.integrate(states, states + pred * std + mean, dt)
            pred = (stepped - states - mean) / std
        out[regime] = {"loss": float(residual_loss(pred, target, weights, loss_fn, huber_delta))}
        rmse = ((pred - target) ** 2).mean(dim=(0, 1)).sqrt() * torch.from_numpy(stats["delta_std"])
        out[regime].update({name: float(v) for name, v in zip(projection.state_names, rmse, strict=True)})
    return out


@torch.no_grad()
def one_step_derived_rmse(
    spec: AbstractionSpec,
    model: DynamicsModel,
    projection: Projection,
    norm: Normalization,
    episodes: Mapping[str, EvalEpisodes],
) -> dict[str, float]:
    """Level 1 in the trajectory output's units: the RMSE of its position one step ahead, teacher-forced.

    For each sample t+1 of the held-out windows, the trajectory plugin (`trajectory_plugin`; the
    arm's end-effector FK, a vehicle's pose) is started from its true output at t and stepped once with
    the predicted next state, and once with the recorded one; the RMSE is over the Euclidean distance of
    their positions (m), pooled over the regime's samples. The paper reports this for the arm (1.2 mm).

    Returns:
        regime -> RMSE (m); regimes without a window longer than the context are left out.
    """
    _, plugin, inputs, positions = trajectory_plugin(spec)
    names = list(projection.state_names) + list(projection.action_names)
    columns = [names.index(name) for name in inputs]
    stats = norm.arrays()
    mean, std = (torch.from_numpy(stats[k]).double() for k in ("delta_mean", "delta_std"))
    window = model.context_length
    out: dict[str, float] = {}
    model.eval()
    for regime, ep in episodes.items():
        codes = projection.context_codes[regime]
        squared: list[torch.Tensor] = []
        for k in range(len(ep.ids)):
            length = int(ep.length[k])
            z, a = ep.z[k, :length].double(), ep.a[k, :length].double()
            starts = list(range(0, length - window, window))
            if not starts:
                continue
            now = torch.stack([z[s : s + window] for s in starts])  # (N, W, n_state)
            tokens = torch.from_numpy(np.stack([make_tokens(z[s : s + window].numpy(), a[s : s + window].numpy(),
                                                            codes, stats) for s in starts])).float()  # fmt: skip
            pred = projection.integrate(now, now + model(tokens).double() * std + mean, spec.sample_dt)
            after = torch.stack(
                [torch.arange(s + 1, s + window + 1) for s in starts]
            )  # (N, W): samples t + 1
            truth_all = integrate(plugin, torch.cat([z, a], dim=-1)[None, :, columns], 0)[
                0
            ]  # (length, n_out)
            channels = torch.cat([pred, a[after]], dim=-1)[..., columns].reshape(-1, len(columns))
            plugin.reset(truth_all[after - 1].reshape(-1, truth_all.shape[-1]))
            stepped = plugin.step(channels)[:, positions]
            true = truth_all[after].reshape(-1, truth_all.shape[-1])[:, positions]
            squared.append(((stepped - true) ** 2).sum(dim=-1))
        if squared:
            out[regime] = float(torch.cat(squared).mean().sqrt())
    return out


def residual_loss(
    pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor, loss_fn: str, huber_delta: float
) -> torch.Tensor:
    """Huber or MSE on the normalized residual scaled by √w_j, mean over positions and channels."""
    scale = weights.sqrt()
    if loss_fn == "huber":
        return torch.nn.functional.huber_loss(pred * scale, target * scale, delta=huber_delta)
    return torch.nn.functional.mse_loss(pred * scale, target * scale)
