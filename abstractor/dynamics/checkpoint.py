"""Self-describing NRD checkpoints: safetensors weights whose metadata carries the spec, the
projection, the normalization statistics and the dataset key; trainer state beside them, loaded with
`torch.load(weights_only=True)`. Nothing is ever unpickled."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from abstractor import registry as reg
from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.ensemble import Ensemble
from abstractor.dynamics.projection import Normalization, Projection
from abstractor.errors import UsageError
from abstractor.registry import validate_params

FORMAT = "abstractor.nrd/1"


@dataclass(frozen=True)
class CheckpointMeta:
    """What a checkpoint must match to be used with a spec."""

    model_plugin: str
    model_params: dict[str, Any]
    projection: Projection
    normalization: Normalization
    dataset_key: str
    spec_json: str
    epoch: int
    ensemble: int = 1

    def to_strings(self) -> dict[str, str]:
        return {
            "format": FORMAT,
            "model_plugin": self.model_plugin,
            "model_params": json.dumps(self.model_params, sort_keys=True),
            "projection": self.projection.to_json(),
            "normalization": self.normalization.to_json(),
            "dataset_key": self.dataset_key,
            "spec": self.spec_json,
            "epoch": str(self.epoch),
            "ensemble": str(self.ensemble),
        }

    @classmethod
    def from_strings(cls, data: dict[str, str], path: Path) -> CheckpointMeta:
        if data.get("format") != FORMAT:
            raise UsageError(f"{path} is not an abstractor NRD checkpoint (format {data.get('format')!r})")
        try:
            return cls(
                model_plugin=data["model_plugin"],
                model_params=json.loads(data["model_params"]),
                projection=Projection.from_json(data["projection"]),
                normalization=Normalization.from_json(data["normalization"]),
                dataset_key=data["dataset_key"],
                spec_json=data["spec"],
                epoch=int(data["epoch"]),
                ensemble=int(data.get("ensemble", "1")),
            )
        except (KeyError, ValueError, TypeError) as exc:
            raise UsageError(
                f"{path} is a corrupt NRD checkpoint: its metadata is unreadable ({exc})"
            ) from None


def _atomic(path: Path, write: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_weights(path: Path, model: DynamicsModel, meta: CheckpointMeta) -> None:
    """Write the model weights and metadata atomically."""
    tensors = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    _atomic(path, lambda tmp: save_file(tensors, str(tmp), metadata=meta.to_strings()))


def save_state(path: Path, state: dict[str, Any]) -> None:
    """Write trainer state (tensors, numbers, strings, nested dicts/lists only) atomically."""
    _atomic(path, lambda tmp: torch.save(state, tmp))


def load_state(path: Path) -> dict[str, Any]:
    try:
        return torch.load(path, weights_only=True)
    except Exception as exc:
        raise UsageError(
            f"{path} is an unreadable trainer state ({type(exc).__name__}); delete it to restart"
        ) from None


def read_meta(path: Path) -> CheckpointMeta:
    """The metadata of a checkpoint file."""
    try:
        with safe_open(str(path), framework="pt") as handle:
            metadata = handle.metadata() or {}
    except Exception as exc:
        raise UsageError(f"{path} is not a readable safetensors checkpoint ({exc})") from None
    return CheckpointMeta.from_strings(metadata, path)


def build_model(
    plugin: str, params: dict[str, Any], projection: Projection, ensemble: int = 1, seed: int | None = None
) -> DynamicsModel:
    """Instantiate a model plugin for a projection's dimensions; `ensemble` > 1 builds an `Ensemble`.

    Args:
        seed: Seeds torch before each member is initialized (member i: seed + i); None keeps the
            global generator as it is.
    """
    info = reg.models.get(plugin)
    members: list[DynamicsModel] = []
    for i in range(ensemble):
        if seed is not None:
            torch.manual_seed(seed + i)
        model = info.obj(
            validate_params(info.params, params),
            projection.n_state,
            projection.n_action,
            projection.n_context,
        )
        if not isinstance(model, DynamicsModel):
            raise UsageError(f"model plugin '{plugin}' did not build a DynamicsModel")
        members.append(model)
    return members[0] if ensemble == 1 else Ensemble(members)


def context_length(plugin: str, params: dict[str, Any], projection: Projection) -> int:
    """The training window (`DynamicsModel.context_length`) of a model plugin with `params`, built without
    memory (on torch's meta device): how many samples of history a warm start must cover."""
    with torch.device("meta"):
        return build_model(plugin, params, projection).context_length


def load_model(path: Path, expected: CheckpointMeta | None = None) -> tuple[DynamicsModel, CheckpointMeta]:
    """Load a checkpoint, refusing one that does not match `expected` (model, projection, dataset).

    Raises:
        UsageError: unreadable, foreign, or built for another spec.
    """
    meta = read_meta(path)
    if expected is not None:
        for what, mine, theirs in (
            ("model plugin", expected.model_plugin, meta.model_plugin),
            ("model params", expected.model_params, meta.model_params),
            ("ensemble size", expected.ensemble, meta.ensemble),
            ("state/action/context projection", expected.projection, meta.projection),
            ("dataset", expected.dataset_key, meta.dataset_key),
        ):
            if mine != theirs:
                raise UsageError(f"checkpoint {path} does not match the spec: its {what} differs")
    model = build_model(meta.model_plugin, meta.model_params, meta.projection, meta.ensemble)
    from safetensors.torch import load_file

    try:
        model.load_state_dict(load_file(str(path)))
    except (RuntimeError, OSError) as exc:
        raise UsageError(
            f"{path} is a corrupt NRD checkpoint: its weights do not fit the model it describes ({type(exc).__name__})"
        ) from None
    return model.eval(), meta
