"""`specs/arm.yaml`'s `paper` profile is the NRD paper's arm case study, and `paper_rules` its rules only.

Each row of `PAPER` is one setting as the paper (`/work/shared/reference/000_1e9e86f73938bb86.txt`)
or, where the paper gives no number, the authors' code as `/work/shared/METHOD.md` records it,
states it. The spec is resolved by `load_spec`, the loader the CLI uses.
"""

from __future__ import annotations

from typing import Any

import pytest

from tests.conftest import ROOT
from tests.paper_profiles import changed_leaves, leaves, lookup, resolved, spec_show

ARM = ROOT / "specs" / "arm.yaml"

ARM_PPO = "paper Table tab:tracked-arm-ppo"
ARM_MODEL = "paper Table tab:tracked-arm-config"
ARM_REWARD = "paper Sec. subsubsec:arm-policy, Eq. eq:arm-reward"

PAPER: list[tuple[str, Any, str]] = [
    # Data and model.
    ("sample_dt", 0.02, ARM_MODEL),
    ("collection.episodes.reach", 15000, ARM_MODEL),
    ("collection.val_ratio", 0.15, "METHOD.md, Data and normalization"),
    ("model.params.n_layer", 5, ARM_MODEL),
    ("model.params.n_head", 8, ARM_MODEL),
    ("model.params.n_embd", 256, ARM_MODEL),
    ("model.params.context", 16, ARM_MODEL),
    ("model.params.head_hidden", 256, "METHOD.md, NRD model"),
    ("model.params.position", "learned", "METHOD.md, NRD model (learned absolute positions)"),
    ("model.params.window", None, "METHOD.md, NRD model (full causal attention)"),
    ("model.params.bias", False, "METHOD.md, NRD model"),
    ("model.params.dropout", 0.0, "METHOD.md, NRD model"),
    # Training.
    ("training.loss", "mse", "METHOD.md, Training recipe (plain MSE for the arm)"),
    ("training.epochs", 80, f"{ARM_MODEL}; paper Sec. subsec:tracked-training"),
    ("training.batch_size", 256, "METHOD.md, Training recipe (batch 256 for tracked/arm)"),
    ("training.batches_per_epoch", 1500, "METHOD.md, Training recipe (tracked 1500; none for the arm)"),
    ("training.warmup_steps", 1000, "METHOD.md, Training recipe; paper Sec. subsec:hmmwv-conditioning"),
    ("training.lr", 3e-4, "METHOD.md, Training recipe"),
    ("training.lr_min", 3e-5, "METHOD.md, Training recipe"),
    ("training.weight_decay", 0.1, "METHOD.md, Training recipe"),
    ("training.betas", [0.9, 0.95], "METHOD.md, Training recipe"),
    ("training.grad_clip", 1.0, "METHOD.md, Training recipe; paper Sec. subsec:hmmwv-conditioning"),
    # Checkpoint selection.
    ("selection.trajectory", "ee", "METHOD.md, Checkpoint selection (end-effector drift by FK)"),
    ("selection.horizons_s", [0.5, 2.0], "paper Table tab:tracked-arm-accuracy; METHOD.md"),
    # PPO inside the frozen model.
    ("learner.num_envs", 4096, ARM_PPO),
    ("learner.nrd_context", 16, "METHOD.md, NRD model (RL fed the last k = 16)"),
    ("learner.params.iterations", 1500, f"{ARM_PPO} (the iteration-1500 checkpoint)"),
    ("learner.params.actor_hidden", [256, 128, 64], ARM_PPO),
    ("learner.params.critic_hidden", [256, 128, 64], ARM_PPO),
    ("learner.params.activation", "elu", "paper Sec. subsec:tracked-policies (ELU MLP)"),
    ("learner.params.empirical_normalization", True, "paper Sec. subsec:tracked-policies"),
    ("learner.params.learning_rate", 1e-4, ARM_PPO),
    ("learner.params.schedule", "adaptive", "paper Sec. subsec:tracked-policies (adaptive-KL schedule)"),
    ("learner.params.desired_kl", 0.005, ARM_PPO),
    ("learner.params.gamma", 0.99, ARM_PPO),
    ("learner.params.lam", 0.95, f"{ARM_PPO} caption"),
    ("learner.params.clip_param", 0.2, f"{ARM_PPO} caption"),
    ("learner.params.num_steps_per_env", 64, ARM_PPO),
    ("learner.params.num_learning_epochs", 3, ARM_PPO),
    ("learner.params.num_mini_batches", 16, ARM_PPO),
    ("learner.params.entropy_coef", 0.001, ARM_PPO),
    # The task's reward and rules.
    ("task.plugin", "arm_reach", "paper Sec. subsubsec:arm-policy"),
    ("task.params.action_repeat", 1, f"{ARM_PPO} (50 Hz control over the 50 Hz model)"),
    ("task.params.distance_scale", 0.15, f"{ARM_REWARD} (sigma)"),
    ("task.params.action_rate_weight", 0.02, f"{ARM_REWARD} (lambda_a)"),
    ("task.params.success_bonus", 150.0, f"{ARM_REWARD} (b)"),
    ("task.params.success_radius", 0.05, f"{ARM_REWARD}; {ARM_PPO} (success tolerance)"),
    ("task.params.bonus_radius", None, f"{ARM_REWARD} (None: the success radius)"),
    ("task.params.progress_weight", 0.0, f"{ARM_REWARD} (no progress term)"),
    # The shield.
    ("shield.plugin", "fk_box_clearance", "paper Appendix app:arm-safety"),
    ("shield.params.fallback", "hold", "paper Sec. subsubsec:arm-policy (the setpoint is held)"),
    ("shield.params.checks", 5, "paper Sec. subsubsec:arm-policy (five configurations)"),
    ("shield.params.vehicle_pad", 0.2, "paper Appendix app:arm-safety (padded by 0.2 m)"),
    ("shield.params.margin", 0.03, "METHOD.md, FK safety shield"),
    # Transfer.
    ("transfer.seed", 12345, "METHOD.md, Transfer and its metrics"),
    ("transfer.references_per_regime", 100, "paper Sec. subsec:tracked-transfer (a seeded 100-goal battery)"),
]

