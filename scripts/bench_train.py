"""NRD training throughput of a spec's model: its size, training tokens/s in fp32 and in bf16 autocast,
and the time of one open-loop rollout evaluation, on random data (no dataset needed).

    .venv/bin/python scripts/bench_train.py specs/hmmwv.yaml [--profile P] [--batches 20] [--threads N]

A training step is what `abstractor train` does per batch: forward (under autocast for bf16), the
spec's residual loss in fp32, backward, gradient-norm clip and an AdamW step, on training.batch_size
windows of the model's context. Each precision gets a freshly built model and optimizer; steps are
timed after an untimed warm-up and the median is reported. The rollout is
`abstractor.dynamics.evaluate.open_loop` over E = 2 × selection.episodes_per_regime episodes and the
longest selection horizon, seeded with one context of states: one model pass per predicted step.
Robot-agnostic: every size comes from the spec (state, action and context widths, model, training,
selection sections).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

import torch

from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.checkpoint import build_model
from abstractor.dynamics.evaluate import open_loop, residual_loss
from abstractor.dynamics.projection import Normalization, Projection
from abstractor.dynamics.train_step import optimizer_for
from abstractor.spec import AbstractionSpec, load_spec

WARMUP = 3


def projection_of(spec: AbstractionSpec) -> Projection:
    """The projection the spec would resolve to, without a dataset (bounds and circularity unused)."""
    codes: dict[str, tuple[float, ...]] = {}
    for name, regime in spec.regimes.items():
        code: list[float] = []
        for var, variable in spec.context.items():
            code += [1.0 if regime.context.get(var) == value else 0.0 for value in variable.values]
        codes[name] = tuple(code)
    return Projection(
        state_names=tuple(c.name for c in spec.state),
        state_signals=tuple(c.signal for c in spec.state),
        circular=tuple(bool(c.circular) for c in spec.state),
        action_names=tuple(c.name for c in spec.action),
        action_signals=tuple(c.signal for c in spec.action),
        action_low=tuple(c.range[0] if c.range else -1.0 for c in spec.action),
        action_high=tuple(c.range[1] if c.range else 1.0 for c in spec.action),
        context_codes=codes,
    )


def unit_normalization(projection: Projection) -> Normalization:
    """Zero means and unit stds: random data is already normalized."""
    n, m = projection.n_state, projection.n_action
    return Normalization(
        state_mean=(0.0,) * n,
        state_std=(1.0,) * n,
        action_mean=(0.0,) * m,
        action_std=(1.0,) * m,
        delta_mean=(0.0,) * n,
        delta_std=(1.0,) * n,
        delta_var_by_regime={},
    )


def fresh_model(spec: AbstractionSpec, projection: Projection) -> DynamicsModel:
    assert spec.model is not None
    torch.manual_seed(spec.training.seed)
    return build_model(spec.model.plugin, dict(spec.model.params), projection)


def step_times(spec: AbstractionSpec, projection: Projection, batches: int, bf16: bool) -> list[float]:
    """Seconds of each timed training step."""
    t = spec.training
    model = fresh_model(spec, projection).train()
    optimizer = optimizer_for(model, spec)
    generator = torch.Generator().manual_seed(0)
    shape = (t.batch_size, model.context_length)
    tokens = torch.randn(*shape, model.token_dim, generator=generator)
    targets = torch.randn(*shape, projection.n_state, generator=generator)
    weights = torch.ones(projection.n_state)
    times = []
    for k in range(WARMUP + batches):
        started = time.perf_counter()
        autocast = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with autocast:
            pred = model(tokens)
        loss = residual_loss(pred.float(), targets, weights, t.loss, t.huber_delta)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), t.grad_clip)
        optimizer.step()
        if k >= WARMUP:
            times.append(time.perf_counter() - started)
    return times


def rollout_time(spec: AbstractionSpec, projection: Projection) -> tuple[int, int, int, float]:
    """(episodes, seed length, predicted steps, seconds) of one open-loop rollout evaluation."""
    model = fresh_model(spec, projection).eval()
    norm = unit_normalization(projection)
    episodes = 2 * spec.selection.episodes_per_regime
    seed_len = model.context_length
    steps = round(max(spec.selection.horizons_s) / spec.sample_dt)
    generator = torch.Generator().manual_seed(1)
    z = torch.randn(episodes, seed_len + steps, projection.n_state, generator=generator)
    a = torch.rand(episodes, seed_len + steps, projection.n_action, generator=generator)
    code = next(iter(projection.context_codes.values()))
    open_loop(model, norm, z, a, code, seed_len, min(steps, WARMUP))  # warm-up
    started = time.perf_counter()
    open_loop(model, norm, z, a, code, seed_len, steps)
    return episodes, seed_len, steps, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("spec")
    parser.add_argument("--profile", "-p", default=None, help="spec profile (default: none)")
    parser.add_argument("--batches", type=int, default=20, help="timed training steps per precision")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    spec = load_spec(args.spec, args.profile)
    if spec.model is None:
        raise SystemExit(f"error: spec '{spec.name}' has no model section")
    projection = projection_of(spec)
    model = fresh_model(spec, projection)
    t = spec.training
    tokens = t.batch_size * model.context_length
    n_params = sum(p.numel() for p in model.parameters() if p.requires_grad)
    print(
        f"spec {spec.name}, profile {args.profile or '(none)'}: {spec.model.plugin} {dict(spec.model.params)}"
    )
    print(
        f"token width {model.token_dim} = {projection.n_state} state + {projection.n_action} action + "
        f"{projection.n_context} context; {n_params:,} parameters"
    )
    print(f"torch {torch.__version__}, CPU, {torch.get_num_threads()} intra-op thread(s)")
    print(
        f"training step: batch {t.batch_size} x context {model.context_length} = {tokens} tokens, "
        f"median of {args.batches} steps after {WARMUP} warm-up"
    )
    rates = {}
    print(f"  {'precision':<10}{'ms/step':>10}{'tokens/s':>12}")
    for name, bf16 in (("fp32", False), ("bf16", True)):
        median = statistics.median(step_times(spec, projection, args.batches, bf16))
        rates[name] = tokens / median
        print(f"  {name:<10}{1e3 * median:>10.1f}{rates[name]:>12,.0f}")
    print(f"  bf16 / fp32 throughput: {rates['bf16'] / rates['fp32']:.2f}x")
    episodes, seed_len, steps, seconds = rollout_time(spec, projection)
    print(
        f"open-loop rollout: {episodes} episodes x {steps} steps ({max(spec.selection.horizons_s):g} s at "
        f"{spec.sample_dt:g} s), seeded with {seed_len}: {seconds:.2f} s, {steps / seconds:,.0f} model "
        f"passes/s ({episodes * steps / seconds:,.0f} episode-steps/s)"
    )


if __name__ == "__main__":
    main()
