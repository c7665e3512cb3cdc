"""The generic registry: registration, conflicts, unknown names."""

from __future__ import annotations

import pytest
from pydantic import BaseModel, ConfigDict

from abstractor import registry as reg
from abstractor.errors import UsageError


class Params(BaseModel):
    model_config = ConfigDict(extra="forbid")
    gain: float = 1.0


def test_register_get_and_list() -> None:
    registry: reg.Registry[object] = reg.Registry("model")

    @registry.register("tiny", params=Params)
    class Tiny:
        """A tiny thing."""

    info = registry.get("tiny")
    assert info.obj is Tiny and info.params is Params and info.kind == "model"
    assert info.summary == "A tiny thing."
    assert info.params_summary() == "gain: float = 1.0"
    assert registry.names() == ["tiny"]
    assert "tiny" in registry


def test_conflicting_names_raise() -> None:
    registry: reg.Registry[object] = reg.Registry("task")
    registry.add("a", int)
    registry.add("a", int)  # the same object again is harmless
    with pytest.raises(reg.RegistryError, match="registered twice"):
        registry.add("a", float)


def test_unknown_name_lists_known_and_closest() -> None:
    registry: reg.Registry[object] = reg.Registry("learner")
    registry.add("rsl_rl.ppo", int)
    registry.add("sb3.sac", float)
    with pytest.raises(UsageError) as excinfo:
        registry.get("rsl_rl.pop")
    message = str(excinfo.value)
    assert "did you mean 'rsl_rl.ppo'" in message and "known: rsl_rl.ppo, sb3.sac" in message


def test_params_must_be_a_pydantic_model() -> None:
    with pytest.raises(reg.RegistryError, match="pydantic model"):
        reg.Registry("shield").add("s", int, params=dict)  # type: ignore[arg-type]


def test_one_registry_per_kind() -> None:
    assert set(reg.REGISTRIES) == set(reg.KINDS)
    assert reg.registry("backend") is reg.backends
    with pytest.raises(UsageError, match="did you mean 'backend'"):
        reg.registry("backends")


def test_missing_optional_dependency_has_install_hint() -> None:
    with pytest.raises(UsageError, match="pip install no-such-package"):
        reg.import_module("no_such_module_xyz", "no-such-package")
