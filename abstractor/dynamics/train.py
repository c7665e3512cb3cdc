"""The NRD training stage: one-step teacher-forced training, per-epoch validation and rollout-based
checkpoint selection, resumable after a kill.

Layout of ``<runs>/<name>/nrd-<key>/``: ``epoch-NNNN.safetensors`` (weights + metadata),
``state.pt`` (optimizer, sampler and RNG state of the last epoch), ``metrics.jsonl`` (one line per
epoch), ``selection.json`` (selected epochs), ``tb/`` (TensorBoard), PNG plots.

The pieces of a training step (schedule, optimizer, state noise, rollout loss) are in
`abstractor.dynamics.train_step`; the per-epoch validation and the selection in
`abstractor.dynamics.train_selection`.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor.contracts.model import DynamicsModel
from abstractor.data.metadata import collection_key
from abstractor.data.reader import CombinedDataset, Dataset, open_dataset
from abstractor.dynamics.checkpoint import (
    CheckpointMeta,
    build_model,
    load_model,
    load_state,
    save_state,
    save_weights,
)
from abstractor.dynamics.ensemble import Ensemble
from abstractor.dynamics.evaluate import EvalEpisodes, load_episodes, residual_loss, round_robin
from abstractor.dynamics.projection import Normalization, Projection, channel_weights, compute_normalization
from abstractor.dynamics.sampler import EpisodeCache, WindowSampler
from abstractor.dynamics.train_selection import _select, _validate
from abstractor.dynamics.train_step import lr_at, optimizer_for, perturb_states, rollout_loss
from abstractor.errors import UsageError
from abstractor.runs import run_dir, stage_key
from abstractor.spec import AbstractionSpec

TRAIN_SECTIONS = (
    "state",
    "action",
    "context",
    "regimes.*.context",
    "derived",
    "model",
    "training",
    "selection",
)
"""What the NRD reads of the spec beyond its dataset (whose key `train_key` chains in)."""

TRAIN_EXCLUDED = ("derived.*.truth",)
"""Inside `TRAIN_SECTIONS` but read by transfer only."""


def train_key(spec: AbstractionSpec) -> str:
    """The NRD's key: its own spec sections and the key of the dataset it is trained on."""
    return stage_key(spec, TRAIN_SECTIONS, exclude=TRAIN_EXCLUDED, extra={"upstream": collection_key(spec)})


def train_dir(spec: AbstractionSpec, runs_dir: str | Path) -> Path:
    return run_dir(spec, runs_dir) / f"nrd-{train_key(spec)}"


@dataclass(kw_only=True)
class Prepared:
    """Everything training and evaluation share, built once."""

    spec: AbstractionSpec
    dataset: Dataset
    projection: Projection
    normalization: Normalization
    regimes: tuple[str, ...]
    eval_regimes: tuple[str, ...]
    cache: EpisodeCache
    train_ids: dict[str, list[int]]
    eval_episodes: dict[str, EvalEpisodes]
    weights: torch.Tensor
    meta: CheckpointMeta
    episode_weights: dict[int, float] | None = None


