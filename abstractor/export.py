"""`abstractor export`: the policy and the NRD as ONNX, with the contract they run under, and its check.

`export` writes, into one folder:

- ``policy.onnx`` (and TorchScript ``policy.pt``): the deterministic policy, observation → raw action.
- ``nrd_step.onnx``: the NRD teacher-forced over a window, physical states, commands and context codes
  of ``T`` samples → the next state after each of them (the residual de-normalized and added, the
  integrated channels integrated, the state clamped to its bounds: what the NRD env steps to).
- ``nrd_stream.onnx`` (a model that streams): one sample per step with the KV cache, the step counter
  and each sequence's start as explicit inputs and outputs (`abstractor.contracts.model.StreamStep`).
- ``manifest.json``: the spec (name, hash, file, profile, overrides); every input and output in order,
  with channel names and units; the normalization; the action processing (squash, scale, clamp, rate
  limit, repeat); dt; the context codes; versions and seeds; the stages it came from.
- ``golden.npz``: inputs and the torch outputs for each graph, and raw actions with the commands the
  task's `process_action` made of them.

The torch modules traced into the NRD graphs and the recording of the golden vectors are in
`abstractor.export_graphs`; `abstractor.export_check.check` runs them in onnxruntime against the golden
vectors and the torch models (`abstractor export --check DIR`).
"""

from __future__ import annotations

import importlib.metadata
import json
import shlex
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from abstractor.contracts.model import DynamicsModel
from abstractor.contracts.task import finite_or_none
from abstractor.errors import UsageError
from abstractor.export_graphs import NRDStep, NRDStream, batch_axis, record_golden
from abstractor.runs import spec_hash
from abstractor.spec import AbstractionSpec

FORMAT = "abstractor-export/1"
MANIFEST = "manifest.json"
GOLDEN = "golden.npz"
STEP_ONNX = "nrd_step.onnx"
STREAM_ONNX = "nrd_stream.onnx"
POLICY_ONNX = "policy.onnx"
STEP_TOL = 1e-5
"""Largest per-step difference allowed (actions; states in units of their std)."""
STREAM_TOL = 1e-4
"""Largest difference allowed over a streamed rollout (states in units of their std)."""
GOLDEN_ENVS = 8
OPSET = 18


@dataclass
class Sources:
    """What an export is made of: the spec and the stages of the run cache it reads."""

    spec: AbstractionSpec
    file: str | None
    profile: str | None
    overrides: list[str]
    runs_dir: Path
    nrd_checkpoint: Path
    policy_dir: Path
    policy_checkpoint: Path


