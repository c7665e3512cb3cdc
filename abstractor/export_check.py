"""`abstractor export --check`: an export folder run in onnxruntime against its golden vectors and the torch models.

`check` runs the graphs in onnxruntime against the golden vectors and, while the stages it came from
exist, against the torch models (a 200-step streamed rollout included), re-applies the manifest's action
processing to the golden raw actions, and re-derives the manifest from its spec to name any field that
differs.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor.errors import UsageError
from abstractor.export import FORMAT, MANIFEST, STEP_TOL, STREAM_TOL, build, sources
from abstractor.export_graphs import NRDStep, streamed_reference
from abstractor.runs import spec_hash


def apply_processing(processing: dict[str, Any], raw: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """The commands a manifest's `action_processing` makes of raw actions, given the previous commands.

    Args:
        raw: Policy outputs. Shape: (n, n_actions).
        previous: The commands of the step before. Shape: (n, n_action).
    """

    def row(key: str, default: float) -> np.ndarray:
        return np.array([default if v is None else v for v in processing[key]], dtype=np.float64)

    if processing.get("squash") != "tanh":
        raise UsageError(f"action_processing.squash '{processing.get('squash')}' is not one this check knows")
    columns = list(processing["columns"])
    low, high = row("low", -np.inf), row("high", np.inf)
    squashed = np.tanh(raw.astype(np.float64))
    before = previous[:, columns].astype(np.float64)
    if processing["mode"] == "absolute":
        a = np.clip(row("mean", 0.0) + row("scale", 1.0) * squashed, low, high)
        rate = row("rate_limit", np.inf)
        a = np.clip(np.clip(a, before - rate, before + rate), low, high)
    elif processing["mode"] == "incremental":
        a = np.clip(before + row("scale", 1.0) * squashed, low, high)
    else:
        raise UsageError(f"action_processing.mode '{processing['mode']}' is not one this check knows")
    command = previous.astype(np.float64).copy()
    command[:, columns] = a
    return command


@dataclass
class Row:
    """One comparison of `check`."""

    name: str
    error: float | None
    tolerance: float | None
    passed: bool
    note: str = ""


def _worst(a: np.ndarray, b: np.ndarray, scale: np.ndarray | None = None) -> float:
    diff = np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))
    if scale is not None:
        diff = diff / scale
    return float(diff.max()) if diff.size else 0.0


def check(folder: Path, runs_dir: str | Path | None = None, say: Callable[[str], None] = print) -> list[Row]:
    """Check an export; the comparisons made, failed ones included.

    Raises:
        UsageError: the folder is no export (no readable manifest, a file missing).
    """
    import onnxruntime as ort

    folder = Path(folder)
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise UsageError(f"{folder} holds no readable {MANIFEST} ({exc})") from None
    if manifest.get("format") != FORMAT:
        raise UsageError(
            f"{folder / MANIFEST} is not an {FORMAT} manifest (format {manifest.get('format')!r})"
        )
    try:
        golden = dict(np.load(folder / manifest["golden"]["file"]))
    except (OSError, KeyError, ValueError) as exc:
        raise UsageError(f"{folder} holds no readable golden vectors ({exc})") from None
    rows: list[Row] = []
    std = np.asarray(manifest["normalization"]["state_std"], np.float64)
    options = ort.SessionOptions()
    options.log_severity_level = 3

    def session(name: str) -> Any:
        path = folder / manifest[name]["file"]
        if not path.is_file():
            raise UsageError(f"{path} is missing: the export is incomplete")
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    policy = session("policy")
    (obs_name,) = (i.name for i in policy.get_inputs())
    actions = policy.run(None, {obs_name: golden["policy.obs"]})[0]
    rows.append(Row("policy (onnxruntime) vs golden actions", _worst(actions, golden["policy.actions"]), STEP_TOL,
                    True))  # fmt: skip
    processing = manifest["policy"]["action_processing"]
    if processing is None:
        rows.append(
            Row("action_processing vs the task's commands", None, None, True, "the task does not describe it")
        )
    else:
        try:
            made = apply_processing(processing, golden["processing.raw"], golden["processing.previous"])
            worst = _worst(made, golden["processing.command"])
            bad = np.abs(made - golden["processing.command"]).max(axis=0) > STEP_TOL
            names = [manifest["action"][j]["name"] for j in np.flatnonzero(bad)]
            note = (
                f"differs on {', '.join(names)}: check action_processing.mean/scale/low/high/rate_limit"
                if names
                else ""
            )
            rows.append(Row("action_processing vs the task's commands", worst, STEP_TOL, True, note))
        except (KeyError, TypeError, ValueError, UsageError) as exc:
            rows.append(
                Row("action_processing vs the task's commands", None, None, False, f"unreadable: {exc}")
            )
    step = session("nrd_step")
    feeds = {k: golden[f"step.{k}"] for k in "zac"}
    z_next = step.run(None, feeds)[0]
    rows.append(Row("nrd_step (onnxruntime) vs golden, in state stds", _worst(z_next, golden["step.z_next"], std),
                    STEP_TOL, True))  # fmt: skip
    stream_out = None
    if manifest.get("nrd_stream") is not None:
        stream = session("nrd_stream")
        stream_out = run_stream(stream, manifest, golden["stream.z"], golden["stream.a"], golden["stream.c"])
        rows.append(Row(f"nrd_stream (onnxruntime) vs golden over {golden['stream.z'].shape[1]} steps, in state stds",
                        _worst(stream_out, golden["stream.z_next"], std), STREAM_TOL, True))  # fmt: skip
    rows += _against_torch(manifest, golden, actions, z_next, stream_out, std)
    rows += _against_spec(manifest, folder, runs_dir)
    for row in rows:
        if row.error is not None and row.tolerance is not None:
            row.passed = row.passed and bool(row.error <= row.tolerance)
        if row.note.startswith("differs"):
            row.passed = False
    return rows


def run_stream(
    session: Any, manifest: dict[str, Any], z: np.ndarray, a: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Stream samples (B, S, ·) through an `nrd_stream` session from empty caches: the next states (B, S, n)."""
    batch, steps = z.shape[:2]
    shape = [batch if d == "batch" else d for d in manifest["nrd_stream"]["inputs"]["keys"]["shape"]]
    keys = np.zeros(shape, np.float32)
    values = np.zeros(shape, np.float32)
    pos = np.zeros(1, np.int64)
    start = np.zeros(batch, np.int64)
    out = []
    for t in range(steps):
        z_next, keys, values, pos = session.run(None, {"z": z[:, t], "a": a[:, t], "c": c, "keys": keys,
                                                       "values": values, "pos": pos, "start": start})  # fmt: skip
        out.append(z_next)
    return np.stack(out, axis=1)