def prepare(
    spec: AbstractionSpec,
    dataset_path: Path,
    out: Path | None = None,
    slices: Sequence[Path] = (),
    mix: float = 0.5,
) -> Prepared:
    """Resolve the projection, splits, statistics and held-out episodes of the dataset at `dataset_path`.

    `abstractor.stages.ensure_prepared` collects the spec's dataset first when needed.

    Args:
        dataset_path: The collected dataset (``dataset.zarr``) of `spec`.
        out: The training directory; its ``normalization.json`` is reused when present (so a
            fine-tuned model keeps its base model's statistics), else written there.
        slices: More complete datasets of the same signals (`abstractor.refine` slices), trained on
            beside the spec's own, never changing it: within each regime they get `mix` of the
            draws, and validation takes as many of their episodes as of the base's.
    """
    if spec.model is None:
        raise UsageError(f"spec '{spec.name}' has no model section to train")
    dataset: Dataset = open_dataset(dataset_path)
    if slices:
        dataset = CombinedDataset([dataset, *(open_dataset(path) for path in slices)])
    projection = Projection.from_spec(spec, dataset)
    available = set(dataset.regimes)
    regimes = tuple(spec.training.domain_mix) or tuple(r for r in spec.training_regimes if r in available)
    for regime in regimes:
        if not dataset.select(split="train", regime=regime):
            raise UsageError(f"the dataset has no training episode of regime '{regime}'")
    train_ids = {r: [e.id for e in dataset.select(split="train", regime=r)] for r in regimes}
    norm_path = out / "normalization.json" if out else None
    if norm_path is not None and norm_path.is_file():
        normalization = Normalization.from_json(norm_path.read_text())
    else:
        normalization = compute_normalization(
            projection, dataset, [i for ids in train_ids.values() for i in ids]
        )
        if norm_path is not None:
            tmp = norm_path.with_name(norm_path.name + ".tmp")
            tmp.write_text(normalization.to_json())
            os.replace(tmp, norm_path)
    cache = EpisodeCache(dataset, projection)
    eval_regimes = tuple(r for r in spec.training_regimes if r in available and dataset.select("val", r))
    unscored = [r for r, w in spec.selection.balance.items() if w > 0 and r not in eval_regimes]
    if unscored or not eval_regimes:
        names = ", ".join(f"'{r}'" for r in unscored) or "any training regime"
        raise UsageError(
            f"the dataset has no validation episode of regime {names} to select checkpoints on; "
            "collect more episodes (collection.episodes) or raise collection.val_ratio"
        )
    count = spec.selection.episodes_per_regime
    picked = {r: round_robin(dataset, r, count) for r in eval_regimes}
    episode_weights = None
    if isinstance(dataset, CombinedDataset):
        base = {r: [i for i in ids if dataset.part[i] == 0] for r, ids in picked.items()}
        extra = {r: [i for i in _val_ids(dataset, r) if dataset.part[i] > 0][:count] for r in eval_regimes}
        picked = {r: base[r][:count] + extra[r] for r in eval_regimes}
        episode_weights = slice_weights(dataset, train_ids, mix)
    eval_episodes = {r: load_episodes(cache, ids) for r, ids in picked.items() if ids}
    t = spec.training
    weights = torch.from_numpy(
        channel_weights(
            t.channel_weights, normalization, projection.state_names, dict(t.explicit_weights), regimes,
            integrated=[i for i, _ in projection.integrals],
        )
    )  # fmt: skip
    assert spec.model is not None
    meta = CheckpointMeta(spec.model.plugin, dict(spec.model.params), projection, normalization,
                          dataset.collection_key, spec.model_dump_json(), epoch=-1,
                          ensemble=spec.model.ensemble)  # fmt: skip
    return Prepared(spec=spec, dataset=dataset, projection=projection, normalization=normalization,
                    regimes=regimes, eval_regimes=eval_regimes, cache=cache, train_ids=train_ids,
                    eval_episodes=eval_episodes, weights=weights, meta=meta,
                    episode_weights=episode_weights)  # fmt: skip


def _val_ids(dataset: Dataset, regime: str) -> list[int]:
    return [r.id for r in dataset.select(split="val", regime=regime)]


def slice_weights(dataset: CombinedDataset, train_ids: dict[str, list[int]], mix: float) -> dict[int, float]:
    """Per-episode draw weights giving the slices `mix` of each regime's windows (by length otherwise)."""
    lengths = {record.id: record.length for record in dataset.episodes}
    weights: dict[int, float] = {}
    for ids in train_ids.values():
        groups = [[i for i in ids if dataset.part[i] == 0], [i for i in ids if dataset.part[i] > 0]]
        if not groups[1]:
            continue
        for group, share in zip(groups, (1.0 - mix, mix), strict=True):
            total = sum(lengths[i] for i in group)
            for i in group:
                weights[i] = share / total * len(ids) if total else 0.0
    return weights


