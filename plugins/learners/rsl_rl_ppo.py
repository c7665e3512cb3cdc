"""`rsl_rl.ppo`: PPO from rsl-rl 5.x on a vectorised environment, with TorchScript and ONNX export.

The environment is an rsl-rl `VecEnv`: `get_observations()` returns a TensorDict with the group "policy"
(the actor's input) and optionally "critic" (the critic's input; "policy" otherwise), each of shape
(num_envs, dim); `step(actions)` returns (observations, rewards, dones, extras) with `extras["time_outs"]`.
rsl-rl steps under `torch.inference_mode()`, so state kept across steps lives in preallocated buffers
updated in place; and it stores a step's observations only after the *next* `step` has run, so each
returned observation TensorDict must be fresh, not a view of buffers that the next step overwrites.

A run lives in one `log_dir`: rsl-rl's TensorBoard logs and its checkpoints `model_<it>.pt`, where `<it>`
is the 0-based index of the last iteration done (so a run of N iterations ends with `model_<N-1>.pt`).
Every checkpoint also carries this plugin's params and the observation layout under
`infos["abstractor"]`, so a checkpoint alone rebuilds its policy. Checkpoints are read with
`torch.load(weights_only=True)`, never rsl-rl's own unrestricted `load`. The params and the rsl-rl
runner config they make are in `plugins.learners.rsl_rl_config`.
"""

from __future__ import annotations

import importlib.util
import re
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from abstractor import registry as reg
from abstractor.contracts.learner import Learner, quiet_torch_export
from abstractor.errors import UsageError
from plugins.learners.rsl_rl_config import RslRlPPOParams, train_cfg

if TYPE_CHECKING:
    from plugins.learners._rsl_runner import Progress

META_KEY = "abstractor"
META_FORMAT = 1
TORCHSCRIPT_NAME = "policy.pt"
ONNX_NAME = "policy.onnx"
ONNX_OPSET = 18
_CHECKPOINT = re.compile(r"model_(\d+)\.pt")


def checkpoints(log_dir: Path) -> list[Path]:
    """The checkpoints `model_<it>.pt` in `log_dir`, by increasing iteration."""
    found = [
        (int(m.group(1)), path)
        for path in Path(log_dir).glob("model_*.pt")
        if (m := _CHECKPOINT.fullmatch(path.name))
    ]
    return [path for _, path in sorted(found)]


def checkpoint_iteration(path: Path) -> int:
    """The 0-based index of the last iteration done in checkpoint `path` (from its name)."""
    match = _CHECKPOINT.fullmatch(Path(path).name)
    if match is None:
        raise UsageError(f"{path} is not named like an rsl-rl checkpoint (model_<iteration>.pt)")
    return int(match.group(1))


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by this plugin, allowing tensors and plain Python values only.

    Raises:
        UsageError: the file is missing, is not such a checkpoint, or lacks this plugin's metadata.
    """
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"no checkpoint at {path}")
    try:
        loaded = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise UsageError(f"{path} is not a readable rsl-rl checkpoint ({type(exc).__name__})") from None
    if not isinstance(loaded, dict) or "actor_state_dict" not in loaded:
        raise UsageError(f"{path} is not an rsl-rl checkpoint (no actor_state_dict)")
    meta = (loaded.get("infos") or {}).get(META_KEY)
    if not isinstance(meta, dict) or meta.get("format") != META_FORMAT:
        raise UsageError(f"{path} was not written by the rsl_rl.ppo learner (no '{META_KEY}' metadata)")
    return loaded


def actor_from_checkpoint(checkpoint: dict[str, Any]) -> nn.Module:
    """Rebuild the trained actor (an rsl-rl `MLPModel`, eval mode, CPU) from a loaded checkpoint.

    Args:
        checkpoint: What `load_checkpoint` returned.

    Returns:
        The actor; `actor(TensorDict)` gives the action mean, shape (batch, num_actions).
    """
    from rsl_rl.utils import resolve_class
    from tensordict import TensorDict

    meta = checkpoint["infos"][META_KEY]
    params = RslRlPPOParams.model_validate(meta["params"])
    obs_groups: dict[str, list[str]] = meta["obs_groups"]
    dummy = TensorDict(
        {group: torch.zeros(1, dim) for group, dim in meta["group_dims"].items()}, batch_size=[1]
    )
    actor_class, actor_cfg = resolve_class(train_cfg(params, obs_groups)["actor"])
    actor: nn.Module = actor_class(dummy, obs_groups, "actor", meta["num_actions"], **actor_cfg)
    actor.load_state_dict(checkpoint["actor_state_dict"])
    return actor.eval()


def _actor_input_dim(checkpoint: dict[str, Any]) -> int:
    meta = checkpoint["infos"][META_KEY]
    return sum(meta["group_dims"][group] for group in meta["obs_groups"]["actor"])


def _resumable(path: Path, meta: dict[str, Any], device: str) -> dict[str, Any]:
    """Load checkpoint `path` to resume a run described by `meta`; refuse one of another architecture."""
    loaded = load_checkpoint(path, map_location=device)
    old = loaded["infos"][META_KEY]
    arch = ("actor_hidden", "critic_hidden", "activation", "empirical_normalization")
    changed = [key for key in arch if old["params"].get(key) != meta["params"][key]]
    if old["obs_groups"] != meta["obs_groups"] or old["group_dims"] != meta["group_dims"]:
        changed.append("observations")
    if old["num_actions"] != meta["num_actions"]:
        changed.append("action size")
    if changed:
        raise UsageError(
            f"cannot resume from {path}: it was trained with different {', '.join(changed)}; "
            "use a new log_dir or the same params"
        )
    return loaded


def _missing_onnx_packages() -> list[str]:
    """The packages that torch's ONNX exporter needs and that are not installed."""
    return [name for name in ("onnx", "onnxscript") if importlib.util.find_spec(name) is None]


