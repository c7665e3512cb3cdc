"""The spec's derived entries as one chain: each entry's inputs are state or action channels or the
outputs of an entry declared before it (``<entry>.<output>``), so a floating base's `se3_pose` can
feed the base pose of a `pinocchio_fk` arm on it.

The channel pool of a step is [state, action] followed by the outputs of every entry in declaration
order; an entry's input columns index into the pool as it stands when that entry runs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from abstractor import registry as reg
from abstractor.contracts.derived import Derived
from abstractor.errors import UsageError
from abstractor.registry import validate_params

DerivedPlugins = Mapping[str, tuple[Derived, list[int]]]
"""Derived plugins by entry name, with the pool columns of their inputs, in evaluation order."""


def output_names(name: str, plugin: Derived) -> list[str]:
    """The pool names of an entry's outputs: ``<entry>.<output>``."""
    return [f"{name}.{output}" for output in plugin.outputs()]


def resolve_derived(
    sections: Mapping[str, Any], channels: Sequence[str], dt: float
) -> dict[str, tuple[Derived, list[int]]]:
    """Build every derived entry and find the pool columns of its inputs.

    Args:
        sections: The spec's `derived` sections (plugin, params, inputs), in declaration order.
        channels: The state channel names, then the action channel names.
        dt: Seconds between consecutive states.

    Raises:
        UsageError: an input names neither a channel nor an output of an earlier entry.
    """
    pool = list(channels)
    out: dict[str, tuple[Derived, list[int]]] = {}
    for name, section in sections.items():
        info = reg.derived.get(section.plugin)
        plugin: Derived = info.obj(validate_params(info.params, section.params), dt)
        columns = []
        for key in plugin.inputs():
            source = section.inputs[key]
            if source not in pool:
                raise UsageError(f"derived '{name}': input '{key}' names '{source}', neither a channel nor an "
                                 "output of an entry declared before it")  # fmt: skip
            columns.append(pool.index(source))
        out[name] = (plugin, columns)
        pool += output_names(name, plugin)
    return out


def chained(plugins: DerivedPlugins, n_channels: int) -> bool:
    """Whether any entry reads another's outputs (columns beyond the channels)."""
    return any(column >= n_channels for _, columns in plugins.values() for column in columns)


def step_derived(
    plugins: DerivedPlugins, channels: torch.Tensor, dtypes: Mapping[str, torch.dtype] | None = None
) -> dict[str, torch.Tensor]:
    """Step every entry once, in order.

    Args:
        plugins: The entries with their pool columns (`resolve_derived`).
        channels: [state, action] of the new state. Shape: (batch, n_channels).
        dtypes: The dtype each entry's inputs are cast to (its output buffer's); default the channels'.

    Returns:
        Each entry's outputs, shape (batch, n_outputs).
    """
    link = chained(plugins, channels.shape[1])
    pool = channels
    out = {}
    for name, (plugin, columns) in plugins.items():
        dtype = dtypes[name] if dtypes is not None else channels.dtype
        out[name] = plugin.step(pool[:, columns].to(dtype))
        if link:  # later entries may read these outputs
            common = torch.promote_types(pool.dtype, out[name].dtype)
            pool = torch.cat([pool.to(common), out[name].to(common)], dim=1)
    return out


def integrate_all(derived: DerivedPlugins, z: torch.Tensor, a: torch.Tensor) -> dict[str, torch.Tensor]:
    """Derived outputs along one recording, starting at zero, in float64. z: (T, n), a: (T, m)."""
    pool = torch.cat([z, a], dim=-1).double()
    out = {}
    for name, (plugin, columns) in derived.items():
        plugin.reset(torch.zeros(1, len(plugin.outputs()), dtype=torch.float64))
        steps = [torch.zeros(len(plugin.outputs()), dtype=torch.float64)]
        steps += [plugin.step(pool[t : t + 1, columns])[0] for t in range(1, len(z))]
        out[name] = torch.stack(steps)
        pool = torch.cat([pool, out[name]], dim=1)
    return out
