"""`TaskParams`: the task params the pipeline reads are typed, and a task's params model must provide them."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict
from typer.testing import CliRunner

from abstractor import registry as reg
from abstractor.cli.main import app
from abstractor.contracts.task import TaskParams
from abstractor.dynamics.checkpoint import context_length
from abstractor.dynamics.projection import Projection
from abstractor.env.build import task_params
from abstractor.env.learn import history_length, reference_length
from abstractor.spec import load_spec
from plugins.tasks.trajectory_tracking import TrajectoryTracking
from tests.conftest import ROOT

SPEC = ROOT / "specs" / "hmmwv.yaml"


def test_every_built_in_task_derives_task_params() -> None:
    for info in reg.tasks:
        if info.origin == "built-in":
            assert issubclass(info.params, TaskParams), info.name


def test_the_pipeline_reads_the_typed_params() -> None:
    spec = load_spec(SPEC, None, ["task.params.reference_s=3.0", "task.params.history=7"])
    params = task_params(spec)
    assert (params.reference_s, params.history, params.action_repeat) == (3.0, 7, 5)
    assert reference_length(spec) == round(3.0 / spec.sample_dt)
    assert history_length(spec, 4) == 7 * 5 + 1 and history_length(spec, 100) == 101


def test_context_length_comes_from_the_model_not_a_param_name() -> None:
    projection = Projection(
        ("a", "b"), ("s.a", "s.b"), (False, False), ("u",), ("c.u",), (-1.0,), (1.0,), {"r": ()}
    )
    rope = {"n_layer": 1, "n_head": 2, "n_embd": 8, "context": 12, "position": "rope", "window": 3}
    assert context_length("causal_transformer", rope, projection) == 12
    assert context_length("mlp_window", {"history": 5}, projection) == 5


class LooseParams(BaseModel):
    model_config = ConfigDict(extra="allow")


@pytest.fixture
def loose_task() -> Iterator[str]:
    reg.tasks.register("throwaway.loose", params=LooseParams)(TrajectoryTracking)
    yield "throwaway.loose"
    reg.tasks.remove("throwaway.loose")


def test_a_task_without_task_params_is_refused_at_validate(loose_task: str, tmp_path: Path) -> None:
    spec = tmp_path / "loose.yaml"
    spec.write_text(f"extends: {SPEC}\ntask:\n  plugin: {loose_task}\n")
    result = CliRunner().invoke(app, ["spec", "validate", str(spec)])
    assert result.exit_code == 2
    assert (
        "task.plugin" in result.output
        and "must derive from abstractor.contracts.task.TaskParams" in result.output
    )


@pytest.mark.parametrize(("plugin", "params", "key"), [("causal_transformer", "{}", "context"),
                                                       ("mlp_window", "{history: 8}", "history")])  # fmt: skip
def test_the_history_search_writes_the_models_own_param(plugin: str, params: str, key: str) -> None:
    """`search.history` changes what the model plugin says its history is (`history_params`)."""
    from abstractor.search.space import SearchSpace

    spec = load_spec(SPEC, "smoke", [f"model.plugin={plugin}", f"model.params={params}"])
    space = SearchSpace.of(spec)
    histories = {space.value(c, "history") for c in space.grid()}
    assert histories == {8, 4}
    for candidate in space.grid():
        history = space.value(candidate, "history")
        overrides = space.overrides(candidate)
        assert f"model.params.{key}={history}" in overrides
        assert load_spec(SPEC, "smoke", [f"model.plugin={plugin}", f"model.params={params}", *overrides])
