"""One generic plugin registry, one instance per plugin kind.

Plugins are found through the entry-point group ``abstractor.plugins``. Each entry point names a
module; importing it runs its ``@<kind>s.register(...)`` decorators. The built-in plugins in the
top-level package ``plugins`` are registered by this distribution's own entry point, exactly as a
third-party distribution's would be. A third-party entry point that fails to import becomes a warning.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import types
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ConfigDict

from abstractor.errors import UsageError, did_you_mean

ENTRY_POINT_GROUP = "abstractor.plugins"


ParamsT = TypeVar("ParamsT", bound=BaseModel)


def validate_params(model: type[ParamsT], params: Mapping[str, Any]) -> ParamsT:
    """Plugin `params` validated by `model` in JSON mode, as the spec checker validates them.

    Resolved specs hold params in JSON form (lists, not tuples); strict models accept those only in
    JSON mode, so every stage must validate the same way the checker did.
    """
    return model.model_validate_json(json.dumps(dict(params), default=str, allow_nan=True))


BUILTIN_DISTRIBUTION = "abstractor"
KINDS = ("backend", "excitation", "derived", "model", "task", "shield", "learner")

T = TypeVar("T")


class NoParams(BaseModel):
    """Parameters of a plugin that takes none."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class RegistryError(Exception):
    """A programming error in a plugin: a conflicting name or a bad registration."""


class UnknownPluginError(UsageError):
    """A spec or a command named a plugin that is not registered."""


@dataclass(frozen=True)
class PluginInfo:
    """A registered plugin.

    Attributes:
        kind: One of `KINDS`.
        name: The name a spec uses (`plugin: <name>`).
        obj: The registered class or factory.
        params: The pydantic model that validates the spec's `params:` for this plugin.
        origin: "built-in" or "<distribution> <version>".
    """

    kind: str
    name: str
    obj: Any
    params: type[BaseModel]
    origin: str

    @property
    def summary(self) -> str:
        """The first line of the plugin's docstring."""
        doc = (getattr(self.obj, "__doc__", None) or "").strip()
        return doc.splitlines()[0] if doc else ""

    def params_summary(self) -> str:
        """Its params as `name: type = default`, comma separated."""
        parts = []
        for field_name, field in self.params.model_fields.items():
            annotation = getattr(field.annotation, "__name__", None) or str(field.annotation)
            annotation = annotation.replace("typing.", "")
            default = (
                "required" if field.is_required() else repr(field.get_default(call_default_factory=True))
            )
            parts.append(f"{field_name}: {annotation} = {default}")
        return ", ".join(parts) if parts else "(none)"


# The origin assigned to registrations made while an entry point's module is imported.
_current_origin: list[str] = []
BUILTIN_PACKAGE = "plugins"


