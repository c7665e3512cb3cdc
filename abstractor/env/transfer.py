"""The transfer stage: the learned policy, unchanged, in the high-fidelity simulator.

Same task, same observation and action processing; only the provider differs (`BackendProvider`).
Evaluation references are fresh rest-start recordings (never seen in training), `references_per_regime`
per regime, held-out regimes included. Each env drives one reference once: the simulator is reset with
the reference's scene seed, the reference's first commands are replayed to fill the history, then the
policy drives until the reference ends (completed) or the task terminates the episode.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor.dynamics.checkpoint import read_meta
from abstractor.dynamics.train import selected_checkpoint, train_dir
from abstractor.env.backend_provider import BackendProvider
from abstractor.env.build import build_backend, build_task, derived_plugins
from abstractor.env.learn import history_length, learn, learn_dir, reference_length
from abstractor.env.references import Segment, record_references
from abstractor.env.task_env import TaskEnv
from abstractor.errors import UsageError
from abstractor.spec import AbstractionSpec


def load_policy(policy_dir: Path) -> Any:
    """The exported TorchScript policy of a policy directory."""
    path = policy_dir / "policy.pt"
    if not path.is_file():
        raise UsageError(f"{policy_dir} holds no exported policy (policy.pt); run `abstractor learn` first")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 deprecates TorchScript loading
        return torch.jit.load(str(path))


def transfer(spec: AbstractionSpec, runs_dir: str | Path = "runs", policy_dir: Path | None = None) -> Path:
    """Evaluate the spec's policy in the backend; writes ``transfer.json`` in the policy directory."""
    policy_dir = policy_dir or learn_dir(spec, runs_dir)
    if not (policy_dir / "policy.pt").is_file():
        learn(spec, runs_dir)
    nrd = train_dir(spec, runs_dir)
    meta = read_meta(selected_checkpoint(nrd))
    projection = meta.projection
    backend = build_backend(spec)
    derived = derived_plugins(spec, projection)
    regimes = spec.transfer.regimes or tuple(spec.regimes)
    history = history_length(spec, int(meta.model_params.get("context", 16)))
    length = reference_length(spec)
    segments: list[Segment] = []
    for regime in regimes:
        segments += record_references(spec, backend, projection, derived, regime,
                                      spec.transfer.references_per_regime, length, history, spec.transfer.seed)  # fmt: skip
    provider = BackendProvider(spec, backend, projection, derived, tuple(spec.regimes), len(segments))
    task = build_task(spec, provider.layout, segments, len(segments), {"evaluation": True})
    env = TaskEnv(task, provider)
    policy = load_policy(policy_dir)
    frames_dir = policy_dir / "frames"
    results = run_battery(env, policy, segments, frames_dir)
    summary = summarize(results, regimes)
    out = policy_dir / "transfer.json"
    out.write_text(json.dumps({"references": results, "summary": summary}, indent=2))
    provider.close()
    return out


@torch.no_grad()
def run_battery(
    env: TaskEnv,
    policy: Any,
    segments: list[Segment],
    frames_dir: Path | None = None,
) -> list[dict[str, Any]]:
    """Drive every env through its first episode; per-reference errors and paths.

    With `frames_dir`, the first reference of each regime is rendered at a quarter and two thirds of the episode
    when the backend can render (headless: MUJOCO_GL=egl).
    """
    frame_steps = (max(1, env.max_episode_length // 4), 2 * env.max_episode_length // 3)
    n = env.num_envs
    active = torch.ones(n, dtype=torch.bool)
    errors: list[list[float]] = [[] for _ in range(n)]
    yaw_errors: list[list[float]] = [[] for _ in range(n)]
    paths: list[list[list[float]]] = [[] for _ in range(n)]
    status = ["completed"] * n
    obs = env.obs.clone()
    layout = env.provider.layout
    ix, iy = layout.d("pose", "x"), layout.d("pose", "y")
    first_of_regime: dict[str, int] = {}
    for i, segment in enumerate(segments):
        first_of_regime.setdefault(segment.regime, i)
    for step in range(env.max_episode_length + 1):
        if not active.any():
            break
        if frames_dir is not None and step in frame_steps:
            _render(env, first_of_regime, active, frames_dir, step)
        pose_before = env.provider.derived["pose"].clone()
        obs, _, terminated, truncated, extras = env.step(policy(obs.float()))
        metrics = extras["metrics"]
        for i in active.nonzero().flatten().tolist():
            errors[i].append(float(metrics["position_error"][i]))
            yaw_errors[i].append(float(metrics["yaw_error"][i]))
            paths[i].append([float(pose_before[i, ix]), float(pose_before[i, iy])])
            if bool(terminated[i]):
                status[i] = "terminated"
            if bool(terminated[i]) or bool(truncated[i]):
                active[i] = False
    results = []
    for i, segment in enumerate(segments):
        e = np.array(errors[i]) if errors[i] else np.array([math.nan])
        yaw = np.array(yaw_errors[i]) if yaw_errors[i] else np.array([math.nan])
        ref = segment.derived["pose"][segment.history - 1 :: env.task.action_repeat, [ix, iy]].tolist()
        results.append({
            "regime": segment.regime, "seed": segment.seed, "source": segment.source, "status": status[i],
            "steps": len(errors[i]), "xy_rmse": float(np.sqrt(np.mean(e**2))), "mean_error": float(e.mean()),
            "final_error": float(e[-1]), "yaw_rmse": float(np.sqrt(np.mean(yaw**2))),
            "path": paths[i], "reference": ref,
        })  # fmt: skip
    return results


def _render(env: TaskEnv, envs: dict[str, int], active: torch.Tensor, out: Path, step: int) -> None:
    import os

    sims = getattr(env.provider, "sims", None)
    # Without a display, GL must have been chosen before MuJoCo was imported (the CLI does it).
    if sims is None or (
        not os.environ.get("DISPLAY") and os.environ.get("MUJOCO_GL") not in ("egl", "osmesa")
    ):
        return
    import matplotlib.image

    out.mkdir(parents=True, exist_ok=True)
    for regime, i in envs.items():
        if not bool(active[i]) or sims[i] is None:
            continue
        try:
            frame = sims[i].render(640, 400)
        except Exception:  # rendering is best-effort: no GL context on this machine
            return
        matplotlib.image.imsave(out / f"{regime}_step{step:03d}.png", frame)


def summarize(results: list[dict[str, Any]], regimes: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """Median / mean / IQR of XY RMSE per regime, and completed counts."""
    out = {}
    for regime in regimes:
        rows = [r for r in results if r["regime"] == regime]
        rmse = np.array([r["xy_rmse"] for r in rows])
        q1, median, q3 = np.percentile(rmse, [25, 50, 75])
        out[regime] = {
            "references": len(rows),
            "completed": sum(r["status"] == "completed" for r in rows),
            "median_xy_rmse": float(median),
            "mean_xy_rmse": float(rmse.mean()),
            "iqr_low": float(q1),
            "iqr_high": float(q3),
            "median_yaw_rmse": float(np.median([r["yaw_rmse"] for r in rows])),
            "median_final_error": float(np.median([r["final_error"] for r in rows])),
        }
    return out