def sources(
    spec: AbstractionSpec,
    runs_dir: str | Path,
    file: str | None,
    profile: str | None,
    overrides: Sequence[str],
) -> Sources:
    """The selected NRD and the learned policy of `spec` in the run cache.

    Raises:
        UsageError: no trained NRD or no learned policy is cached.
    """
    from abstractor.dynamics.train import selected_checkpoint, train_dir
    from abstractor.env.learn import learn_dir

    if spec.task is None or spec.learner is None or spec.model is None:
        raise UsageError(
            f"spec '{spec.name}' needs model, task and learner sections to export a policy and NRD"
        )
    command = "abstractor learn " + shlex.join(
        [file or "<spec>", *(["-p", profile] if profile else []), *(x for o in overrides for x in ("-o", o))]
    )
    nrd = train_dir(spec, runs_dir)
    if not (nrd / "selection.json").is_file():
        raise UsageError(
            f"no trained NRD of spec '{spec.name}' is cached in {runs_dir}; run `{command}` first"
        )
    policy = learn_dir(spec, runs_dir)
    if not (policy / "done.json").is_file():
        raise UsageError(
            f"no learned policy of spec '{spec.name}' is cached in {runs_dir}; run `{command}` first"
        )
    done = json.loads((policy / "done.json").read_text())
    return Sources(spec, file, profile, list(overrides), Path(runs_dir), selected_checkpoint(nrd), policy,
                   Path(done["checkpoint"]))  # fmt: skip


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in ("abstractor", "torch", "mujoco", "rsl-rl-lib", "onnx", "onnxruntime", "numpy"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _channels(names: Sequence[str], signals: Sequence[str], catalog: Any) -> list[dict[str, Any]]:
    return [
        {"name": n, "signal": s, "unit": catalog[s].unit if s in catalog else "?"}
        for n, s in zip(names, signals, strict=True)
    ]


@dataclass
class Built:
    """The torch side of an export: the env, the modules and the manifest they imply."""

    manifest: dict[str, Any]
    env: Any
    policy: nn.Module
    step: NRDStep
    stream: NRDStream | None
    model: DynamicsModel
    prep: Any


def build(src: Sources) -> Built:
    """Load the stages of `src` and describe them (the manifest without golden vectors or file names)."""
    from abstractor.dynamics.checkpoint import load_model
    from abstractor.dynamics.train import train_dir
    from abstractor.env.learn import nrd_env
    from abstractor.env.transfer import load_policy
    from abstractor.stages import ensure_prepared

    spec = src.spec
    assert spec.task is not None and spec.learner is not None and spec.model is not None
    prep = ensure_prepared(spec, src.runs_dir, train_dir(spec, src.runs_dir))
    model, meta = load_model(src.nrd_checkpoint, prep.meta)
    model = model.eval()
    env, _ = nrd_env(spec, prep, model, meta.normalization, GOLDEN_ENVS)
    task = env.task
    policy = load_policy(src.policy_dir)
    projection, normalization = meta.projection, meta.normalization
    step = NRDStep(model, normalization, projection, spec.sample_dt).eval()
    stream_step = model.stream_step()
    stream = NRDStream(stream_step, normalization, projection, spec.sample_dt).eval() if stream_step else None
    catalog = prep.dataset.catalog
    state = _channels(projection.state_names, projection.state_signals, catalog)
    action = _channels(projection.action_names, projection.action_signals, catalog)
    for row, low, high in zip(action, projection.action_low, projection.action_high, strict=True):
        row.update(low=float(low), high=float(high))
    n_s, n_a, n_c, window = (
        projection.n_state,
        projection.n_action,
        projection.n_context,
        model.context_length,
    )
    processing = task.action_processing()
    parts = task.observation_layout()
    layout = [{"name": n, "width": w, "description": d} for n, w, d in parts]
    if sum(w for _, w, _ in parts) != task.n_obs:
        raise UsageError(f"task '{spec.task.plugin}' describes {sum(w for _, w, _ in parts)} observation "
                         f"values but observes {task.n_obs}")  # fmt: skip
    manifest: dict[str, Any] = {
        "format": FORMAT,
        "spec": {
            "name": spec.name,
            "hash": spec_hash(spec),
            "file": src.file,
            "profile": src.profile,
            "overrides": src.overrides,
        },
        "dt": spec.sample_dt,
        "policy_dt": spec.sample_dt * task.action_repeat,
        "state": state,
        "action": action,
        "context": {"width": n_c, "codes": {r: list(code) for r, code in projection.context_codes.items()}},
        "normalization": {k: v.tolist() for k, v in normalization.arrays().items()},
        "integrals": [
            {"channel": state[i]["name"], "rate": state[j]["name"]} for i, j in projection.integrals
        ],
        "state_bounds": {"low": finite_or_none(step.low), "high": finite_or_none(step.high)},
        "policy": {
            "file": POLICY_ONNX,
            "learner": spec.learner.plugin,
            "inputs": {"obs": {"shape": ["batch", task.n_obs], "dtype": "float32", "layout": layout}},
            "outputs": {
                "actions": {
                    "shape": ["batch", task.n_actions],
                    "dtype": "float32",
                    "meaning": "raw actions: apply action_processing to get the commands",
                }
            },
            "action_processing": (
                None
                if processing is None
                else {
                    **processing,
                    "repeat": task.action_repeat,
                    "shield": spec.shield.plugin if spec.shield else None,
                }
            ),
        },
        "nrd_step": {
            "file": STEP_ONNX,
            "model": spec.model.plugin,
            "inputs": {
                "z": {"shape": ["batch", window, n_s], "channels": "state"},
                "a": {"shape": ["batch", window, n_a], "channels": "action"},
                "c": {"shape": ["batch", window, n_c], "channels": "context code"},
            },
            "outputs": {
                "z_next": {
                    "shape": ["batch", window, n_s],
                    "channels": "state",
                    "meaning": "the next state after each sample, teacher-forced",
                }
            },
        },
        "nrd_stream": None,
        "versions": _versions(),
        "seeds": {
            "collection": spec.collection.seed if spec.collection else None,
            "training": spec.training.seed,
            "learner": spec.learner.params.get("seed"),
            "transfer": spec.transfer.seed,
        },
        "sources": {
            "runs_dir": str(src.runs_dir),
            "nrd_checkpoint": str(src.nrd_checkpoint),
            "policy_dir": str(src.policy_dir),
            "policy_checkpoint": str(src.policy_checkpoint),
        },
    }
    if stream is not None:
        shape: list[int | str] = list(stream.step.cache_shape(1))
        shape[batch_axis(stream.step)] = "batch"
        manifest["nrd_stream"] = {
            "file": STREAM_ONNX,
            "inputs": {"z": {"shape": ["batch", n_s]}, "a": {"shape": ["batch", n_a]}, "c": {"shape": ["batch", n_c]},
                       "keys": {"shape": shape, "dtype": "float32"}, "values": {"shape": shape, "dtype": "float32"},
                       "pos": {"shape": [1], "dtype": "int64"}, "start": {"shape": ["batch"], "dtype": "int64"}},
            "outputs": {"z_next": {"shape": ["batch", n_s]}, "keys_out": {"shape": shape},
                        "values_out": {"shape": shape}, "pos_out": {"shape": [1], "dtype": "int64"}},
            "usage": "start with zero caches, pos = [0] and start = zeros; each step feed z_t, a_t, c and the "
                     "last caches and pos; restart sequence b at the current pos by setting start[b] = pos; warm "
                     "a sequence up by streaming its history samples (outputs ignored)",
        }  # fmt: skip
    return Built(manifest, env, policy, step, stream, model, prep)


def _onnx_export(module: nn.Module, args: tuple[Any, ...], path: Path, inputs: list[str], outputs: list[str],
                 dynamic: tuple[Any, ...]) -> None:  # fmt: skip
    from abstractor.contracts.learner import quiet_torch_export

    with quiet_torch_export():
        torch.onnx.export(module, args, str(path), input_names=inputs, output_names=outputs, dynamic_shapes=dynamic,
                          opset_version=OPSET, external_data=False, verbose=False)  # fmt: skip


def export(src: Sources, out: Path | None = None, say: Callable[[str], None] = print) -> Path:
    """Write the export of `src` into `out` (default ``<policy dir>/export``), replacing it only when complete.

    Returns:
        The export folder.
    """
    from abstractor import registry as reg
    from abstractor.registry import validate_params

    spec = src.spec
    assert spec.learner is not None
    out = Path(out) if out is not None else src.policy_dir / "export"
    partial = out.with_name(out.name + ".partial")
    if partial.exists():
        _remove(partial)
    partial.mkdir(parents=True)
    say(f"export: loading the NRD ({src.nrd_checkpoint.name}) and the policy of '{spec.name}' ...")
    built = build(src)
    info = reg.learners.get(spec.learner.plugin)
    learner = info.obj(validate_params(info.params, spec.learner.params))
    written = learner.export(src.policy_checkpoint, partial)
    if not (partial / POLICY_ONNX).is_file():
        raise UsageError(f"learner '{spec.learner.plugin}' wrote no {POLICY_ONNX} (it wrote "
                         f"{', '.join(p.name for p in written) or 'nothing'})")  # fmt: skip
    say("export: the policy written; recording golden vectors ...")
    golden = record_golden(built)
    batch = torch.export.Dim("batch")
    z, a, c = (torch.from_numpy(golden[f"step.{k}"][:2]) for k in "zac")
    if len(z) < 2:  # the exporter needs a batch of at least 2 to keep it dynamic
        z, a, c = (torch.cat([t, t]) for t in (z, a, c))
    _onnx_export(built.step, (z, a, c), partial / STEP_ONNX, ["z", "a", "c"], ["z_next"],
                 ({0: batch}, {0: batch}, {0: batch}))  # fmt: skip
    if built.stream is not None:
        shape = built.stream.step.cache_shape(2)
        axis = batch_axis(built.stream.step)
        zeros = torch.zeros(shape)
        args = (z[:, 0], a[:, 0], c[:, 0], zeros, zeros.clone(), torch.zeros(1, dtype=torch.long),
                torch.zeros(2, dtype=torch.long))  # fmt: skip
        _onnx_export(built.stream, args, partial / STREAM_ONNX, ["z", "a", "c", "keys", "values", "pos", "start"],
                     ["z_next", "keys_out", "values_out", "pos_out"],
                     ({0: batch}, {0: batch}, {0: batch}, {axis: batch}, {axis: batch}, None, {0: batch}))  # fmt: skip
    np.savez(partial / GOLDEN, **golden)  # type: ignore[arg-type]
    manifest = built.manifest
    manifest["golden"] = {"file": GOLDEN, "arrays": {k: list(v.shape) for k, v in golden.items()}}
    (partial / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    if out.exists():
        _remove(out)
    partial.rename(out)
    say(f"export: written to {out}")
    return out


def _remove(path: Path) -> None:
    import shutil

    shutil.rmtree(path) if path.is_dir() else path.unlink()