def member_episodes(
    train_ids: dict[str, list[int]], members: int, bootstrap: bool, seed: int
) -> list[dict[str, list[int]]]:
    """Training episodes per sampler: one shared set, or one bootstrap resample per member.

    A resample draws, per regime, as many episodes as there are with replacement (member i from
    seed + i); a repeated episode is sampled in proportion to its count.
    """
    if not bootstrap or members == 1:
        return [train_ids]
    out = []
    for i in range(members):
        rng = np.random.default_rng([seed, i])
        out.append(
            {
                r: [int(x) for x in rng.choice(ids, size=len(ids), replace=True)]
                for r, ids in train_ids.items()
            }
        )
    return out


@dataclass
class EpochResult:
    epoch: int
    train_loss: float
    val_loss: float
    score: float
    metrics: dict[str, Any]


def train(
    spec: AbstractionSpec,
    dataset_path: Path,
    out: Path,
    progress: Callable[[str, int, int, dict[str, float]], None] | None = None,
) -> Path:
    """The NRD stage: train (or resume training) the model of `spec` on the dataset at `dataset_path`
    into `out`; returns `out`. `abstractor.stages.ensure_nrd` finds both for a spec."""
    out.mkdir(parents=True, exist_ok=True)
    fit(spec, prepare(spec, dataset_path, out), out, progress)
    return out


def fit(
    spec: AbstractionSpec,
    prep: Prepared,
    out: Path,
    progress: Callable[[str, int, int, dict[str, float]], None] | None = None,
    init: dict[str, torch.Tensor] | None = None,
) -> None:
    """Train (or resume) into `out`: checkpoints, metrics and selection (see the module docstring).

    Args:
        prep: The data (`prepare`); `prep.episode_weights` scales how often each episode is sampled.
        init: Weights to start from (fine-tuning) instead of a fresh initialization; ignored on resume.
    """
    t = spec.training
    torch.manual_seed(t.seed)
    assert spec.model is not None
    members = spec.model.ensemble
    model = build_model(spec.model.plugin, dict(spec.model.params), prep.projection, members,
                        seed=t.seed if members > 1 else None)  # fmt: skip
    if members > 1:
        torch.manual_seed(t.seed)  # noise and dropout draws as a single model's
    if init is not None:
        model.load_state_dict(init)
    parts = list(model.members) if isinstance(model, Ensemble) else [model]
    optimizer = optimizer_for(model, spec)
    mix = t.domain_mix or {r: 1 / len(prep.regimes) for r in prep.regimes}
    samplers = [
        WindowSampler(
            prep.cache,
            prep.normalization,
            ids,
            mix,
            t.batch_size,
            model.context_length,
            t.seed + i,
            prep.episode_weights,
        )
        for i, ids in enumerate(member_episodes(prep.train_ids, members, spec.model.bootstrap, t.seed))
    ]
    start_epoch, history = 0, []
    state_path = out / "state.pt"
    if state_path.is_file():
        state = load_state(state_path)
        start_epoch = int(state["epoch"]) + 1
        weights_path = out / f"epoch-{int(state['epoch']):04d}.safetensors"
        loaded, _ = load_model(weights_path, prep.meta)
        model.load_state_dict(loaded.state_dict())
        optimizer.load_state_dict(state["optimizer"])
        sampler_states = json.loads(state["sampler"])
        for sampler, sampler_state in zip(
            samplers, sampler_states if isinstance(sampler_states, list) else [sampler_states], strict=True
        ):
            sampler.set_state(sampler_state)
        torch.set_rng_state(state["torch_rng"])
        history = [
            json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()[:start_epoch]
        ]
    (out / "metrics.jsonl").write_text("".join(json.dumps(h) + "\n" for h in history))
    forwards: list[Callable[[torch.Tensor], torch.Tensor]] = [
        torch.compile(part) if t.compile else part for part in parts
    ]
    n_state = prep.projection.n_state
    stats = prep.normalization.arrays()
    noise_gain = torch.from_numpy((stats["state_std"] / stats["delta_std"]).astype(np.float32))
    writer = _tensorboard(out)
    step = start_epoch * t.batches_per_epoch
    for epoch in range(start_epoch, t.epochs):
        model.train()
        started, running = time.perf_counter(), 0.0
        for k in range(t.batches_per_epoch):
            for group in optimizer.param_groups:
                group["lr"] = lr_at(step, spec)
            batches = [sampler.sample() for sampler in samplers]
            losses = []
            for i, forward in enumerate(forwards):
                batch = batches[i % len(batches)]
                tokens, targets = batch.tokens, batch.targets
                if t.state_noise > 0:
                    tokens, targets = perturb_states(tokens, targets, n_state, t.state_noise, noise_gain)
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=t.precision == "bf16"):
                    pred = forward(tokens)
                member_loss = residual_loss(pred.float(), targets, prep.weights, t.loss, t.huber_delta)
                if t.rollout_loss is not None:
                    rolled = rollout_loss(
                        forward, tokens, targets, pred.float(), prep, t.rollout_loss.horizon
                    )
                    member_loss = member_loss + t.rollout_loss.weight * rolled
                losses.append(member_loss)
            # Members share no weights: the sum's gradient is each member's own, clipped per member.
            loss = torch.stack(losses).sum()
            if not torch.isfinite(loss):
                raise UsageError(
                    f"training diverged at epoch {epoch}, step {k} (loss {loss.item()}); lower training.lr"
                )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            for part in parts:
                torch.nn.utils.clip_grad_norm_(part.parameters(), t.grad_clip)
            optimizer.step()
            running += loss.item() / len(parts)
            step += 1
            if progress:
                progress("train", epoch, k + 1, {"loss": running / (k + 1)})
        train_time = time.perf_counter() - started
        record = _validate(prep, model, epoch, running / t.batches_per_epoch, train_time)
        history.append(record)
        _checkpoint(out, model, optimizer, samplers, prep.meta, epoch, record)
        if writer is not None:
            for name, value in _flat(record).items():
                writer.add_scalar(name, value, epoch)
            writer.flush()
        if progress:
            progress(
                "epoch",
                epoch,
                t.batches_per_epoch,
                {"score": record["score"], "val_loss": record["val_loss"]},
            )
    _select(out, history)


