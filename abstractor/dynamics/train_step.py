"""What one NRD training step is made of besides the one-step loss: the schedule, the optimizer, the
state noise and the rollout loss.

`lr_at` is the learning rate of a step (linear warm-up, then cosine decay); `optimizer_for` the AdamW
that decays ≥2-D tensors only; `perturb_states` the input-state noise of `training.state_noise` with the
targets that undo it; `rollout_loss` the loss of `training.rollout_loss`, the model fed its own
predictions for a few steps inside each window.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch

from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.evaluate import residual_loss
from abstractor.spec import AbstractionSpec

if TYPE_CHECKING:
    from abstractor.dynamics.train import Prepared


def lr_at(step: int, spec: AbstractionSpec) -> float:
    """Linear warm-up to `lr`, then cosine decay to `lr_min` at the last step."""
    t = spec.training
    total = t.epochs * t.batches_per_epoch
    if step < t.warmup_steps:
        return t.lr * (step + 1) / t.warmup_steps
    progress = min(1.0, (step - t.warmup_steps) / max(1, total - t.warmup_steps))
    return t.lr_min + 0.5 * (t.lr - t.lr_min) * (1 + math.cos(math.pi * progress))


def optimizer_for(model: DynamicsModel, spec: AbstractionSpec) -> torch.optim.AdamW:
    """AdamW with weight decay on ≥2-D tensors only."""
    decay = [p for p in model.parameters() if p.dim() >= 2]
    other = [p for p in model.parameters() if p.dim() < 2]
    t = spec.training
    groups = [{"params": decay, "weight_decay": t.weight_decay}, {"params": other, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=t.lr, betas=tuple(t.betas))  # type: ignore[arg-type]


def perturb_states(
    tokens: torch.Tensor, targets: torch.Tensor, n_state: int, std: float, gain: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Noisy input states and the targets that lead from them back to the recorded next states.

    Noise ε ~ N(0, std²) on a normalized input state moves the physical state by ε·state_std, which the
    target delta undoes: its normalized value moves by −ε·state_std/delta_std (`gain`). Uses torch's
    global generator (seeded and checkpointed with the training run).

    Args:
        tokens: [z, a, c] per position, normalized. Shape: (batch, window, token_dim).
        targets: Normalized residuals. Shape: (batch, window, n_state).
        gain: state_std / delta_std per channel. Shape: (n_state,).
    """
    noise = torch.randn(*tokens.shape[:-1], n_state) * std
    noisy = torch.cat([tokens[..., :n_state] + noise, tokens[..., n_state:]], dim=-1)
    return noisy, targets - noise * gain


def rollout_loss(
    forward: Callable[[torch.Tensor], torch.Tensor],
    tokens: torch.Tensor,
    targets: torch.Tensor,
    first: torch.Tensor,
    prep: Prepared,
    horizon: int,
) -> torch.Tensor:
    """The mean loss of `horizon` steps of the model fed its own predictions inside each window.

    After k steps the state at position t is the model's k-step prediction from the recorded state at
    t − k (integrated channels stepped as rollouts step them); its target is the residual that leads
    from it to the recorded next state. Gradients flow through the rollout.

    Args:
        tokens: Normalized [z, a, c]. Shape: (batch, window, token_dim).
        targets: Normalized recorded residuals. Shape: (batch, window, n_state).
        first: The model's one-step prediction on `tokens` (step 1 of the rollout).
    """
    t = prep.spec.training
    n = prep.projection.n_state
    stats = {k: torch.from_numpy(v) for k, v in prep.normalization.arrays().items()}
    s_mean, s_std, d_mean, d_std = (stats[k] for k in ("state_mean", "state_std", "delta_mean", "delta_std"))
    true = tokens[..., :n] * s_std + s_mean  # physical states
    state, pred, total = true, first, torch.zeros(())
    for _ in range(horizon):
        stepped = prep.projection.integrate(state, state + pred * d_std + d_mean, prep.spec.sample_dt)
        state = torch.cat([true[:, :1], stepped[:, :-1]], dim=1)  # position 0 stays recorded
        rolled = torch.cat([(state - s_mean) / s_std, tokens[..., n:]], dim=-1)
        pred = forward(rolled).float()
        # The residual from the rolled state to the recorded next state: z_{t+1} − ẑ_t.
        target = targets + (true - state) / d_std
        total = total + residual_loss(pred, target, prep.weights, t.loss, t.huber_delta)
    return total / horizon
