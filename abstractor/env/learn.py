"""The learn stage: PPO (or another learner plugin) inside thousands of copies of the frozen NRD.

Writes ``<runs>/<name>/policy-<key>/``: the learner's logs and checkpoints, the exported policy
(TorchScript, ONNX), ``references.json`` (which recordings the training references came from),
``throughput.json`` (NRD environment transitions per second during learning) and
``learn_summary.json`` (per learner iteration: env steps, and those with a diverged NRD state or a
non-finite reward).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from abstractor import registry as reg
from abstractor.contracts.learner import Learner
from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.checkpoint import CheckpointMeta, load_model
from abstractor.dynamics.projection import Normalization
from abstractor.dynamics.streaming import Mode
from abstractor.dynamics.train import Prepared, train_key
from abstractor.env.build import build_shield, build_task, derived_plugins, task_params
from abstractor.env.nrd_provider import NRDProvider
from abstractor.env.references import Segment, segments_from_dataset
from abstractor.env.task_env import RslRlVecEnv, TaskEnv
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.runs import run_dir, stage_key
from abstractor.spec import AbstractionSpec

LEARN_SECTIONS = ("task", "learner", "shield")
"""What the policy reads of the spec beyond its NRD (whose key `learn_key` chains in)."""

LEARN_EXCLUDED = ("learner.max_diverged_fraction",)
"""Decides whether learning goes on, not what it writes."""


def learn_key(spec: AbstractionSpec) -> str:
    """The policy's key: its own spec sections and the key of the NRD it learns in."""
    return stage_key(spec, LEARN_SECTIONS, exclude=LEARN_EXCLUDED, extra={"upstream": train_key(spec)})


class DivergenceMonitor:
    """Counts, per learner iteration, the env steps with a diverged NRD state or a non-finite reward.

    Each `iteration` call reads the env's counts since the previous call, appends them to
    ``learn_summary.json`` and stops the run when their fraction exceeds the limit.

    Args:
        env: The learning environment.
        path: The ``learn_summary.json`` to write.
        limit: `learner.max_diverged_fraction`.
    """

    def __init__(self, env: TaskEnv, path: Path, limit: float) -> None:
        self.env, self.path, self.limit = env, path, limit
        old = json.loads(path.read_text())["iterations"] if path.is_file() else []
        self.iterations: list[dict[str, float | int | str]] = old

    def iteration(self, label: int | str) -> None:
        """Record the counts of iteration `label` (1-based, or "all").

        Raises:
            UsageError: more than `limit` of its env steps diverged.
        """
        counts = self.env.take_counts()
        fraction = counts["diverged"] / max(1, counts["env_steps"])
        self.iterations = [r for r in self.iterations if r["iteration"] != label]
        self.iterations.append({"iteration": label, **counts, "diverged_fraction": fraction})
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(
            json.dumps({"max_diverged_fraction": self.limit, "iterations": self.iterations}, indent=2)
        )
        tmp.replace(self.path)
        if fraction > self.limit:
            where = "the run" if label == "all" else f"PPO iteration {label}"
            raise UsageError(
                f"NRD states diverged in {100 * fraction:.1f} % of env steps in {where} "
                f"(limit {100 * self.limit:g} %, learner.max_diverged_fraction; counts in {self.path})"
            )


def learn_dir(spec: AbstractionSpec, runs_dir: str | Path) -> Path:
    return run_dir(spec, runs_dir) / f"policy-{learn_key(spec)}"


def reference_length(spec: AbstractionSpec) -> int:
    """Samples of a reference: the task's `reference_s`."""
    return round(task_params(spec).reference_s / spec.sample_dt)


def history_length(spec: AbstractionSpec, model_context: int) -> int:
    """Warm-start samples: enough for the NRD's context (`DynamicsModel.context_length`) and the task's
    own history (`TaskParams.history` policy steps of `action_repeat` samples)."""
    params = task_params(spec)
    return max(model_context, params.history * params.action_repeat) + 1


