"""Assembling providers and tasks from a spec (shared by the learn and transfer stages)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from abstractor import registry as reg
from abstractor.contracts.backend import Backend
from abstractor.contracts.derived import Derived
from abstractor.contracts.shield import Shield
from abstractor.contracts.task import Task, TaskParams
from abstractor.dynamics.projection import Projection
from abstractor.env.derived_chain import resolve_derived
from abstractor.env.provider import Layout
from abstractor.env.references import Segment
from abstractor.errors import UsageError
from abstractor.registry import validate_params
from abstractor.spec import AbstractionSpec


def derived_plugins(spec: AbstractionSpec, projection: Projection) -> dict[str, tuple[Derived, list[int]]]:
    """Every derived entry: its plugin and the columns of its inputs in [state, action, earlier entries'
    outputs] (`abstractor.env.derived_chain`)."""
    return resolve_derived(spec.derived, [*projection.state_names, *projection.action_names], spec.sample_dt)


def build_backend(spec: AbstractionSpec) -> Backend:
    info = reg.backends.get(spec.backend.plugin)
    backend: Backend = info.obj(validate_params(info.params, spec.backend.params))
    return backend


def build_shield(spec: AbstractionSpec) -> Shield | None:
    """The spec's shield plugin, or None without a shield section."""
    if spec.shield is None:
        return None
    info = reg.shields.get(spec.shield.plugin)
    shield: Shield = info.obj(validate_params(info.params, spec.shield.params))
    return shield


def task_params(spec: AbstractionSpec) -> TaskParams:
    """The spec's validated task params (`TaskParams`: what the pipeline reads of every task).

    Raises:
        UsageError: no task section, or a task plugin whose params model does not derive from TaskParams.
    """
    if spec.task is None:
        raise UsageError(f"spec '{spec.name}' has no task section")
    info = reg.tasks.get(spec.task.plugin)
    params = validate_params(info.params, spec.task.params)
    if not isinstance(params, TaskParams):
        raise UsageError(f"task plugin '{spec.task.plugin}': its params model {info.params.__name__} must derive "
                         "from abstractor.contracts.task.TaskParams (reference_s, history, action_repeat)")  # fmt: skip
    return params


def build_task(
    spec: AbstractionSpec,
    layout: Layout,
    segments: Sequence[Segment],
    num_envs: int,
    overrides: dict[str, object] | None = None,
    device: torch.device | None = None,
) -> Task:
    """The spec's task plugin over `segments`."""
    if spec.task is None:
        raise UsageError(f"spec '{spec.name}' has no task section")
    info = reg.tasks.get(spec.task.plugin)
    params = validate_params(info.params, {**spec.task.params, **(overrides or {})})
    task: Task = info.obj(
        params, layout, list(segments), num_envs, spec.sample_dt, device or torch.device("cpu")
    )
    return task