def _against_torch(manifest: dict[str, Any], golden: dict[str, np.ndarray], actions: np.ndarray, z_next: np.ndarray,
                   stream_out: np.ndarray | None, std: np.ndarray) -> list[Row]:  # fmt: skip
    """onnxruntime against the torch policy and NRD of the stages the export came from, while they exist."""
    from abstractor.dynamics.checkpoint import load_model
    from abstractor.env.transfer import load_policy

    sources = manifest.get("sources", {})
    checkpoint, policy_dir = Path(sources.get("nrd_checkpoint", "")), Path(sources.get("policy_dir", ""))
    if not checkpoint.is_file() or not (policy_dir / "policy.pt").is_file():
        return [
            Row(
                "against the torch models", None, None, True, f"skipped: {checkpoint} or {policy_dir} is gone"
            )
        ]
    rows = []
    policy = load_policy(policy_dir)
    with torch.inference_mode():
        torch_actions = policy(torch.from_numpy(golden["policy.obs"])).numpy()
    rows.append(Row("policy: onnxruntime vs torch", _worst(actions, torch_actions), STEP_TOL, True))
    model, meta = load_model(checkpoint)
    model = model.eval()
    step = NRDStep(model, meta.normalization, meta.projection, float(manifest["dt"])).eval()
    with torch.no_grad():
        torch_next = step(*(torch.from_numpy(golden[f"step.{k}"]) for k in "zac")).numpy()
    rows.append(
        Row("nrd_step: onnxruntime vs torch, in state stds", _worst(z_next, torch_next, std), STEP_TOL, True)
    )
    if stream_out is not None:
        z, a, c = (torch.from_numpy(golden[f"stream.{k}"]) for k in "zac")
        reference = streamed_reference(model, step, z, a, c).numpy()
        rows.append(Row(f"nrd_stream: onnxruntime vs the env's torch streamer over {z.shape[1]} steps, in state stds",
                        _worst(stream_out, reference, std), STREAM_TOL, True))  # fmt: skip
    return rows


IGNORED = ("versions", "sources", "golden")
"""Manifest keys that may differ from a re-derivation: where and with what it ran, not what it is."""


def _against_spec(manifest: dict[str, Any], folder: Path, runs_dir: str | Path | None) -> list[Row]:
    """Every manifest field against the manifest its spec and stages give now."""
    from abstractor.spec import load_spec

    info = manifest.get("spec", {})
    file = info.get("file")
    if not file or not Path(file).is_file():
        return [
            Row("manifest fields vs the spec", None, None, True, f"skipped: the spec file {file} is not here")
        ]
    spec = load_spec(Path(file), info.get("profile"), list(info.get("overrides") or []))
    if spec_hash(spec) != info.get("hash"):
        return [
            Row("manifest fields vs the spec", None, None, True, f"skipped: {file} changed since the export")
        ]
    root = (
        Path(runs_dir) if runs_dir is not None else Path(manifest.get("sources", {}).get("runs_dir", "runs"))
    )
    try:
        src = sources(spec, root, file, info.get("profile"), list(info.get("overrides") or []))
        fresh = build(src).manifest
    except UsageError as exc:
        return [Row("manifest fields vs the spec", None, None, True, f"skipped: {exc}")]
    stored = {k: v for k, v in manifest.items() if k not in IGNORED}
    fresh = {k: v for k, v in fresh.items() if k not in IGNORED}
    differences = list(_differences(stored, fresh, ""))
    if not differences:
        return [Row("manifest fields vs the spec", 0.0, None, True, "all fields agree")]
    return [Row(f"manifest field {path}", None, None, False, f"differs: {a!r} in the export, {b!r} from the spec")
            for path, a, b in differences]  # fmt: skip


def _differences(a: Any, b: Any, path: str) -> Any:
    """(dotted path, a's value, b's value) of every leaf where two JSON trees differ; floats to 1e-6 relative."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in dict.fromkeys([*a, *b]):
            yield from _differences(a.get(key), b.get(key), f"{path}.{key}" if path else key)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        if all(isinstance(x, (int, float)) or x is None for x in [*a, *b]):
            if any(_number_differs(x, y) for x, y in zip(a, b, strict=True)):
                yield path, a, b
        else:
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                yield from _differences(x, y, f"{path}[{i}]")
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        if _number_differs(a, b):
            yield path, a, b
    elif a != b:
        yield path, a, b


def _number_differs(x: float | None, y: float | None) -> bool:
    if x is None or y is None:
        return x is not y
    return abs(x - y) > 1e-6 * max(1.0, abs(x), abs(y))