def _checkpoint(out: Path, model: DynamicsModel, optimizer: torch.optim.Optimizer,
                samplers: list[WindowSampler], meta: CheckpointMeta, epoch: int,
                record: dict[str, Any]) -> None:  # fmt: skip
    from dataclasses import replace

    save_weights(out / f"epoch-{epoch:04d}.safetensors", model, replace(meta, epoch=epoch))
    with (out / "metrics.jsonl").open("a") as handle:
        handle.write(json.dumps(record) + "\n")
    # The state is written last: a kill before this line replays the epoch on resume.
    save_state(out / "state.pt", {
        "epoch": epoch,
        "optimizer": optimizer.state_dict(),
        "sampler": json.dumps(
            samplers[0].state() if len(samplers) == 1 else [sampler.state() for sampler in samplers]
        ),
        "torch_rng": torch.get_rng_state(),
    })  # fmt: skip


def selected_checkpoint(out: Path) -> Path:
    """The checkpoint kept by rollout-based selection."""
    path = out / "selection.json"
    if not path.is_file():
        raise UsageError(f"{out} holds no finished training run; run `abstractor train` first")
    return out / f"epoch-{json.loads(path.read_text())['selected_epoch']:04d}.safetensors"


def _flat(record: dict[str, Any], prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for key, value in record.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}/"))
        elif isinstance(value, int | float) and key != "epoch" and math.isfinite(value):
            out[f"{prefix}{key}"] = float(value)
    return out


def _tensorboard(out: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(out / "tb"))
