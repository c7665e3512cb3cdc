"""The `paper` profile of specs/hmmwv.yaml is the NRD paper's HMMWV case study, value by value.

PAPER lists the paper's values with where each comes from: a section of the paper
(/work/shared/reference, Case Study I is Sec. 4) or the method notes (METHOD.md, which also give the
authors' code where it differs from the text). Each row is checked on the spec resolved at profile
`paper` by the loader the CLI uses (`load_spec`, plugin defaults filled in), so a value the profile
leaves to a default is checked too. `paper_rules` is the default profile with the paper's rules.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from abstractor.spec import AbstractionSpec, load_spec
from plugins.tasks.trajectory_tracking_report import PAPER_MAX_POSITION_ERROR
from tests.conftest import ROOT
from tests.paper_profiles import lookup, spec_show
from tests.paper_profiles import resolved as resolved_data

SPEC = ROOT / "specs" / "hmmwv.yaml"

ARCH = "paper Sec. 4.3 Terrain-Conditioned NRD Model"
TRAIN = "paper Sec. 4.3 (training paragraph) / METHOD.md: Training recipe"
DATA = "paper Sec. 4.1 System and Task, Table 'HMMWV datasets'"
RL = "paper Sec. 4.5 RL Tracking and Terrain-Conditioned Policy Transfer"
PPO = "METHOD.md: RL inside the frozen model, PPO (authors' code)"

# (field path in the resolved spec, the paper's value, where it comes from). "excitation.<regime>"
# is the excitation params a regime's episodes are drawn with (collection's, the regime's merged over).
PAPER: list[tuple[str, Any, str]] = [
    ("sample_dt", 0.01, "paper Sec. 4.1: recording at 100 Hz"),
    ("model.params.n_layer", 8, ARCH + ": 8 layers"),
    ("model.params.n_head", 8, ARCH + ": 8 attention heads"),
    ("model.params.n_embd", 256, ARCH + ": 256-dimensional embedding"),
    ("model.params.head_hidden", 256, ARCH + ": 256-unit prediction head"),
    ("model.params.bias", False, ARCH + ": no bias"),
    ("model.params.context", 128, ARCH + ": context of up to 128 steps"),
    ("model.params.position", "learned", "METHOD.md: NRD model, learned absolute position embedding"),
    ("model.params.window", None, "METHOD.md: NRD model, full causal attention over the context"),
    ("model.params.dropout", 0.0, "METHOD.md: NRD model, dropout 0"),
    ("collection.episodes.flat", 82000, DATA + ": flat ~82k episodes"),
    ("collection.episodes.soft", 2000, DATA + ": CRM soil 2,000 episodes"),
    ("collection.episodes.bumpy", 20, DATA + ": 20 bumpy episodes for closed-loop evaluation"),
    ("collection.val_ratio", 0.2, "METHOD.md: Data and normalization, val ratio 0.2 HMMWV"),
    # (329 + 81) M transitions / 82k episodes = 5,000 samples = 50 s at 100 Hz, after a 1 s warm-up.
    ("excitation.flat.duration_min_s", 51.0, DATA + ": 329 M / 81 M transitions over ~82k episodes"),
    ("excitation.flat.duration_max_s", 51.0, DATA + ": 329 M / 81 M transitions over ~82k episodes"),
    ("excitation.soft.duration_min_s", 12.0, "METHOD.md: Data, soft-soil episodes 12-18 s"),
    ("excitation.soft.duration_max_s", 18.0, "METHOD.md: Data, soft-soil episodes 12-18 s"),
    ("training.loss", "huber", "paper Sec. 4.3: domain-rebalanced Huber loss"),
    ("training.channel_weights", "equal_domain_combined_std", "METHOD.md: Training recipe, w_j"),
    ("training.domain_mix", {"flat": 0.75, "soft": 0.25}, TRAIN + ": 75/25 flat/CRM"),
    ("training.epochs", 80, TRAIN + ": 80 epochs"),
    ("training.batches_per_epoch", 2000, TRAIN + ": 2000 mini-batches per epoch"),
    ("training.batch_size", 64, TRAIN + ": of 64 history windows"),
    ("training.warmup_steps", 1000, TRAIN + ": 1000-step warmup"),
    ("training.lr", 3e-4, TRAIN + ": peak learning rate 3e-4"),
    ("training.lr_min", 3e-5, TRAIN + ": decayed to 3e-5"),
    ("training.betas", [0.9, 0.95], TRAIN + ": AdamW beta (0.9, 0.95)"),
    ("training.weight_decay", 0.1, TRAIN + ": weight decay 0.1"),
    ("training.grad_clip", 1.0, TRAIN + ": gradients clipped to unit norm"),
    ("selection.horizons_s", [10.0], "paper Sec. 4.3/4.4: 10 s open-loop err/dist"),
    ("selection.balance", {"flat": 0.5, "soft": 0.5}, "paper Sec. 4.3, Eq. S = E_rigid/2 + E_CRM/2"),
    ("selection.episodes_per_regime", 12, "METHOD.md: Checkpoint selection, 12 per domain"),
    ("task.params.max_position_error", 1.0, RL + ": terminate when the position error exceeds 1 m"),
    ("task.params.max_roll", 0.6, "METHOD.md: RL, |roll| > 0.6"),
    ("task.params.max_pitch", 0.4, "METHOD.md: RL, |pitch| > 0.4"),
    ("task.params.action_repeat", 5, RL + ": one command held for five dynamics steps"),
    ("task.params.max_steps", 180, "METHOD.md: RL, <= 180 policy steps"),
    ("task.params.reference_s", 11.0, RL + ": each a random ~11 s mid-episode window"),
    ("task.params.history", 10, RL + ", Eq. hmmwv-obs: 10-step state and action histories"),
    ("task.params.preview", 10, RL + ", Eq. hmmwv-obs: p_{t+1:t+10}"),
    ("task.params.position_weight", 2.0, RL + ": (w_p, w_psi, w_s) = (2.0, 1.6, 0.2)"),
    ("task.params.yaw_weight", 1.6, RL + ": (w_p, w_psi, w_s) = (2.0, 1.6, 0.2)"),
    ("task.params.velocity_weight", 0.2, RL + ": (w_p, w_psi, w_s) = (2.0, 1.6, 0.2)"),
    ("task.params.position_scale", 2.0, RL + ": sigma_p = 2.0 m"),
    ("task.params.yaw_scale", 0.35, RL + ": sigma_psi = 0.35 rad"),
    ("task.params.tracked", ["vx", "vy", "wz"], RL + ": S = {v_x, v_y, omega_z}"),
    ("task.params.action_rate_weight", 0.2, RL + ": (lambda_a, lambda_tb) = (0.2, 0.05)"),
    ("task.params.pedal_weight", 0.05, RL + ": (lambda_a, lambda_tb) = (0.2, 0.05)"),
    (
        "task.params.action_scale",
        {"steering": 1.0, "throttle": 0.7, "braking": 0.5},
        "METHOD.md: RL, Actions",
    ),
    ("task.params.rate_limits", {"steering": 0.1}, "METHOD.md: RL, steering rate-limited +-0.10 per step"),
    ("learner.num_envs", 2048, RL + ": 2,048 vectorized copies of the frozen model"),
    ("learner.nrd_context", 16, RL + ": only the last k=16 of its 128-step training context"),
    ("learner.references_per_regime", 20, RL + ": 40 reference segments, 20 flat and 20 CRM"),
    ("learner.params.iterations", 1000, RL + ": we evaluate the 1000-iteration checkpoint"),
    ("learner.params.actor_hidden", [512, 256, 128], RL + ": 512-256-128 ELU MLPs"),
    ("learner.params.critic_hidden", [512, 256, 128], RL + ": 512-256-128 ELU MLPs"),
    ("learner.params.activation", "elu", RL + ": 512-256-128 ELU MLPs"),
    ("learner.params.empirical_normalization", True, RL + ": with empirical observation normalization"),
    ("learner.params.clip_param", 0.2, PPO + ": clip 0.2"),
    ("learner.params.schedule", "adaptive", PPO + ": adaptive KL 0.01"),
    ("learner.params.desired_kl", 0.01, PPO + ": adaptive KL 0.01"),
    ("learner.params.entropy_coef", 0.003, PPO + ": entropy 0.003"),
    ("learner.params.gamma", 0.99, PPO + ": gamma 0.99"),
    ("learner.params.lam", 0.95, PPO + ": lambda 0.95"),
    ("learner.params.learning_rate", 3e-4, PPO + ": lr 3e-4"),
    ("learner.params.num_learning_epochs", 5, PPO + ": 5 epochs x 8 mini-batches"),
    ("learner.params.num_mini_batches", 8, PPO + ": 5 epochs x 8 mini-batches"),
    ("learner.params.num_steps_per_env", 64, PPO + ": 64 steps/env"),
    ("learner.params.init_noise_std", 0.7, PPO + ": init std 0.7"),
    ("transfer.references_per_regime", 20, RL + ": 20 rest-start references per terrain"),
]


def resolved(profile: str | None) -> dict[str, Any]:
    """The spec at `profile` as JSON data, with each regime's effective excitation params."""
    spec: AbstractionSpec = load_spec(SPEC, profile)
    data = resolved_data(SPEC, profile)
    assert spec.collection is not None
    base = spec.collection.excitation.params
    data["excitation"] = {name: {**base, **regime.excitation} for name, regime in spec.regimes.items()}
    return data