def nrd_env(
    spec: AbstractionSpec,
    prep: Prepared,
    model: DynamicsModel,
    normalization: Normalization,
    num_envs: int,
    mode: Mode = "auto",
    device: str | torch.device = "cpu",
) -> tuple[TaskEnv, list[Segment]]:
    """The spec's task over `num_envs` copies of the frozen `model`, and the training references."""
    assert spec.task is not None and spec.learner is not None
    derived = derived_plugins(spec, prep.projection)
    history = history_length(spec, model.context_length)
    segments = segments_from_dataset(
        prep.dataset, prep.projection, derived, prep.regimes, spec.learner.references_per_regime,
        reference_length(spec), history, seed=spec.training.seed,
    )  # fmt: skip
    uncertainty = spec.learner.uncertainty
    provider = NRDProvider(model, prep.projection, normalization, derived, tuple(spec.regimes), num_envs,
                           spec.sample_dt, context=spec.learner.nrd_context, device=device, mode=mode,
                           member=uncertainty.member if uncertainty else "mean", seed=spec.training.seed)  # fmt: skip
    task = build_task(spec, provider.layout, segments, num_envs, device=provider.device)
    return TaskEnv(task, provider, build_shield(spec), uncertainty=uncertainty), segments


def learn(
    spec: AbstractionSpec,
    prep: Prepared,
    checkpoint: Path,
    out: Path,
    say: Callable[[str], None] | None = None,
    expected: CheckpointMeta | None = None,
    init: Path | None = None,
    learner_params: dict[str, Any] | None = None,
) -> Path:
    """The learn stage: train the policy of `spec` inside the NRD `checkpoint` into `out` (resumed;
    done when ``done.json`` exists), its training references from `prep`'s dataset.

    `abstractor.stages.ensure_policy` finds the spec's selected NRD (training it first if needed).

    Args:
        expected: What the checkpoint must match (default `prep.meta`; a refined NRD was trained on
            more data than `prep`'s).
        init: A learner checkpoint to warm start from (`Learner.learn`).
        learner_params: Params merged over the spec's learner params (a refinement round's budget).
    """
    if spec.task is None or spec.learner is None:
        raise UsageError(f"spec '{spec.name}' needs task and learner sections to learn a policy")
    out.mkdir(parents=True, exist_ok=True)
    if (out / "done.json").is_file():
        return out
    model, meta = load_model(checkpoint, expected or prep.meta)
    env, segments = nrd_env(spec, prep, model, meta.normalization, spec.learner.num_envs)
    (out / "references.json").write_text(
        json.dumps([{"regime": s.regime, "source": s.source} for s in segments])
    )
    task = env.task
    learner_section = spec.learner
    info = reg.learners.get(learner_section.plugin)
    params = {**learner_section.params, **(learner_params or {})}
    learner: Learner = info.obj(validate_params(info.params, params))
    monitor = DivergenceMonitor(env, out / "learn_summary.json", learner_section.max_diverged_fraction)
    set_progress = getattr(learner, "set_progress", None)
    if set_progress is not None:
        every = max(1, int(params.get("iterations", 100)) // 20)

        def progress(done: int, total: int, reward: float) -> None:
            monitor.iteration(done)
            if say is not None and (done % every == 0 or done == total):
                spread = monitor.iterations[-1].get("disagreement")
                extra = f", NRD disagreement {spread:.4f}" if isinstance(spread, float) else ""
                say(f"  PPO iteration {done}/{total}: mean episode return {reward:.3f}{extra}")

        set_progress(progress)
    started = time.perf_counter()
    steps_before = env.total_steps
    learned = learner.learn(RslRlVecEnv(env), out / "learner", init)
    if set_progress is None:  # no per-iteration callback: the whole run is one window
        monitor.iteration("all")
    elapsed = time.perf_counter() - started
    transitions = (env.total_steps - steps_before) * env.num_envs
    exports = learner.export(learned, out)
    throughput = {
        "policy_steps_per_s": transitions / elapsed,
        "dynamics_steps_per_s": transitions * task.action_repeat / elapsed,
        "num_envs": env.num_envs,
        "wall_s": elapsed,
    }
    (out / "throughput.json").write_text(json.dumps(throughput, indent=2))
    (out / "done.json").write_text(
        json.dumps({"checkpoint": str(learned), "exports": [str(p) for p in exports], "nrd": str(checkpoint)})
    )
    return out