class Registry(Generic[T]):
    """Named plugins of one kind.

    Args:
        kind: The plugin kind this registry holds.
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._plugins: dict[str, PluginInfo] = {}

    def register(self, name: str, *, params: type[BaseModel] = NoParams) -> Callable[[T], T]:
        """Decorator registering a class or factory under `name`.

        Raises:
            RegistryError: `name` is already taken by a different object.
        """

        def decorator(obj: T) -> T:
            self.add(name, obj, params=params)
            return obj

        return decorator

    def add(self, name: str, obj: Any, *, params: type[BaseModel] = NoParams) -> PluginInfo:
        """Register `obj` under `name` (the non-decorator form of `register`)."""
        if not name or not isinstance(name, str):
            raise RegistryError(f"{self.kind} plugin names must be non-empty strings, got {name!r}")
        if not (isinstance(params, type) and issubclass(params, BaseModel)):
            raise RegistryError(f"{self.kind} plugin '{name}': params must be a pydantic model class")
        existing = self._plugins.get(name)
        if existing is not None:
            if existing.obj is obj:
                return existing
            raise RegistryError(
                f"{self.kind} plugin '{name}' is registered twice: by {existing.origin} "
                f"({_qualname(existing.obj)}) and by {_origin_of(obj)} ({_qualname(obj)})"
            )
        info = PluginInfo(self.kind, name, obj, params, _origin_of(obj))
        self._plugins[name] = info
        return info

    def get(self, name: str) -> PluginInfo:
        """The plugin registered under `name`.

        Raises:
            UnknownPluginError: no such plugin; the message lists the known ones and the closest.
        """
        load_plugins()
        try:
            return self._plugins[name]
        except KeyError:
            known = ", ".join(sorted(self._plugins)) or "none"
            raise UnknownPluginError(
                f"unknown {self.kind} plugin '{name}'{did_you_mean(name, self._plugins)} (known: {known})"
            ) from None

    def __contains__(self, name: object) -> bool:
        load_plugins()
        return name in self._plugins

    def __iter__(self) -> Iterator[PluginInfo]:
        load_plugins()
        return iter(sorted(self._plugins.values(), key=lambda info: info.name))

    def names(self) -> list[str]:
        """Sorted names of the registered plugins."""
        return [info.name for info in self]

    def remove(self, name: str) -> None:
        """Unregister `name` (for tests that register temporary plugins)."""
        self._plugins.pop(name, None)


def _origin_of(obj: Any) -> str:
    if _current_origin:
        return _current_origin[-1]
    module = getattr(obj, "__module__", "") or ""
    if module.split(".")[0] == BUILTIN_PACKAGE:
        return "built-in"
    return f"module {module}"


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


backends: Registry[Any] = Registry("backend")
excitations: Registry[Any] = Registry("excitation")
derived: Registry[Any] = Registry("derived")
models: Registry[Any] = Registry("model")
tasks: Registry[Any] = Registry("task")
shields: Registry[Any] = Registry("shield")
learners: Registry[Any] = Registry("learner")

REGISTRIES: dict[str, Registry[Any]] = {
    "backend": backends,
    "excitation": excitations,
    "derived": derived,
    "model": models,
    "task": tasks,
    "shield": shields,
    "learner": learners,
}


def registry(kind: str) -> Registry[Any]:
    """The registry of plugin `kind`.

    Raises:
        UsageError: unknown kind.
    """
    try:
        return REGISTRIES[kind]
    except KeyError:
        raise UsageError(
            f"unknown plugin kind '{kind}'{did_you_mean(kind, KINDS)} (known: {', '.join(KINDS)})"
        ) from None


_loaded = False


def load_plugins() -> None:
    """Import every entry point of the group `abstractor.plugins` once (calling the callable an entry point
    names, or a module's ``register_plugins`` where it has one)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for entry_point in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=_builtin_first):
        dist = entry_point.dist
        builtin = dist is None or dist.name == BUILTIN_DISTRIBUTION
        origin = "built-in" if builtin else f"{dist.name} {dist.version}"  # type: ignore[union-attr]
        with _origin(origin):
            try:
                loaded = entry_point.load()
                if isinstance(loaded, types.ModuleType):  # a package may register on request
                    loaded = getattr(loaded, "register_plugins", None)
                if callable(loaded) and not isinstance(loaded, type):
                    loaded()
            except Exception as exc:
                if builtin:
                    raise
                warnings.warn(
                    f"abstractor plugin entry point '{entry_point.name}' of {origin} failed to load "
                    f"and is skipped: {type(exc).__name__}: {exc}",
                    RuntimeWarning,
                    stacklevel=2,
                )


def skip_entry_points() -> None:
    """Use only the plugins registered so far: entry points are not loaded in this process.

    For a worker process handed the plugins it runs (`abstractor.data.executor.CollectionJob`): it then
    imports their modules only, not every installed plugin and what those import (torch, Pinocchio).
    """
    global _loaded
    _loaded = True


def _builtin_first(entry_point: metadata.EntryPoint) -> tuple[int, str]:
    dist = entry_point.dist
    return (0 if dist is None or dist.name == BUILTIN_DISTRIBUTION else 1, entry_point.name)


@contextlib.contextmanager
def _origin(origin: str) -> Iterator[None]:
    _current_origin.append(origin)
    try:
        yield
    finally:
        _current_origin.pop()


def import_module(module: str, install_hint: str) -> Any:
    """Import a heavy optional dependency, failing with an install hint.

    Args:
        module: Module name, e.g. "mujoco".
        install_hint: The pip requirement that provides it, e.g. "mujoco".
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise UsageError(
            f"this needs the Python module '{module}', which failed to import ({exc}); "
            f"install it with `pip install {install_hint}`"
        ) from None
