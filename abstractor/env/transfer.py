"""The transfer stage: the learned policy, unchanged, in the high-fidelity simulator.

Same task, same observation and action processing, same shield (unless a battery overrides its
params: `Battery.shield_overrides`); only the provider differs (`BackendProvider`). Evaluation
starts are fresh rest-start recordings (never seen in training), `references_per_regime` per
regime, held-out regimes included, seeded by `transfer.seed`. Each env runs one episode: the
simulator is reset with the start's scene seed, the start's first commands are replayed to fill the
history, then the policy drives until the task truncates or terminates the episode, the simulator
ends it (its own contact or limit checks) or it fails. What an episode and a battery show is the
task's to say (`Task.summarize_episode`, `Task.summarize_battery`): tracking errors for a tracking
task, success and closest approach for a goal task.

The first battery also runs, from the same starts and with the same policy, task and shield, inside
the NRD the policy was trained in (``nrd_battery`` in ``transfer.json``): the gap between the two is
what the surrogate got wrong where the policy went, the rest is the policy's own tracking.

Writes ``<runs>/<name>/transfer-<key>/``: ``transfer.json`` and ``frames/`` (rendered frames). The
directory appears complete or not at all (written under a temporary name, then renamed), and a
complete one is reused.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import ValidationError

from abstractor import registry as reg
from abstractor.contracts.backend import Simulation
from abstractor.contracts.shield import Shield
from abstractor.data.metadata import collection_key
from abstractor.dynamics.checkpoint import context_length, load_model, read_meta
from abstractor.env.backend_provider import BackendProvider
from abstractor.env.build import build_backend, build_shield, build_task, derived_plugins
from abstractor.env.learn import history_length, learn_key, reference_length
from abstractor.env.references import Segment, record_references
from abstractor.env.rendering import missing_gl_context, render_error
from abstractor.env.task_env import TaskEnv
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.runs import run_dir, stage_key
from abstractor.spec import AbstractionSpec

FRAME = (640, 400)
"""Width and height of the frames of transfer rollouts."""

TRANSFER_SECTIONS = ("transfer", "derived", "backend", "regimes")
"""What transfer reads of the spec beyond its policy: every regime (held-out ones too) and the
derived truths it reads from the simulator."""


def transfer_key(spec: AbstractionSpec, policy_dir: Path | None = None) -> str:
    """The transfer's key: its spec sections, the policy's key and the dataset's (the backend's identity).

    Args:
        spec: The resolved spec.
        policy_dir: A policy directory other than the spec's own; its `policy.pt`'s content is keyed.
    """
    if policy_dir is None:
        policy = learn_key(spec)
    else:
        policy = hashlib.sha256((Path(policy_dir) / "policy.pt").read_bytes()).hexdigest()
    return stage_key(spec, TRANSFER_SECTIONS, extra={"upstream": policy, "backend": collection_key(spec)})


def transfer_dir(spec: AbstractionSpec, runs_dir: str | Path, policy_dir: Path | None = None) -> Path:
    """``<runs>/<name>/transfer-<key>``; its ``transfer.json`` exists once the transfer is complete."""
    return run_dir(spec, runs_dir) / f"transfer-{transfer_key(spec, policy_dir)}"


def load_policy(policy_dir: Path) -> Any:
    """The exported TorchScript policy of a policy directory."""
    path = policy_dir / "policy.pt"
    if not path.is_file():
        raise UsageError(f"{policy_dir} holds no exported policy (policy.pt); run `abstractor learn` first")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 deprecates TorchScript loading
        return torch.jit.load(str(path))


def transfer(
    spec: AbstractionSpec,
    policy_dir: Path,
    out: Path,
    nrd: Path,
    recordings: Path,
    policy_nrd: Path | None = None,
    say: Callable[[str], None] | None = None,
) -> Path:
    """The transfer stage: evaluate the policy in `policy_dir` in the backend into `out`, or reuse the
    finished transfer there. `abstractor.stages.ensure_transfer` finds these for a spec.

    Each of the task's batteries (`Task.batteries`) runs one episode per env on fresh rest-start
    recordings; `transfer.json` holds, per battery, every episode's summary and the battery's summary
    table (`Task.summarize_episode`, `Task.summarize_battery`) and the shield it ran with (plugin
    and params, `Battery.shield_overrides` merged in; null without one); its top-level "references"
    and "summary" repeat the first battery. `out` appears only once complete.

    Args:
        nrd: An NRD checkpoint of the spec (its projection and context length say what the policy
            observes and how much history a start needs).
        recordings: Where the rest-start recordings are read from or written to (`recordings_dir`).
        policy_nrd: The NRD checkpoint the policy was trained in: the first battery runs inside it
            too; None skips that.
        say: Where progress lines go (recording the starts, each battery's steps with an ETA).

    Returns:
        The ``transfer.json`` in `out`.
    """
    load_policy(policy_dir)  # fails with a sentence when there is none
    if (out / "transfer.json").is_file():
        return out / "transfer.json"
    tmp = out.with_name(f"{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        _transfer(spec, policy_dir, nrd, recordings, policy_nrd, tmp, say or (lambda _: None))
        try:
            tmp.rename(out)
        except OSError:  # another process finished the same transfer first
            if not (out / "transfer.json").is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out / "transfer.json"


def _transfer(
    spec: AbstractionSpec,
    policy_dir: Path,
    nrd: Path,
    recordings: Path,
    checkpoint: Path | None,
    out_dir: Path,
    say: Callable[[str], None],
) -> None:
    """The transfer of `policy_dir`, written into `out_dir` (``transfer.json``, ``frames/``)."""
    meta = read_meta(nrd)
    projection = meta.projection
    backend = build_backend(spec)
    derived = derived_plugins(spec, projection)
    regimes = spec.transfer.regimes or tuple(spec.regimes)
    history = history_length(spec, context_length(meta.model_plugin, meta.model_params, projection))
    length = reference_length(spec)
    starts: dict[str, list[Segment]] = {}
    say(f"  transfer: {spec.transfer.references_per_regime} rest-start references per regime "
        f"({', '.join(regimes)}), recorded or read from {recordings} ...")  # fmt: skip
    for regime in regimes:
        starts[regime] = record_references(spec, backend, projection, derived, regime,
                                           spec.transfer.references_per_regime, length, history, spec.transfer.seed,
                                           recordings)  # fmt: skip
    # Every task's evaluation params: deterministic per env, seeded by the battery's seed.
    evaluation: dict[str, object] = {"evaluation": True, "seed": spec.transfer.seed}
    probe = BackendProvider(spec, backend, projection, derived, tuple(spec.regimes), 1)
    probe_task = build_task(spec, probe.layout, starts[regimes[0]][:1], 1, evaluation)
    own_shield = build_shield(spec)
    if own_shield is not None and probe_task.uses_shield:  # batteries() may read the spec's shield
        probe_task.attach_shield(own_shield)
    batteries = probe_task.batteries()
    probe.close()
    shields = [battery_shield(spec, b.name, b.shield_overrides) for b in batteries]  # a bad one fails first
    policy = load_policy(policy_dir)
    out: dict[str, Any] = {"batteries": {}}
    for k, battery in enumerate(batteries):
        segments = _battery_segments(battery, regimes, starts)
        provider = BackendProvider(spec, backend, projection, derived, tuple(spec.regimes), len(segments))
        task = build_task(spec, provider.layout, segments, len(segments), {**evaluation, **battery.overrides})
        shield = shields[k]
        env = TaskEnv(task, provider, shield, auto_reset=False)
        episodes = run_battery(env, policy, segments, out_dir / "frames" if k == 0 else None,
                               progress=_progress(say, f"battery {battery.name}", len(segments)))  # fmt: skip
        provider.close()
        out["batteries"][battery.name] = {
            "episodes": episodes,
            "summary": task.summarize_battery(battery.name, episodes),
            "shield": None
            if shield is None or spec.shield is None
            else {"plugin": spec.shield.plugin, "params": shield.params.model_dump(mode="json")},
        }
    first = next(iter(out["batteries"].values()))
    out["references"], out["summary"] = first["episodes"], first["summary"]
    if checkpoint is not None:
        battery = batteries[0]
        segments = _battery_segments(battery, regimes, starts)
        say(f"  transfer: battery {battery.name} again inside the NRD the policy was trained in ...")
        out["nrd_battery"] = nrd_battery(spec, checkpoint, policy, battery.name, segments,
                                         {**evaluation, **battery.overrides}, shields[0])  # fmt: skip
    (out_dir / "transfer.json").write_text(json.dumps(out, indent=2))


def _battery_segments(
    battery: Any, regimes: Sequence[str], starts: dict[str, list[Segment]]
) -> list[Segment]:
    """The starts a battery runs from: its regimes' (default: every transfer regime), at most its `num_envs`."""
    segments = [s for r in (battery.regimes or regimes) for s in starts[r]]
    return segments if battery.num_envs is None else segments[: battery.num_envs]


@torch.no_grad()
def nrd_battery(
    spec: AbstractionSpec,
    checkpoint: Path,
    policy: Any,
    name: str,
    segments: list[Segment],
    params: dict[str, Any],
    shield: Shield | None,
) -> dict[str, Any]:
    """Battery `name` run inside the NRD `checkpoint` instead of the simulator (members' mean for an
    ensemble): the same starts, task params and shield; the summary is the task's, as in the simulator."""
    from abstractor.env.nrd_provider import NRDProvider

    assert spec.learner is not None
    model, meta = load_model(checkpoint)
    derived = derived_plugins(spec, meta.projection)
    provider = NRDProvider(model, meta.projection, meta.normalization, derived, tuple(spec.regimes),
                           len(segments), spec.sample_dt, context=spec.learner.nrd_context)  # fmt: skip
    task = build_task(spec, provider.layout, segments, len(segments), params)
    env = TaskEnv(task, provider, shield, auto_reset=False)
    episodes = run_battery(env, policy, segments)
    return {"battery": name, "nrd": str(checkpoint), "episodes": episodes,
            "summary": task.summarize_battery(name, episodes)}  # fmt: skip


def battery_shield(spec: AbstractionSpec, battery: str, overrides: dict[str, Any]) -> Shield | None:
    """The shield a battery runs with: the spec's shield params with the battery's `shield_overrides`
    merged over them, validated by the shield plugin's params model.

    Args:
        spec: The resolved spec.
        battery: The battery's name (for the error message).
        overrides: `Battery.shield_overrides`; {}: the spec's own shield (`build_shield`).

    Returns:
        The shield, or None when the spec has none and there are no overrides.

    Raises:
        UsageError: overrides without a shield section, or merged params the plugin rejects.
    """
    if not overrides:
        return build_shield(spec)
    if spec.shield is None:
        raise UsageError(f"transfer battery '{battery}' overrides the shield ({overrides}), but spec "
                         f"'{spec.name}' has no shield section")  # fmt: skip
    info = reg.shields.get(spec.shield.plugin)
    try:
        params = validate_params(info.params, {**spec.shield.params, **overrides})
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'params'}: {e['msg']}" for e in exc.errors())
        raise UsageError(f"transfer battery '{battery}': shield_overrides {overrides} are not valid "
                         f"{spec.shield.plugin} params: {problems}") from None  # fmt: skip
    shield: Shield = info.obj(params)
    return shield


