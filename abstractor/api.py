"""`make_env`: the one public way to get a spec's environment from Python.

    import abstractor

    if __name__ == "__main__":  # the pipeline spawns worker processes: scripts need this guard
        env = abstractor.make_env("specs/hmmwv.yaml", profile="smoke", num_envs=8, seed=0)
        obs, info = env.reset(seed=0)
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

It returns a `gymnasium.vector.VectorEnv` (`abstractor.env.vector.TaskVectorEnv`) over the spec's task,
inside the spec's selected NRD (``provider="nrd"``, the env PPO learns in) or inside the simulator
(``provider="backend"``, the env transfer evaluates in), found in the run cache exactly as the CLI finds
it: the same spec, profile and overrides give the same stage keys.
"""

from __future__ import annotations

import math
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from abstractor.errors import UsageError
from abstractor.spec import AbstractionSpec, load_spec

if TYPE_CHECKING:
    from abstractor.env.task_env import TaskEnv
    from abstractor.env.vector import TaskVectorEnv


def make_env(
    spec: str | Path | AbstractionSpec,
    *,
    profile: str | None = None,
    overrides: Sequence[str] = (),
    provider: Literal["nrd", "backend"] = "nrd",
    num_envs: int | None = None,
    device: str = "cpu",
    seed: int = 0,
    train: bool = False,
    runs_dir: str | Path = "runs",
    autoreset_mode: str = "same_step",
) -> TaskVectorEnv:
    """The spec's task as a gymnasium vector env, in its selected NRD or in its simulator.

    Args:
        spec: A spec file, or a spec already loaded (then `profile` and `overrides` must be empty).
        profile: A profile of the spec file to merge over it.
        overrides: ``dotted.key=value`` strings, as the CLI's ``-o``.
        provider: "nrd": the frozen, selected NRD (as in learning); "backend": the simulator, from fresh
            rest-start recordings of the spec's excitation seeded by `seed` (as in transfer).
        num_envs: Parallel envs (default: the spec's ``learner.num_envs``).
        device: Where the NRD runs (the simulator always runs on the CPU).
        seed: Seed of the task's and provider's generators before the first reset (and of the
            simulator's references).
        train: Collect and train what is missing, as ``abstractor train`` would; False: refuse when no
            trained NRD is cached.
        runs_dir: Root of the run directories.
        autoreset_mode: "same_step" (finished envs restart inside the step, final observations in
            ``info``) or "next_step" (gymnasium's default; its vector wrappers need it): see
            `abstractor.env.vector`.

    Raises:
        UsageError: the spec lacks a task or learner section, no trained NRD is cached and `train` is
            False, or `provider` is unknown.
    """
    from gymnasium.vector import AutoresetMode

    from abstractor.dynamics.checkpoint import load_model
    from abstractor.dynamics.train import selected_checkpoint, train_dir
    from abstractor.env.vector import TaskVectorEnv
    from abstractor.stages import ensure_nrd, ensure_prepared

    if isinstance(spec, AbstractionSpec):
        if profile is not None or overrides:
            raise UsageError("make_env: pass profile and overrides with a spec file, not with a loaded spec")
        resolved = spec
        command = f"abstractor train <the spec of '{spec.name}'>"
    else:
        resolved = load_spec(spec, profile, list(overrides))
        options = [*(["-p", profile] if profile else []), *(x for o in overrides for x in ("-o", o))]
        command = "abstractor train " + shlex.join([str(spec), *options])
    if resolved.task is None or resolved.learner is None or resolved.model is None:
        raise UsageError(f"spec '{resolved.name}' needs model, task and learner sections to make its env")
    if provider not in ("nrd", "backend"):
        raise UsageError(f"make_env: provider must be 'nrd' or 'backend', not '{provider}'")
    modes = {"same_step": AutoresetMode.SAME_STEP, "next_step": AutoresetMode.NEXT_STEP}
    if autoreset_mode not in modes:
        raise UsageError(
            f"make_env: autoreset_mode must be 'same_step' or 'next_step', not '{autoreset_mode}'"
        )
    nrd = train_dir(resolved, runs_dir)
    if not (nrd / "selection.json").is_file():
        if not train:
            raise UsageError(f"no trained NRD of spec '{resolved.name}' is cached in {runs_dir}; run "
                             f"`{command}` first, or pass train=True")  # fmt: skip
        ensure_nrd(resolved, runs_dir)
    envs = num_envs or resolved.learner.num_envs
    if provider == "nrd":
        from abstractor.env.learn import nrd_env

        prep = ensure_prepared(resolved, runs_dir, nrd)
        model, meta = load_model(selected_checkpoint(nrd), prep.meta)
        env, _ = nrd_env(resolved, prep, model, meta.normalization, envs, device=device)
    else:
        env = _backend_env(resolved, envs, seed, runs_dir)
    vector = TaskVectorEnv(env, modes[autoreset_mode])
    vector.seed_generators(seed)
    return vector


def _backend_env(spec: AbstractionSpec, num_envs: int, seed: int, runs_dir: str | Path) -> TaskEnv:
    """The spec's task inside the simulator, from rest-start recordings of its training regimes."""
    from abstractor.dynamics.checkpoint import context_length, read_meta
    from abstractor.dynamics.train import selected_checkpoint, train_dir
    from abstractor.env.backend_provider import BackendProvider
    from abstractor.env.build import build_backend, build_shield, build_task, derived_plugins
    from abstractor.env.learn import history_length, reference_length
    from abstractor.env.references import record_references, recordings_dir
    from abstractor.env.task_env import TaskEnv

    meta = read_meta(selected_checkpoint(train_dir(spec, runs_dir)))
    backend = build_backend(spec)
    derived = derived_plugins(spec, meta.projection)
    history = history_length(spec, context_length(meta.model_plugin, meta.model_params, meta.projection))
    regimes = [r for r, regime in spec.regimes.items() if not regime.held_out]
    per_regime = math.ceil(num_envs / len(regimes))
    segments = [s for r in regimes for s in record_references(spec, backend, meta.projection, derived, r, per_regime,
                                                             reference_length(spec), history, seed,
                                                             recordings_dir(spec, runs_dir))]  # fmt: skip
    provider = BackendProvider(spec, backend, meta.projection, derived, tuple(spec.regimes), num_envs)
    task = build_task(spec, provider.layout, segments, num_envs)
    return TaskEnv(task, provider, build_shield(spec), auto_reset=False)
