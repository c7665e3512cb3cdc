"""The torch side of `abstractor export`: the modules traced into the NRD graphs, and the golden vectors.

`PhysicalNRD` is the arithmetic of `NRDProvider.step` around a model (normalization in, residual out,
integrated channels, state bounds); `NRDStep` (teacher-forced over a window, ``nrd_step.onnx``) and
`NRDStream` (one sample per step with explicit caches, ``nrd_stream.onnx``) wrap it. `record_golden`
records the inputs and torch outputs of the policy, the task's action processing and both graphs that
``golden.npz`` holds; `streamed_reference` is the NRD env's own streamer over the same samples.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from abstractor.contracts.model import DynamicsModel, StreamStep
from abstractor.dynamics.projection import Normalization, Projection
from abstractor.errors import UsageError

if TYPE_CHECKING:
    from abstractor.export import Built

STREAM_STEPS = 200
GOLDEN_POLICY_STEPS = 6


class PhysicalNRD(nn.Module):
    """Normalization in, residual out, next state: the arithmetic of `NRDProvider.step` around a model."""

    state_mean: torch.Tensor
    state_std: torch.Tensor
    action_mean: torch.Tensor
    action_std: torch.Tensor
    delta_mean: torch.Tensor
    delta_std: torch.Tensor
    place: torch.Tensor
    keep: torch.Tensor
    low: torch.Tensor
    high: torch.Tensor

    def __init__(self, normalization: Normalization, projection: Projection, dt: float) -> None:
        super().__init__()
        for key, value in normalization.arrays().items():
            self.register_buffer(key, torch.from_numpy(value), persistent=False)
        n = projection.n_state
        channels = [pair[0] for pair in projection.integrals]
        rates = [pair[1] for pair in projection.integrals]
        place = torch.zeros(len(channels), n)
        place[torch.arange(len(channels)), torch.tensor(channels, dtype=torch.long)] = 1.0
        keep = torch.ones(n)
        keep[channels] = 0.0
        self.register_buffer("place", place, persistent=False)  # (k, n): integrated channel j -> column
        self.register_buffer("keep", keep, persistent=False)
        self.channels, self.rates, self.dt = channels, rates, dt
        bounds = projection.state_bounds(torch.device("cpu"))
        low, high = bounds if bounds is not None else (torch.full((n,), -np.inf), torch.full((n,), np.inf))
        self.register_buffer("low", low.float(), persistent=False)
        self.register_buffer("high", high.float(), persistent=False)

    def tokens(self, z: torch.Tensor, a: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        zn = (z - self.state_mean) / self.state_std
        an = (a - self.action_mean) / self.action_std
        return torch.cat([zn, an, c], dim=-1)

    def next_state(self, z: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        z_next = z + delta * self.delta_std + self.delta_mean
        if self.channels:  # x_{t+1} = x_t + dt·(ẋ_t + ẋ_{t+1})/2 for the integrated channels
            integrated = z[..., self.channels] + 0.5 * self.dt * (
                z[..., self.rates] + z_next[..., self.rates]
            )
            z_next = z_next * self.keep + integrated @ self.place
        return torch.minimum(torch.maximum(z_next, self.low), self.high)


class NRDStep(PhysicalNRD):
    """(z, a, c) over a window → the next state after each sample. Shapes: (B, T, ·) → (B, T, n_state)."""

    def __init__(self, model: DynamicsModel, normalization: Normalization, projection: Projection, dt: float):
        super().__init__(normalization, projection, dt)
        self.model = model

    def forward(self, z: torch.Tensor, a: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return self.next_state(z, self.model(self.tokens(z, a, c)))


class NRDStream(PhysicalNRD):
    """One sample per sequence → its next state, with the caches, the counter and the starts explicit."""

    def __init__(self, step: StreamStep, normalization: Normalization, projection: Projection, dt: float):
        super().__init__(normalization, projection, dt)
        self.step = step

    def forward(
        self,
        z: torch.Tensor,
        a: torch.Tensor,
        c: torch.Tensor,
        keys: torch.Tensor,
        values: torch.Tensor,
        pos: torch.Tensor,
        start: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        delta, keys, values = self.step(self.tokens(z, a, c), keys, values, pos, start)
        return self.next_state(z, delta), keys, values, pos + 1


def batch_axis(step: StreamStep) -> int:
    """The axis of a stream step's caches that runs over the sequences."""
    (axis,) = (
        i for i, (x, y) in enumerate(zip(step.cache_shape(2), step.cache_shape(3), strict=True)) if x != y
    )
    return axis