RULES = {
    "task.params.progress_weight",
    "task.params.bonus_radius",
    "task.params.success_radius",
    "task.params.success_bonus",
    "task.params.distance_scale",
    "task.params.action_rate_weight",
    "shield.params.fallback",
}
"""The fields `paper_rules` may set: the reward and the shield's rejection rule."""


def test_every_source_is_named() -> None:
    assert len({path for path, _, _ in PAPER}) == len(PAPER)
    assert all(source.startswith(("paper", "METHOD.md")) for _, _, source in PAPER)


@pytest.mark.parametrize(("path", "value", "source"), PAPER, ids=[row[0] for row in PAPER])
def test_paper_profile_is_the_paper(path: str, value: Any, source: str) -> None:
    got = lookup(resolved(ARM, "paper"), path)
    assert got == (pytest.approx(value) if isinstance(value, float) else value), f"{path}: {got} ({source})"


def test_paper_rules_is_the_default_but_the_rules() -> None:
    rules, paper = leaves(resolved(ARM, "paper_rules")), leaves(resolved(ARM, "paper"))
    changed = changed_leaves(ARM, "paper_rules")
    assert changed <= RULES, f"paper_rules changes more than the rules: {sorted(changed - RULES)}"
    # It does change the rules the default departs from, and to the paper's (and `paper`'s) values.
    assert {"task.params.progress_weight", "task.params.bonus_radius", "shield.params.fallback"} <= changed
    assert all(rules[path] == paper[path] for path in RULES)


def test_spec_show_prints_the_paper_profile() -> None:
    shown, own = spec_show(ARM, "paper")
    assert shown["training"]["epochs"] == 80
    assert shown["learner"]["params"]["iterations"] == 1500
    networks = shown["learner"]["params"]
    assert networks["actor_hidden"] == networks["critic_hidden"] == [256, 128, 64]
    reward = {k: shown["task"]["params"][k] for k in ("progress_weight", "success_bonus", "distance_scale",
                                                      "action_rate_weight", "bonus_radius")}  # fmt: skip
    assert reward == {"progress_weight": 0.0, "success_bonus": 150.0, "distance_scale": 0.15,
                      "action_rate_weight": 0.02, "bonus_radius": None}  # fmt: skip
    assert "    fallback: hold\n" in own