def _progress(say: Callable[[str], None], name: str, episodes: int) -> Callable[[int, int, int], None]:
    """A `run_battery` progress callback that says, about every tenth of the episode length, the step,
    the episodes still running and the ETA, and the battery's wall time at the end."""
    started = time.perf_counter()
    said = [-1]

    def progress(step: int, total: int, running: int) -> None:
        elapsed = time.perf_counter() - started
        if running == 0 or step >= total:
            say(f"  transfer: {name}: {episodes} episodes done in {elapsed:.0f} s")
        elif step * 10 // total > said[0]:
            said[0] = step * 10 // total
            eta = elapsed / max(step, 1) * (total - step)
            say(f"  transfer: {name}: step {step}/{total}, {running}/{episodes} episodes running, "
                f"ETA {eta:.0f} s")  # fmt: skip

    return progress


@torch.no_grad()
def run_battery(
    env: TaskEnv,
    policy: Any,
    segments: list[Segment],
    frames_dir: Path | None = None,
    progress: Callable[[int, int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Drive every env through one episode; each env's summary from its trace (`Task.trace`).

    With `frames_dir`, the first env of each regime is rendered at a quarter and two thirds of the
    episode when the backend can render (headless: MUJOCO_GL=egl). `progress` is called after every
    step with (steps done, the most steps an episode can take, episodes still running).
    """
    frame_steps = (max(1, env.max_episode_length // 4), 2 * env.max_episode_length // 3)
    n = env.num_envs
    active = torch.ones(n, dtype=torch.bool)
    traces: list[dict[str, list[float]]] = [{} for _ in range(n)]
    status = ["completed"] * n
    obs = env.obs.clone()  # TaskEnv reset every env when it was built

    def record(ids: list[int]) -> None:
        values = {k: v.detach().double().cpu().numpy() for k, v in env.task.trace(env.provider).items()}
        for i in ids:
            for key, column in values.items():
                traces[i].setdefault(key, []).append(float(column[i]))

    record(list(range(n)))
    first_of_regime: dict[str, int] = {}
    for i, segment in enumerate(segments):
        first_of_regime.setdefault(segment.regime, i)
    reasons = getattr(env.provider, "reason", [""] * n)
    for step in range(env.max_episode_length + 1):
        if not active.any():
            break
        if frames_dir is not None and step in frame_steps:
            _render(env, first_of_regime, active, frames_dir, step)
        obs, _, terminated, truncated, extras = env.step(policy(obs.float()))
        ids = active.nonzero().flatten().tolist()
        record(ids)
        for i in ids:
            if bool(extras["failed"][i]):
                status[i] = f"failed: {reasons[i]}" if reasons[i] else "failed"
            elif bool(extras["ended"][i]):
                status[i] = f"ended: {reasons[i]}"
            elif bool(terminated[i]):
                status[i] = "terminated"
            if bool(terminated[i]) or bool(truncated[i]):
                active[i] = False
        if progress is not None:
            progress(step + 1, env.max_episode_length + 1, int(active.sum()))
    episodes = []
    for i, segment in enumerate(segments):
        trace = {k: np.array(v) for k, v in traces[i].items()}
        summary = env.task.summarize_episode(i, trace, status[i])
        episodes.append({"regime": segment.regime, "seed": segment.seed, "source": segment.source, **summary})
    return episodes


def _render(env: TaskEnv, envs: dict[str, int], active: torch.Tensor, out: Path, step: int) -> None:
    """Save a frame of each regime's first env, when GL can render here.

    Without a GL context (none can be made, or none was chosen on a headless machine) no frame is
    saved, with one warning, and neither for a backend that does not render; any other rendering
    error stops the transfer.

    Raises:
        UsageError: the simulation failed to render for another reason.
    """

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
        if type(sims[i]).render is Simulation.render:  # this backend does not render
            return
        try:
            frame = sims[i].render(*FRAME)
        except Exception as exc:
            if not missing_gl_context(exc):
                raise render_error(exc, *FRAME) from None
            # Frames are optional: without a GL context the transfer goes on without them.
            warnings.warn(f"transfer: no frames rendered, no GL context ({exc}); headless rendering "
                          "needs MUJOCO_GL=egl or osmesa", RuntimeWarning, stacklevel=1)  # fmt: skip
            return
        matplotlib.image.imsave(out / f"{regime}_step{step:03d}.png", frame)
