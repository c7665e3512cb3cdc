"""Rollout metrics: traj_rmse, mean_distance, err/dist with its guard, balanced score, degenerate flags."""

from __future__ import annotations

import math

import pytest
import torch

from abstractor.dynamics.metrics import (
    RolloutError,
    balanced_score,
    barely_moves,
    endpoint_drift,
    err_per_distance,
    mean_distance,
    path_length,
    traj_rmse,
)


def straight(length: float = 10.0, steps: int = 10, lateral: float = 0.0) -> torch.Tensor:
    """A straight path along x, `length` m in `steps` steps, offset by `lateral` m in y. Shape: (steps + 1, 2)."""
    x = torch.linspace(0.0, length, steps + 1, dtype=torch.float64)
    return torch.stack((x, torch.full_like(x, lateral)), dim=-1)


def test_constant_lateral_offset() -> None:
    true, pred = straight()[None], straight(lateral=0.5)[None]
    assert traj_rmse(pred, true) == pytest.approx(0.5)
    assert mean_distance(true) == pytest.approx(10.0)
    error = err_per_distance(pred, true)
    assert error == RolloutError(
        traj_rmse=pytest.approx(0.5),
        mean_distance=pytest.approx(10.0),
        err_per_distance=pytest.approx(0.05),
        episodes_scored=1,
        episodes_total=1,
    )


def two_episodes() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Episode A: 10 m, offset 0.5 m on all 11 steps. Episode B: offset 1 m, horizon of 6 steps (5 m),
    wildly wrong after its horizon (masked out)."""
    true = torch.stack((straight(), straight()))
    pred = torch.stack((straight(lateral=0.5), straight(lateral=1.0)))
    pred[1, 6:, 1] = 100.0
    valid = torch.ones(2, 11, dtype=torch.bool)
    valid[1, 6:] = False
    return pred, true, valid


def test_pooled_over_episodes_with_masks() -> None:
    pred, true, valid = two_episodes()
    rmse = math.sqrt((11 * 0.5**2 + 6 * 1.0**2) / (11 + 6))  # pooled over steps, not averaged per episode
    assert traj_rmse(pred, true, valid) == pytest.approx(rmse)
    torch.testing.assert_close(path_length(true, valid), torch.tensor([10.0, 5.0], dtype=torch.float64))
    assert mean_distance(true, valid) == pytest.approx(7.5)
    error = err_per_distance(pred, true, valid)
    assert error.err_per_distance == pytest.approx(rmse / 7.5)
    assert (error.episodes_scored, error.episodes_total) == (2, 2)


def test_min_distance_guard_excludes_an_episode_that_does_not_move() -> None:
    pred, true, valid = two_episodes()
    still_true = torch.zeros(1, 11, 2, dtype=torch.float64)
    still_pred = torch.full((1, 11, 2), 3.0, dtype=torch.float64)
    with_still = err_per_distance(
        torch.cat((pred, still_pred)),
        torch.cat((true, still_true)),
        torch.cat((valid, torch.ones(1, 11).bool())),
    )
    alone = err_per_distance(pred, true, valid)
    assert (with_still.episodes_scored, with_still.episodes_total) == (2, 3)
    assert with_still.err_per_distance == pytest.approx(alone.err_per_distance)
    assert with_still.traj_rmse == pytest.approx(alone.traj_rmse)
    # The guard is inclusive; above episode B's 5 m, only A is scored.
    assert err_per_distance(pred, true, valid, min_distance=5.0).episodes_scored == 2
    only_a = err_per_distance(pred, true, valid, min_distance=6.0)
    assert only_a.episodes_scored == 1 and only_a.err_per_distance == pytest.approx(0.05)


def test_no_qualifying_episode_gives_nan() -> None:
    still = torch.zeros(2, 5, 2)
    error = err_per_distance(still + 1.0, still)
    assert (
        math.isnan(error.traj_rmse) and math.isnan(error.mean_distance) and math.isnan(error.err_per_distance)
    )
    assert (error.episodes_scored, error.episodes_total) == (0, 2)
    none_valid = torch.zeros(2, 5, dtype=torch.bool)
    assert math.isnan(traj_rmse(still, still, none_valid))
    assert math.isnan(mean_distance(still, none_valid))


def test_balanced_score() -> None:
    assert balanced_score({"flat": 0.04, "soil": 0.06}, {"flat": 0.5, "soil": 0.5}) == pytest.approx(0.05)
    assert balanced_score({"flat": 0.04, "soil": 0.06}, {"flat": 1.0, "soil": 0.0}) == pytest.approx(0.04)
    assert math.isnan(balanced_score({"flat": 0.04, "soil": math.nan}, {"flat": 0.5, "soil": 0.5}))
    assert balanced_score({"flat": 0.04, "soil": math.nan}, {"flat": 1.0, "soil": 0.0}) == pytest.approx(0.04)
    with pytest.raises(ValueError, match="soil"):
        balanced_score({"flat": 0.04}, {"flat": 0.5, "soil": 0.5})
    with pytest.raises(ValueError, match="negative"):
        balanced_score({"flat": 0.04}, {"flat": -1.0})


def test_barely_moves() -> None:
    true = torch.stack((straight(), straight(), torch.zeros(11, 2, dtype=torch.float64)))
    pred = torch.stack((straight(length=1.0), straight(length=3.0), torch.zeros(11, 2, dtype=torch.float64)))
    flags = barely_moves(pred, true)
    assert flags.dtype == torch.bool
    assert flags.tolist() == [True, False, False]  # 1 m of 10 is flagged; 3 m is not; not moving is never
    assert barely_moves(pred, true, ratio=0.5).tolist() == [True, True, False]
    valid = torch.ones(3, 11, dtype=torch.bool)
    valid[0, 2:] = False  # over its first step the truth moves 1 m, the prediction 0.1 m
    assert barely_moves(pred, true, ratio=0.05, valid=valid).tolist() == [False, False, False]
    assert barely_moves(pred, true, ratio=0.2, valid=valid).tolist() == [True, False, False]


def test_endpoint_drift_at_the_last_valid_step() -> None:
    true = torch.zeros(3, 4, 3, dtype=torch.float64)
    pred = true.clone()
    pred[0, -1] = torch.tensor([3.0, 4.0, 0.0], dtype=torch.float64)  # 5 at the last step
    pred[1, 1] = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)  # 1 at its last valid step
    pred[1, 2:] = 50.0  # past its horizon
    valid = torch.ones(3, 4, dtype=torch.bool)
    valid[1, 2:] = False
    valid[2] = False  # no valid step: left out
    assert endpoint_drift(pred, true, valid) == pytest.approx(3.0)
    assert endpoint_drift(pred, true) == pytest.approx((5.0 + math.sqrt(3 * 50.0**2)) / 3)
    assert math.isnan(endpoint_drift(pred, true, torch.zeros(3, 4, dtype=torch.bool)))


def test_float32_inputs() -> None:
    true, pred = straight()[None].float(), straight(lateral=0.5)[None].float()
    assert err_per_distance(pred, true).err_per_distance == pytest.approx(0.05, rel=1e-5)


def test_bad_shapes_and_masks_are_reported() -> None:
    xy = torch.zeros(2, 5, 2)
    with pytest.raises(ValueError, match="share"):
        traj_rmse(xy, torch.zeros(2, 4, 2))
    with pytest.raises(ValueError, match="bool"):
        traj_rmse(xy, xy, torch.ones(2, 5))
    with pytest.raises(ValueError, match=r"\(2, 5\)"):
        mean_distance(xy, torch.ones(2, 4, dtype=torch.bool))