def record_golden(built: Built) -> dict[str, np.ndarray]:
    """Golden inputs and torch outputs: the policy and the task's action processing on the NRD env's own
    observations, teacher-forced NRD windows and a streamed run over held-out episodes."""
    golden: dict[str, np.ndarray] = {}
    env, task = built.env, built.env.task
    captured: list[torch.Tensor] = []
    process = task.process_action

    def capture(raw: torch.Tensor) -> torch.Tensor:
        command = process(raw)
        captured.append(command.detach().clone())
        return command

    shield = task.shield
    if task.uses_shield:
        task.shield = None  # the manifest's processing is what comes before the shield
    task.process_action = capture
    obs_rows, act_rows, raw_rows, previous_rows, command_rows = [], [], [], [], []
    try:
        torch.manual_seed(0)
        with torch.inference_mode():
            obs = env.reset_all().clone()
            previous: torch.Tensor | None = None
            restarted = torch.zeros(env.num_envs, dtype=torch.bool)
            for _ in range(GOLDEN_POLICY_STEPS):
                raw = built.policy(obs).clone()
                obs_rows.append(obs)
                act_rows.append(raw)
                next_obs, _, terminated, truncated, _ = env.step(raw)
                command = captured[-1]
                if previous is not None:
                    keep = ~restarted
                    raw_rows.append(raw[keep])
                    previous_rows.append(previous[keep])
                    command_rows.append(command[keep])
                previous, restarted = command, (terminated | truncated).cpu()
                obs = next_obs.clone()
    finally:
        del task.process_action  # the class's method again
        task.shield = shield
    golden["policy.obs"] = torch.cat(obs_rows).numpy()
    golden["policy.actions"] = torch.cat(act_rows).numpy()
    golden["processing.raw"] = torch.cat(raw_rows).numpy()
    golden["processing.previous"] = torch.cat(previous_rows).numpy()
    golden["processing.command"] = torch.cat(command_rows).numpy()
    z, a, c = _windows(built)
    with torch.no_grad():
        golden["step.z"], golden["step.a"], golden["step.c"] = z.numpy(), a.numpy(), c.numpy()
        golden["step.z_next"] = built.step(z, a, c).numpy()
    if built.stream is not None:
        z, a, c = _stream_inputs(built)
        golden["stream.z"], golden["stream.a"], golden["stream.c"] = z.numpy(), a.numpy(), c.numpy()
        golden["stream.z_next"] = streamed_reference(built.model, built.step, z, a, c).numpy()
    return golden


def _episodes(built: Built) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """One held-out episode of each evaluation regime: (z, a, c) over its valid samples."""
    prep, out = built.prep, []
    codes = prep.meta.projection.context_codes
    for regime, episodes in prep.eval_episodes.items():
        length = int(episodes.length[0])
        code = torch.tensor(codes[regime], dtype=torch.float32).reshape(-1)
        out.append((episodes.z[0, :length].float(), episodes.a[0, :length].float(), code))
    if not out:
        raise UsageError("the dataset has no held-out episode to record golden vectors from")
    return out


def _windows(built: Built) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Teacher-forced windows of the model's context length: the start and the end of each episode."""
    window, rows = built.model.context_length, []
    for z, a, code in _episodes(built):
        if len(z) < window:
            continue
        for start in sorted({0, len(z) - window}):
            rows.append((z[start : start + window], a[start : start + window], code.expand(window, -1)))
    if not rows:
        raise UsageError(f"no held-out episode is as long as the model's context ({window} samples)")
    return tuple(torch.stack([row[k] for row in rows]) for k in range(3))  # type: ignore[return-value]


def _stream_inputs(built: Built) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, S, ·) samples of one episode per regime, S = min(STREAM_STEPS, the shortest episode)."""
    episodes = _episodes(built)
    steps = min(STREAM_STEPS, *(len(z) for z, _, _ in episodes))
    z = torch.stack([e[0][:steps] for e in episodes])
    a = torch.stack([e[1][:steps] for e in episodes])
    c = torch.stack([e[2] for e in episodes])
    return z, a, c


def streamed_reference(
    model: DynamicsModel, step: NRDStep, z: torch.Tensor, a: torch.Tensor, c: torch.Tensor
) -> torch.Tensor:
    """The next states the NRD env's own streamer gives for samples (B, S, ·) fed one per step."""
    from abstractor.dynamics.streaming import make_streamer

    batch, steps = z.shape[:2]
    streamer = make_streamer(model, batch)
    streamer.reset(torch.arange(batch), torch.zeros(batch, 0, model.token_dim))
    out = []
    with torch.no_grad():
        for t in range(steps):
            tokens = step.tokens(z[:, t], a[:, t], c)
            out.append(step.next_state(z[:, t], streamer.step(tokens).float()))
    return torch.stack(out, dim=1)
