"""Reference segments: recorded histories that tasks track and warm-start from.

Training references are windows cut from held-out dataset episodes (the NRD never trained on them).
Evaluation references are fresh rest-start recordings made with the backend itself, seeded by the
spec's transfer seed, so the simulator can rebuild each one exactly: reset with the same scene seed,
replay the first `history − 1` commands, and the state equals the recording.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor import registry as reg
from abstractor.contracts.backend import Backend
from abstractor.contracts.env import Segment, check_segments  # noqa: F401 - re-exported for tasks
from abstractor.data.reader import Dataset
from abstractor.dynamics.projection import Projection
from abstractor.env.derived_chain import DerivedPlugins, integrate_all
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.runs import KEY_LENGTH, canonical_json, run_dir
from abstractor.spec import AbstractionSpec


def recordings_dir(spec: AbstractionSpec, runs_dir: str | Path) -> Path:
    """``<runs_dir>/<spec.name>/recordings``: the rest-start recordings cache (`record_references`)."""
    return run_dir(spec, runs_dir) / "recordings"


def _simulate(backend: Backend, params: Any, scene: int, sample_dt: float, cmds: np.ndarray) -> np.ndarray:
    """Every sample of one rest-start recording (T, n_signals); no rows when the simulation went
    unstable or ended before the last command."""
    sim = backend.make(params, scene, sample_dt)
    try:
        sim.reset()
        rows = [sim.read()]
        for command in cmds[:-1]:
            step = sim.step(command)
            if step.unstable or step.terminated:
                return np.zeros((0, len(rows[0])))
            rows.append(sim.read())
    finally:
        sim.close()
    return np.stack(rows)


def _backend_identity(spec: AbstractionSpec, backend: Backend, params: Any) -> str:
    """What a recording of one regime depends on besides its scene and commands."""
    return canonical_json({
        "plugin": spec.backend.plugin, "params": spec.backend.params, "version": str(backend.version),
        "fingerprint": backend.fingerprint(params), "sample_dt": spec.sample_dt,
    })  # fmt: skip


def recording_key(identity: str, scene: int, commands: np.ndarray) -> str:
    """The cache name of one recording: a hash of the backend's identity (plugin, params, version and
    the regime's `Backend.fingerprint`), the scene seed and the exact commands."""
    digest = hashlib.sha256(identity.encode())
    digest.update(str(int(scene)).encode())
    digest.update(np.ascontiguousarray(commands, dtype=np.float64).tobytes())
    digest.update(str(commands.shape).encode())
    return digest.hexdigest()[:KEY_LENGTH]


def _cached(path: Path | None) -> np.ndarray | None:
    """A cached recording, or None when there is none (a file that does not read back counts as none)."""
    if path is None or not path.is_file():
        return None
    try:
        with np.load(path) as data:
            return np.asarray(data["signals"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


def _store(path: Path, signals: np.ndarray) -> None:
    """Write one recording atomically (a killed write leaves no file under the final name)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.tmp-{os.getpid()}.npz")
    np.savez(tmp, signals=signals)
    os.replace(tmp, path)


def segments_from_dataset(
    dataset: Dataset,
    projection: Projection,
    derived: DerivedPlugins,
    regimes: Sequence[str],
    per_regime: int,
    length: int,
    history: int,
    seed: int,
    split: str = "val",
) -> list[Segment]:
    """`per_regime` random windows of `history + length` samples from episodes of `split`."""
    rng = np.random.default_rng(seed)
    segments = []
    for regime in regimes:
        records = [r for r in dataset.select(split=split, regime=regime) if r.length >= history + length]
        if not records:
            raise UsageError(
                f"no {split} episode of regime '{regime}' is long enough for a reference of "
                f"{history} + {length} samples; shorten the task's reference or collect longer episodes"
            )
        for _ in range(per_regime):
            record = records[int(rng.integers(len(records)))]
            start = int(rng.integers(0, record.length - history - length + 1))
            z, a = projection.project(dataset, record.id)
            zs = torch.from_numpy(z[start : start + history + length]).double()
            acts = torch.from_numpy(a[start : start + history + length]).double()
            segments.append(Segment(regime, record.seed, history, zs, acts, integrate_all(derived, zs, acts), None,
                                    f"episode {record.id} [{start}:{start + history + length}]"))  # fmt: skip
    return segments


def record_references(
    spec: AbstractionSpec,
    backend: Backend,
    projection: Projection,
    derived: DerivedPlugins,
    regime: str,
    count: int,
    length: int,
    history: int,
    seed: int,
    cache: Path | None = None,
) -> list[Segment]:
    """`count` rest-start recordings of `regime`, driven by the spec's excitation.

    Derived outputs that the spec maps to backend signals (`truth`) are read from the simulator,
    relative to the start; the others are integrated from the recorded states.

    Args:
        cache: A folder of simulator recordings (`recording_key`): a recording found there is read
            instead of simulated again, a new one is written there. The recordings are the backend's
            whole catalog, so one cache serves every projection of the same backend and regime.
    """
    if spec.collection is None:
        raise UsageError(f"spec '{spec.name}' has no collection section to draw reference maneuvers from")
    catalog = backend.catalog()
    commands = catalog.of_kind("command")
    section = spec.collection.excitation
    info = reg.excitations.get(section.plugin)
    excitation = info.obj(validate_params(info.params, {**section.params, **spec.regimes[regime].excitation}))
    params = validate_params(backend.regime_params, spec.regimes[regime].backend)
    state_columns = catalog.indices(projection.state_signals)
    action_columns = [commands.names.index(s) for s in projection.action_signals]
    regime_index = list(spec.regimes).index(regime)
    identity = _backend_identity(spec, backend, params) if cache is not None else None
    segments: list[Segment] = []
    attempt = 0
    while len(segments) < count:
        scene = int(np.random.SeedSequence([seed, regime_index, attempt]).generate_state(1)[0])
        attempt += 1
        if attempt > 3 * count + 10:
            raise UsageError(f"could not record {count} stable references in regime '{regime}'")
        maneuver = excitation.episode(np.random.default_rng(scene), commands, spec.sample_dt).commands
        if len(maneuver) < history + length:
            raise UsageError(
                f"the excitation's maneuvers in regime '{regime}' are shorter than a reference of "
                f"{history} + {length} samples"
            )
        cmds = maneuver[: history + length]
        path = (
            None
            if cache is None or identity is None
            else cache / f"{recording_key(identity, scene, cmds)}.npz"
        )
        signals = _cached(path)
        if signals is None:
            signals = _simulate(backend, params, scene, spec.sample_dt, cmds)
            if path is not None:
                _store(path, signals)
        if len(signals) == 0:  # unstable, or ended by the simulator
            continue
        z = torch.from_numpy(signals[:, state_columns]).double()
        a = torch.from_numpy(cmds[:, action_columns]).double()
        outputs = integrate_all(derived, z, a)
        for name, (plugin, _) in derived.items():
            for j, output in enumerate(plugin.outputs()):
                signal = spec.derived[name].truth.get(output)
                if signal is not None:
                    column = catalog.index(signal)
                    outputs[name][:, j] = torch.from_numpy(signals[:, column] - signals[0, column])
        segments.append(Segment(regime, scene, history, z, a, outputs,
                                torch.from_numpy(cmds[: history - 1]).double(), f"rest-start recording {attempt - 1}"))  # fmt: skip
    return segments