@pytest.fixture(scope="module")
def paper() -> dict[str, Any]:
    return resolved("paper")


@pytest.mark.parametrize(("path", "value", "source"), PAPER, ids=[row[0] for row in PAPER])
def test_paper_profile_has_the_papers_value(
    paper: dict[str, Any], path: str, value: Any, source: str
) -> None:
    assert lookup(paper, path) == value, f"{path}: the paper's value is {value!r} ({source})"


def test_the_tasks_paper_radius_is_the_papers() -> None:
    assert PAPER_MAX_POSITION_ERROR == 1.0  # paper Sec. 4.5: episodes terminate beyond 1 m


def test_paper_rules_is_the_default_profile_with_the_papers_termination() -> None:
    default, rules = resolved(None), resolved("paper_rules")
    assert default["task"]["params"]["max_position_error"] == 20.0  # the authors' code
    assert rules["task"]["params"]["max_position_error"] == PAPER_MAX_POSITION_ERROR
    default["task"]["params"]["max_position_error"] = PAPER_MAX_POSITION_ERROR
    assert rules == default


def test_spec_show_prints_the_papers_iterations_and_termination() -> None:
    shown, _ = spec_show(SPEC, "paper")
    assert shown["learner"]["params"]["iterations"] == 1000
    assert shown["task"]["params"]["max_position_error"] == 1.0
    assert shown["learner"]["nrd_context"] == 16


def test_smoke_transfer_reports_completion_by_both_rules(hmmwv_smoke_run: tuple[Path, str]) -> None:
    """The real smoke pipeline: every regime row of transfer.json has the paper's columns beside ours."""
    from abstractor.env.transfer import transfer_dir

    runs, _ = hmmwv_smoke_run
    transfer = json.loads((transfer_dir(load_spec(SPEC, "smoke"), runs) / "transfer.json").read_text())
    assert set(transfer["summary"]) == {"flat", "soft", "bumpy"}
    for regime, row in transfer["summary"].items():
        assert row["termination_radius_m"] == 20.0
        assert 0 <= row["completed_paper"] <= row["completed"] <= row["references"]
        episodes = [e for e in transfer["references"] if e["regime"] == regime]
        assert row["completed_paper"] == sum(e["completed_paper"] for e in episodes)
    for episode in transfer["references"]:
        assert episode["max_position_error"] >= episode["final_error"]
        assert episode["completed_paper"] == (
            episode["status"] == "completed" and episode["max_position_error"] <= PAPER_MAX_POSITION_ERROR
        )
