"""The one place where a stage's inputs are made to exist: each ``ensure_*`` returns a stage's
artifact for a spec, building (or resuming) it from the artifacts of the stages before it.

The stages themselves take the artifacts they read and write their own, and call no other stage:

- collect: the spec → ``dataset.zarr`` (`abstractor.data.collect`);
- prepare: a dataset → splits, statistics and held-out episodes (`abstractor.dynamics.train.prepare`);
- train: a dataset → ``nrd-<key>/`` with the selected checkpoint (`abstractor.dynamics.train.train`);
- learn: prepared data and an NRD checkpoint → ``policy-<key>/`` (`abstractor.env.learn.learn`);
- transfer: a policy and an NRD checkpoint → ``transfer-<key>/transfer.json``
  (`abstractor.env.transfer.transfer`).

`abstractor run`, the CLI's stage commands, the search's levels, `abstractor refine` and the API
reach the stages through these functions; each stage's directory is keyed by the spec sections it
reads and the keys of the stages it reads (`abstractor.runs.stage_key`), so a finished one is reused.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from abstractor.data import collect
from abstractor.dynamics.train import Prepared, prepare, selected_checkpoint, train, train_dir
from abstractor.env.learn import learn, learn_dir
from abstractor.env.references import recordings_dir
from abstractor.env.transfer import load_policy, transfer, transfer_dir
from abstractor.errors import UsageError
from abstractor.spec import AbstractionSpec

TrainProgress = Callable[[str, int, int, dict[str, float]], None]
"""`abstractor.dynamics.train.fit`'s progress callback: (kind, epoch, batch, values)."""


def ensure_dataset(spec: AbstractionSpec, runs_dir: str | Path, **options: Any) -> Path:
    """The spec's collected ``dataset.zarr``, collected (or finished) first when needed.

    Args:
        options: Passed to `abstractor.data.collect` (``workers``, ``progress``, ``executor``...).
    """
    return collect(spec, runs_dir, **options).path


def ensure_prepared(
    spec: AbstractionSpec,
    runs_dir: str | Path,
    out: Path | None = None,
    slices: Sequence[Path] = (),
    mix: float = 0.5,
) -> Prepared:
    """`prepare` on the spec's dataset (collected first when needed); the arguments are `prepare`'s."""
    if spec.model is None:
        raise UsageError(f"spec '{spec.name}' has no model section to train")
    return prepare(spec, ensure_dataset(spec, runs_dir), out, slices, mix)


def ensure_nrd(spec: AbstractionSpec, runs_dir: str | Path, progress: TrainProgress | None = None) -> Path:
    """The spec's NRD training directory, trained (or resumed) first unless its selection is written
    (``selection.json`` is written after the last epoch)."""
    out = train_dir(spec, runs_dir)
    if (out / "selection.json").is_file():
        return out
    if spec.model is None:
        raise UsageError(f"spec '{spec.name}' has no model section to train")
    return train(spec, ensure_dataset(spec, runs_dir), out, progress)


def ensure_policy(
    spec: AbstractionSpec, runs_dir: str | Path, say: Callable[[str], None] | None = None
) -> Path:
    """The spec's policy directory, learned (or resumed) in its selected NRD first when not done,
    training that NRD first when needed."""
    if spec.task is None or spec.learner is None:
        raise UsageError(f"spec '{spec.name}' needs task and learner sections to learn a policy")
    out = learn_dir(spec, runs_dir)
    if (out / "done.json").is_file():
        return out
    nrd = ensure_nrd(spec, runs_dir)
    return learn(spec, ensure_prepared(spec, runs_dir, nrd), selected_checkpoint(nrd), out, say)


def policy_nrd(spec: AbstractionSpec, runs_dir: str | Path, policy_dir: Path) -> Path | None:
    """The NRD checkpoint `policy_dir` was trained in: its ``done.json`` names it; a policy stage
    without the name is the spec's own (its selected NRD) or unknown (None)."""
    done = Path(policy_dir) / "done.json"
    recorded = json.loads(done.read_text()).get("nrd") if done.is_file() else None
    if recorded is not None:
        return Path(recorded) if Path(recorded).is_file() else None
    if Path(policy_dir).resolve() == learn_dir(spec, runs_dir).resolve():
        return selected_checkpoint(train_dir(spec, runs_dir))
    return None


def ensure_transfer(
    spec: AbstractionSpec,
    runs_dir: str | Path,
    policy_dir: Path | None = None,
    say: Callable[[str], None] | None = None,
) -> Path:
    """The ``transfer.json`` of a policy (default: the spec's own, learned first when needed) in the
    spec's backend, run first unless the transfer of the same key is finished.

    Args:
        policy_dir: A policy directory other than the spec's (a refinement round's): its transfer is
            keyed by its exported policy's content.
    """
    own = policy_dir is None or Path(policy_dir).resolve() == learn_dir(spec, runs_dir).resolve()
    if policy_dir is None:
        policy_dir = learn_dir(spec, runs_dir)
        if not (policy_dir / "policy.pt").is_file():
            ensure_policy(spec, runs_dir, say)
    load_policy(policy_dir)  # fails with a sentence when there is none
    out = transfer_dir(spec, runs_dir, None if own else policy_dir)
    if (out / "transfer.json").is_file():
        return out / "transfer.json"
    nrd = selected_checkpoint(ensure_nrd(spec, runs_dir))
    return transfer(spec, policy_dir, out, nrd, recordings_dir(spec, runs_dir),
                    policy_nrd(spec, runs_dir, policy_dir), say)  # fmt: skip
