"""Robot-agnostic open-loop rollout metrics, used to select checkpoints by their rollouts.

All take torch tensors laid out as (episodes, time, dims); an optional boolean mask `valid`
(episodes, time) marks the steps inside each episode's horizon (episodes of different lengths are
padded and masked). Scalars come back as Python floats.

- traj_rmse = sqrt(Σ‖Δxy‖² / number of steps), pooled over all scored episodes and steps.
- mean_distance = the mean over episodes of the ground-truth path length within the horizon.
- err/dist = traj_rmse / mean_distance, over the episodes that move at least `min_distance`.
- S = Σ_d w_d · err/dist_d over regimes d (`balanced_score`); lower is better.

Known trap: a model that barely moves can score well on err/dist when the episodes barely move, so
episodes that barely move are not scored (`min_distance`), and `barely_moves` flags predictions whose
path is much shorter than the ground truth's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class RolloutError:
    """The error of open-loop rollouts against ground truth, over the scored episodes.

    Attributes:
        traj_rmse: Pooled position RMSE in m (NaN when no episode is scored).
        mean_distance: Mean ground-truth path length in m (NaN when no episode is scored).
        err_per_distance: traj_rmse / mean_distance, dimensionless (NaN when no episode is scored).
        episodes_scored: Episodes whose ground-truth path is at least `min_distance` long.
        episodes_total: Episodes given.
    """

    traj_rmse: float
    mean_distance: float
    err_per_distance: float
    episodes_scored: int
    episodes_total: int


def path_length(xy: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Path length of each episode: Σ‖xy_{t+1} − xy_t‖ over consecutive steps that are both valid.

    Args:
        xy: Positions. Shape: (episodes, time, dims).
        valid: Optional mask of the steps inside the horizon. Shape: (episodes, time).

    Returns:
        Path lengths, in `xy`'s dtype. Shape: (episodes,).
    """
    mask = _mask(xy, valid)
    segments = torch.linalg.vector_norm(xy[:, 1:] - xy[:, :-1], dim=-1)
    both = mask[:, 1:] & mask[:, :-1]
    return torch.where(both, segments, torch.zeros_like(segments)).sum(dim=1)


def traj_rmse(pred_xy: torch.Tensor, true_xy: torch.Tensor, valid: torch.Tensor | None = None) -> float:
    """Pooled position RMSE: sqrt(Σ‖pred − true‖² / number of valid steps), over all episodes and steps.

    Args:
        pred_xy: Predicted positions. Shape: (episodes, time, dims).
        true_xy: Ground-truth positions. Shape: (episodes, time, dims).
        valid: Optional mask of the steps to score. Shape: (episodes, time).

    Returns:
        The RMSE in the positions' unit; NaN when no step is valid.
    """
    _check_pair(pred_xy, true_xy)
    mask = _mask(true_xy, valid)
    count = int(mask.sum())
    if count == 0:
        return math.nan
    squared = ((pred_xy - true_xy) ** 2).sum(dim=-1)
    total = torch.where(mask, squared, torch.zeros_like(squared)).sum()
    return math.sqrt(float(total) / count)


def mean_distance(true_xy: torch.Tensor, valid: torch.Tensor | None = None) -> float:
    """Mean over episodes of the ground-truth path length within the horizon.

    Episodes with no valid step are left out of the mean.

    Args:
        true_xy: Ground-truth positions. Shape: (episodes, time, dims).
        valid: Optional mask of the steps inside the horizon. Shape: (episodes, time).

    Returns:
        The mean path length; NaN when no episode has a valid step.
    """
    mask = _mask(true_xy, valid)
    present = mask.any(dim=1)
    if not bool(present.any()):
        return math.nan
    return float(path_length(true_xy, mask)[present].mean())


def err_per_distance(
    pred_xy: torch.Tensor,
    true_xy: torch.Tensor,
    valid: torch.Tensor | None = None,
    min_distance: float = 0.5,
) -> RolloutError:
    """traj_rmse / mean_distance over the episodes whose ground-truth path is at least `min_distance`.

    The guard: an episode that barely moves (ground-truth path shorter than `min_distance`) is not
    scored, since dividing by a tiny distance rewards a model that barely moves. The RMSE and the mean
    distance are both computed over the scored episodes only.

    Args:
        pred_xy: Predicted positions. Shape: (episodes, time, dims).
        true_xy: Ground-truth positions. Shape: (episodes, time, dims).
        valid: Optional mask of the steps inside the horizon. Shape: (episodes, time).
        min_distance: Shortest ground-truth path length, in the positions' unit, of a scored episode.

    Returns:
        The `RolloutError`. If no episode qualifies, its traj_rmse, mean_distance and err_per_distance
        are NaN and episodes_scored is 0.
    """
    _check_pair(pred_xy, true_xy)
    mask = _mask(true_xy, valid)
    scored = (path_length(true_xy, mask) >= min_distance) & mask.any(dim=1)
    n_scored, n_total = int(scored.sum()), true_xy.shape[0]
    if n_scored == 0:
        return RolloutError(math.nan, math.nan, math.nan, 0, n_total)
    rmse = traj_rmse(pred_xy[scored], true_xy[scored], mask[scored])
    distance = mean_distance(true_xy[scored], mask[scored])
    return RolloutError(rmse, distance, rmse / distance, n_scored, n_total)


