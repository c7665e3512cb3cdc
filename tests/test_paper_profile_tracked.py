"""The `paper` profile of specs/tracked_vehicle.yaml is the NRD paper's tracked-vehicle setup, row by row.

Each row: a field path of the resolved spec, the paper's value, and where the paper (or the authors' code,
as METHOD.md records it) gives it. Sections and tables are those of the paper's text
(/work/shared/reference/000_1e9e86f73938bb86.txt): Sec. 5.3 model training, Table tab:tracked-arm-config,
Sec. 5.4.1 the vehicle's goal task, Table tab:tracked-arm-ppo, Sec. 5.5 and App. G the transfer battery.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from tests.conftest import ROOT
from tests.paper_profiles import changed_leaves, leaves, lookup, resolved, spec_show

SPEC = ROOT / "specs" / "tracked_vehicle.yaml"
RULE_FIELDS = {"task.params.stop_speed", "task.params.centre_bonus"}
"""The fields `paper_rules` changes: the paper's arrival rule and reward, nothing else."""

PAPER: list[tuple[str, Any, str]] = [
    ("sample_dt", 0.02, "Table tab:tracked-arm-config: sampling interval 0.02 s (50 Hz)"),
    ("collection.episodes.flat", 2160, "Table tab:tracked-arm-config: 2,160 training episodes"),
    ("collection.val_ratio", 0.15, "METHOD.md Data: val ratio 0.15 tracked/arm"),
    ("model.params.n_layer", 3, "Sec. 5.3 / Table tab:tracked-arm-config: 3 layers"),
    ("model.params.n_head", 4, "Sec. 5.3 / Table tab:tracked-arm-config: 4 heads"),
    ("model.params.n_embd", 96, "Sec. 5.3 / Table tab:tracked-arm-config: 96-D embedding"),
    ("model.params.context", 16, "Sec. 5.3 / Table tab:tracked-arm-config: context 16"),
    ("model.params.position", "learned", "METHOD.md NRD model: learned absolute position embedding"),
    ("model.params.window", None, "METHOD.md NRD model: causal attention over the whole context"),
    ("training.loss", "mse", "METHOD.md Training recipe: plain MSE for tracked/arm"),
    ("training.epochs", 40, "Sec. 5.3 / Table tab:tracked-arm-config: 40 epochs"),
    ("training.batches_per_epoch", 1500, "METHOD.md Training recipe: tracked 40 x 1500"),
    ("training.batch_size", 256, "METHOD.md Training recipe: batch 256 for tracked/arm"),
    ("training.lr", 3e-4, "METHOD.md Training recipe: lr 3e-4"),
    ("training.lr_min", 3e-5, "METHOD.md Training recipe: cosine to 3e-5"),
    ("training.warmup_steps", 1000, "METHOD.md Training recipe: 1000 warm-up steps"),
    ("training.weight_decay", 0.1, "METHOD.md Training recipe: AdamW weight decay 0.1"),
    ("training.betas", [0.9, 0.95], "METHOD.md Training recipe: AdamW betas (0.9, 0.95)"),
    ("training.grad_clip", 1.0, "METHOD.md Training recipe: gradient clip 1.0"),
    ("selection.horizons_s", [5.0], "Sec. 5.3: the vehicle scored on the 5 s horizon"),
    ("task.params.action_repeat", 5, "Sec. 5.4.1: one command held five dynamics steps (10 Hz over 50 Hz)"),
    ("task.params.distance", [20.0, 40.0], "Sec. 5.4.1: goal at radius 20-40 m"),
    ("task.params.bearing", [-math.pi, math.pi], "Sec. 5.5: full angle ±pi"),
    ("task.params.success_radius", 0.75, "Table tab:tracked-arm-ppo: success tolerance 0.75 m"),
    ("task.params.stop_speed", None, "Sec. 5.4.1 reward b·1[d < 0.75]: arrival at any speed"),
    ("task.params.centre_bonus", 0.0, "Sec. 5.4.1 reward: a terminal bonus b only"),
    ("task.params.arrival_bonus", 50.0, "Sec. 5.4.1: terminal success bonus b = 50"),
    ("task.params.progress_weight", 10.0, "Sec. 5.4.1: progress weight w_p = 10"),
    ("task.params.heading_weight", 0.05, "Sec. 5.4.1: heading w_psi = 0.05"),
    ("task.params.action_rate_weight", 0.01, "Sec. 5.4.1: action-rate lambda_a = 0.01"),
    ("task.params.pedal_weight", 0.05, "Sec. 5.4.1: throttle-brake lambda_tb = 0.05"),
    ("task.params.yaw_rate_weight", 0.5, "Sec. 5.4.1: spin penalty lambda_s = 0.5"),
    ("task.params.yaw_rate_free", 0.4, "Sec. 5.4.1: spin penalty beyond 0.4 rad/s"),
    ("task.params.time_penalty", 0.1, "Sec. 5.4.1: time penalty c = 0.1 per step"),
    ("task.params.action_range.throttle", [0.0, 0.6], "Sec. 5.4.1: throttle capped at 0.6"),
    ("task.params.action_range.braking", [0.0, 0.6], "Sec. 5.4.1: braking capped at 0.6"),
    ("task.params.distance_scale", 10.0, "Sec. 5.4.1: goal and range scaled by 10 m"),
    ("task.params.max_start_speed", 0.5, "METHOD.md RL: warm-start from prefixes ending below 0.5 m/s"),
    ("learner.plugin", "rsl_rl.ppo", "Sec. 5.4: clipped PPO with an adaptive-KL schedule, GAE"),
    ("learner.num_envs", 2048, "Table tab:tracked-arm-ppo: 2,048 parallel environments"),
    ("learner.nrd_context", 16, "Table tab:tracked-arm-config: context 16"),
    ("learner.params.iterations", 1500, "Table tab:tracked-arm-ppo: 1,500 iterations (checkpoint used)"),
    ("learner.params.num_steps_per_env", 32, "Table tab:tracked-arm-ppo: rollout steps/env 32"),
    ("learner.params.learning_rate", 3e-4, "Table tab:tracked-arm-ppo: learning rate 3e-4"),
    ("learner.params.schedule", "adaptive", "Sec. 5.4: adaptive-KL learning-rate schedule"),
    ("learner.params.desired_kl", 0.01, "Table tab:tracked-arm-ppo: adaptive KL target 0.01"),
    ("learner.params.gamma", 0.995, "Table tab:tracked-arm-ppo: discount 0.995"),
    ("learner.params.lam", 0.95, "Table tab:tracked-arm-ppo caption: GAE lambda 0.95"),
    ("learner.params.clip_param", 0.2, "Table tab:tracked-arm-ppo caption: clip ratio 0.2"),
    ("learner.params.num_learning_epochs", 5, "Table tab:tracked-arm-ppo: epochs 5"),
    ("learner.params.num_mini_batches", 4, "Table tab:tracked-arm-ppo: minibatches 4"),
    ("learner.params.entropy_coef", 0.005, "Table tab:tracked-arm-ppo: entropy coefficient 0.005"),
    ("learner.params.actor_hidden", [256, 128, 64], "Table tab:tracked-arm-ppo: actor/critic hidden"),
    ("learner.params.critic_hidden", [256, 128, 64], "Table tab:tracked-arm-ppo: actor/critic hidden"),
    ("learner.params.activation", "elu", "Sec. 5.4: ELU multilayer perceptron"),
    ("learner.params.empirical_normalization", True, "Sec. 5.4: empirical observation normalization"),
    ("transfer.references_per_regime", 100, "Sec. 5.5 / App. G: seeded 100-goal battery"),
    ("transfer.seed", 12345, "App. G: goals sampled with seed 12345"),
]


@pytest.fixture(scope="module")
def paper() -> dict[str, Any]:
    return resolved(SPEC, "paper")


@pytest.mark.parametrize(("path", "value", "source"), PAPER, ids=[row[0] for row in PAPER])
def test_paper_value(paper: dict[str, Any], path: str, value: Any, source: str) -> None:
    got = lookup(paper, path)
    if isinstance(value, float):
        assert got == pytest.approx(value), f"{path}: {got!r}, the paper's {value!r} ({source})"
    else:
        assert got == value, f"{path}: {got!r}, the paper's {value!r} ({source})"


def test_paper_rules_is_the_default_but_for_the_rule_fields() -> None:
    assert changed_leaves(SPEC, "paper_rules") == RULE_FIELDS
    rules = leaves(resolved(SPEC, "paper_rules"))
    assert rules["task.params.stop_speed"] is None
    assert rules["task.params.centre_bonus"] == 0.0


def test_spec_show_prints_the_papers_iterations_and_stop_rule() -> None:
    _, shown = spec_show(SPEC, "paper")
    lines = [line.strip() for line in shown.splitlines()]
    assert "iterations: 1500" in lines and "stop_speed: null" in lines and "centre_bonus: 0.0" in lines
    assert "num_envs: 2048" in lines