@reg.learners.register("rsl_rl.ppo", params=RslRlPPOParams)
class RslRlPPO(Learner):
    """PPO (rsl-rl 5.x): Gaussian MLP actor-critic, empirical normalisation, resumable, TorchScript/ONNX export.

    Args:
        params: The validated params.
        progress: Optional callback, called after each iteration with (iterations done, target
            iterations, mean return of the last 100 finished episodes; NaN before the first one ends).
    """

    params: RslRlPPOParams

    def __init__(self, params: RslRlPPOParams, progress: Progress | None = None) -> None:
        super().__init__(params)
        self.progress = progress

    def set_progress(self, progress: Progress | None) -> None:
        """Set (or clear, with None) the per-iteration progress callback."""
        self.progress = progress

    def learn(self, env: Any, log_dir: Path, init: Path | None = None) -> Path:
        """Train on `env` until `params.iterations` iterations are done in `log_dir`.

        A `log_dir` that already holds checkpoints resumes from the latest: actor, critic, their
        normalisers, the optimizer and the adapted learning rate are restored and only the missing
        iterations run. A run already at or past the target returns its latest checkpoint untouched.

        Args:
            env: An rsl-rl `VecEnv` (see the module docstring).
            log_dir: The run's folder (TensorBoard logs, `model_<it>.pt` checkpoints); created if missing.
            init: A checkpoint of this plugin to warm start from when `log_dir` holds none: the same
                state as a resume restores, then `params.iterations` iterations counted from 0.

        Returns:
            The final checkpoint, `log_dir / f"model_{iterations - 1}.pt"`.

        Raises:
            UsageError: the observations lack the "policy" group or are not (num_envs, dim), or the
                checkpoint in `log_dir` does not match these params and this environment.
        """
        from plugins.learners._rsl_runner import Runner

        p = self.params
        log_dir = Path(log_dir)
        log_dir.mkdir(parents=True, exist_ok=True)
        existing = checkpoints(log_dir)
        done = checkpoint_iteration(existing[-1]) + 1 if existing else 0
        if existing and done >= p.iterations:
            return existing[-1]

        obs = env.get_observations()
        if "policy" not in obs:
            raise UsageError(
                f"the environment's observations have no 'policy' group (groups: {list(obs.keys())})"
            )
        obs_groups = {"actor": ["policy"], "critic": ["critic" if "critic" in obs else "policy"]}
        group_dims: dict[str, int] = {}
        for group in dict.fromkeys(obs_groups["actor"] + obs_groups["critic"]):
            if obs[group].ndim != 2:
                raise UsageError(
                    f"observation group '{group}' must be (num_envs, dim), got {tuple(obs[group].shape)}"
                )
            group_dims[group] = int(obs[group].shape[-1])
        meta = {
            "format": META_FORMAT,
            "params": p.model_dump(mode="json"),
            "obs_groups": obs_groups,
            "group_dims": group_dims,
            "num_actions": int(env.num_actions),
        }

        device = str(env.device)
        start = existing[-1] if existing else init
        resume = _resumable(Path(start), meta, device) if start is not None else None
        torch.manual_seed(p.seed + done)  # a resumed run draws fresh action noise
        runner = Runner(env, train_cfg(p, obs_groups), str(log_dir), device, meta, META_KEY, self.progress)
        if resume is not None:
            # Actor, critic (their normalisers inside), optimizer and adapted learning rate.
            runner.alg.load(resume, None, True)
            runner.current_learning_iteration = done
        runner.learn(num_learning_iterations=p.iterations - done)
        final = log_dir / f"model_{p.iterations - 1}.pt"
        assert final.is_file(), f"rsl-rl did not write {final}"
        return final

    def exploration_std(self, checkpoint: Path) -> torch.Tensor | None:
        """The Gaussian action noise of the actor at `checkpoint` (its `std_param`, or exp of `log_std_param`)."""
        state = load_checkpoint(checkpoint)["actor_state_dict"]
        for key, value in state.items():
            if key.endswith("std_param"):
                return value.exp() if key.endswith("log_std_param") else value.abs()
        return None

    def export(self, checkpoint: Path, out_dir: Path) -> list[Path]:
        """Write the deterministic policy of `checkpoint`: TorchScript `policy.pt` and ONNX `policy.onnx`.

        Both map the actor's observations (its groups concatenated, shape (batch, obs_dim)) through the
        empirical normaliser and the MLP to the action mean, shape (batch, num_actions); the batch size
        is free. The architecture is read from the checkpoint, not from `self.params`. Without the
        packages `onnx` and `onnxscript` the ONNX file is skipped with a warning.

        Args:
            checkpoint: A `model_<it>.pt` written by `learn`.
            out_dir: Folder to write into (created if missing).

        Returns:
            The written files: `policy.pt`, then `policy.onnx` unless skipped.
        """
        loaded = load_checkpoint(checkpoint)
        actor: Any = actor_from_checkpoint(loaded)
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)

        script_path = out_dir / TORCHSCRIPT_NAME
        with quiet_torch_export():
            torch.jit.script(actor.as_jit().eval()).save(str(script_path))
        written = [script_path]

        missing = _missing_onnx_packages()
        if missing:
            warnings.warn(
                f"ONNX export skipped: it needs the Python package(s) {', '.join(missing)} "
                f"(`pip install {' '.join(missing)}`); the TorchScript policy {script_path} was written",
                RuntimeWarning,
                stacklevel=2,
            )
            return written
        onnx_path = out_dir / ONNX_NAME
        onnx_model = actor.as_onnx(verbose=False).eval()
        with quiet_torch_export():
            torch.onnx.export(
                onnx_model,
                (torch.zeros(2, _actor_input_dim(loaded)),),
                str(onnx_path),
                input_names=["obs"],
                output_names=["actions"],
                dynamic_shapes=({0: torch.export.Dim("batch")},),
                opset_version=ONNX_OPSET,
                external_data=False,
                verbose=False,  # no "[torch.onnx] ..." progress lines in the user's console
            )
        written.append(onnx_path)
        return written