def balanced_score(per_regime: Mapping[str, float], weights: Mapping[str, float]) -> float:
    """The selection score S = Σ_d w_d · err/dist_d (lower is better).

    Regimes with weight 0 are ignored, as are regimes of `per_regime` that `weights` does not name.

    Args:
        per_regime: err/dist of each regime.
        weights: Non-negative weight of each regime, e.g. {"flat": 0.5, "soil": 0.5}.

    Returns:
        S; NaN if any regime with a non-zero weight has a NaN err/dist (e.g. no episode was scored).

    Raises:
        ValueError: a weight is negative, or a weighted regime has no err/dist.
    """
    score = 0.0
    for regime, weight in weights.items():
        if weight < 0:
            raise ValueError(f"balanced_score: weight of regime '{regime}' is negative ({weight})")
        if weight == 0:
            continue
        if regime not in per_regime:
            raise ValueError(
                f"balanced_score: regime '{regime}' is weighted but has no err/dist "
                f"(have: {', '.join(sorted(per_regime)) or 'none'})"
            )
        value = per_regime[regime]
        if math.isnan(value):
            return math.nan
        score += weight * value
    return score


def barely_moves(
    pred_xy: torch.Tensor,
    true_xy: torch.Tensor,
    ratio: float = 0.2,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Flag episodes whose predicted path is much shorter than the ground truth's (a degenerate model).

    A model that barely moves keeps its position error bounded by the distance actually travelled, so
    it can look acceptable on err/dist; a selection can reject or report checkpoints that move too
    little on many episodes. An episode whose ground truth does not move is never flagged.

    Args:
        pred_xy: Predicted positions. Shape: (episodes, time, dims).
        true_xy: Ground-truth positions. Shape: (episodes, time, dims).
        ratio: An episode is flagged when its predicted path length < ratio × its true path length.
        valid: Optional mask of the steps inside the horizon. Shape: (episodes, time).

    Returns:
        True for each flagged episode. Shape: (episodes,), bool.
    """
    _check_pair(pred_xy, true_xy)
    mask = _mask(true_xy, valid)
    return path_length(pred_xy, mask) < ratio * path_length(true_xy, mask)


def endpoint_drift(pred: torch.Tensor, true: torch.Tensor, valid: torch.Tensor | None = None) -> float:
    """Mean over episodes of the Euclidean distance between prediction and truth at the last valid step.

    Generic (e.g. the end-effector drift of an arm, positions from forward kinematics). Episodes with no
    valid step are left out.

    Args:
        pred: Predicted values. Shape: (episodes, time, dims).
        true: Ground-truth values. Shape: (episodes, time, dims).
        valid: Optional mask of the steps inside the horizon. Shape: (episodes, time).

    Returns:
        The mean endpoint distance; NaN when no episode has a valid step.
    """
    _check_pair(pred, true)
    mask = _mask(true, valid)
    present = mask.any(dim=1)
    if not bool(present.any()):
        return math.nan
    steps = torch.arange(mask.shape[1], device=mask.device)
    last = torch.where(mask, steps, torch.full_like(steps, -1)).amax(dim=1)
    episodes = torch.arange(mask.shape[0], device=mask.device)[present]
    gap = pred[episodes, last[present]] - true[episodes, last[present]]
    return float(torch.linalg.vector_norm(gap, dim=-1).mean())


def _check_pair(pred: torch.Tensor, true: torch.Tensor) -> None:
    if pred.shape != true.shape or pred.ndim != 3:
        raise ValueError(
            "prediction and ground truth must share an (episodes, time, dims) shape, got "
            f"{tuple(pred.shape)} and {tuple(true.shape)}"
        )


def _mask(xy: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """`valid` checked against `xy`, or all True. Shape: (episodes, time), bool."""
    if xy.ndim != 3:
        raise ValueError(f"positions must have shape (episodes, time, dims), got {tuple(xy.shape)}")
    if valid is None:
        return torch.ones(xy.shape[:2], dtype=torch.bool, device=xy.device)
    if valid.shape != xy.shape[:2] or valid.dtype != torch.bool:
        raise ValueError(
            f"valid must be a bool mask of shape {tuple(xy.shape[:2])}, got {valid.dtype} {tuple(valid.shape)}"
        )
    return valid.to(xy.device)