def load_policy(path: Path, device: str | torch.device = "cpu") -> nn.Module:
    """The deterministic policy obs → action mean, for evaluation, in eval mode on `device`.

    Args:
        path: An export folder (its `policy.pt`), a TorchScript file, a run's log_dir (its latest
            checkpoint) or a checkpoint `model_<it>.pt`.
        device: Where the policy runs.

    Returns:
        A module mapping observations (batch, obs_dim) — the actor's groups concatenated, raw (the
        normaliser is inside) — to actions (batch, num_actions). Call it under `torch.inference_mode()`.

    Raises:
        UsageError: nothing loadable at `path`.
    """
    path = Path(path)
    if path.is_dir():
        if (path / TORCHSCRIPT_NAME).is_file():
            path = path / TORCHSCRIPT_NAME
        else:
            found = checkpoints(path)
            if not found:
                raise UsageError(f"{path} holds neither {TORCHSCRIPT_NAME} nor a checkpoint model_<it>.pt")
            path = found[-1]
    if not path.is_file():
        raise UsageError(f"no policy at {path}")
    if _CHECKPOINT.fullmatch(path.name) is None:
        try:
            with quiet_torch_export():
                return torch.jit.load(str(path), map_location=device).eval()
        except RuntimeError:
            pass  # not TorchScript: try it as a checkpoint
    actor: Any = actor_from_checkpoint(load_checkpoint(path))
    policy: nn.Module = actor.as_jit()
    return policy.to(device).eval()
