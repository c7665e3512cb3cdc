"""Validation of a merged spec tree: structure (pydantic, located by `abstractor.spec.structure`), then
cross-checks against the registry."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ValidationError

from abstractor import registry as reg
from abstractor.contracts.backend import Backend, SignalCatalog
from abstractor.errors import UsageError, did_you_mean
from abstractor.spec.models import AbstractionSpec
from abstractor.spec.sections import PluginSection, SignalChannel
from abstractor.spec.source import FieldPath, SourceTree, SpecError, SpecIssue
from abstractor.spec.structure import pydantic_issues, unknown_keys

if TYPE_CHECKING:  # torch-free at import: editors and pre-commit hooks read the schema without torch
    from abstractor.contracts.derived import Derived


def validate_tree(tree: SourceTree) -> AbstractionSpec:
    """Validate merged spec data; returns the spec with every plugin's params normalized.

    Raises:
        SpecError: with every problem found, each naming its file, line and field path.
    """
    issues = list(unknown_keys(tree, tree.data, AbstractionSpec, ()))
    spec: AbstractionSpec | None = None
    try:
        spec = AbstractionSpec.model_validate_json(_to_json(tree.data))
    except ValidationError as exc:
        # Unknown keys were already reported above, with the closest valid name.
        issues += [
            issue for issue in pydantic_issues(tree, exc, ()) if not issue.message.startswith("unknown key")
        ]
    if issues or spec is None:
        raise SpecError(_dedupe(issues))
    checker = _CrossChecker(tree, spec)
    normalized = checker.run()
    if checker.issues:
        raise SpecError(_dedupe(checker.issues))
    return normalized


def _to_json(data: Any) -> str:
    return json.dumps(data, default=str, allow_nan=True)


def _dedupe(issues: list[SpecIssue]) -> list[SpecIssue]:
    seen: set[str] = set()
    out = []
    for issue in issues:
        if str(issue) not in seen:
            seen.add(str(issue))
            out.append(issue)
    return out


class _CrossChecker:
    """Checks that need the registry: plugins, params, signals, channels, regimes."""

    def __init__(self, tree: SourceTree, spec: AbstractionSpec) -> None:
        self.tree = tree
        self.spec = spec
        self.issues: list[SpecIssue] = []
        self.updates: dict[FieldPath, dict[str, Any]] = {}

    def error(self, path: FieldPath, message: str) -> None:
        self.issues.append(self.tree.issue(path, message))

    def run(self) -> AbstractionSpec:
        catalog = self.check_backend()
        self.check_plugins()
        channels = self.check_channels(catalog)
        self.check_context()
        self.check_derived(channels, catalog)
        self.check_task()
        self.check_regime_maps()
        if self.issues:
            return self.spec
        data = json.loads(self.spec.model_dump_json())
        for path, params in self.updates.items():
            node = data
            for part in path[:-1]:
                node = node[part]
            node[path[-1]] = params
        return AbstractionSpec.model_validate_json(json.dumps(data))

    def validate_params(
        self, model: type[BaseModel], params: dict[str, Any], path: FieldPath
    ) -> BaseModel | None:
        unknown = list(unknown_keys(self.tree, params, model, path))
        try:
            validated = reg.validate_params(model, params)
        except ValidationError as exc:
            known = [
                i for i in pydantic_issues(self.tree, exc, path) if not i.message.startswith("unknown key")
            ]
            self.issues += unknown + known
            return None
        self.issues += unknown
        return None if unknown else validated

    def plugin(
        self, kind: str, section: PluginSection, path: FieldPath
    ) -> tuple[reg.PluginInfo, BaseModel] | None:
        try:
            info = reg.registry(kind).get(section.plugin)
        except UsageError as exc:
            self.error((*path, "plugin"), str(exc))
            return None
        params = self.validate_params(info.params, section.params, (*path, "params"))
        if params is None:
            return None
        self.updates[(*path, "params")] = params.model_dump(mode="json")
        return info, params

    def check_backend(self) -> SignalCatalog | None:
        found = self.plugin("backend", self.spec.backend, ("backend",))
        if found is None:
            return None
        info, params = found
        backend: Backend = info.obj(params)
        for name, regime in self.spec.regimes.items():
            path: FieldPath = ("regimes", name, "backend")
            validated = self.validate_params(backend.regime_params, regime.backend, path)
            if validated is not None:
                self.updates[path] = validated.model_dump(mode="json")
        return backend.catalog()

    def check_plugins(self) -> None:
        for path, section in self.spec.plugin_sections():
            if section.kind in ("backend", "derived"):
                continue
            found = self.plugin(section.kind, section, path)
            if found and section.kind == "excitation":
                info, _ = found
                for name, regime in self.spec.regimes.items():
                    if regime.excitation:
                        merged = {**section.params, **regime.excitation}
                        self.validate_params(info.params, merged, ("regimes", name, "excitation"))
            if found and section.kind == "learner" and self.spec.refine.learner:
                info, _ = found
                merged = {**section.params, **self.spec.refine.learner}
                self.validate_params(info.params, merged, ("refine", "learner"))

    def check_channels(self, catalog: SignalCatalog | None) -> set[str]:
        names: set[str] = set()
        groups: tuple[tuple[str, tuple[SignalChannel, ...], str], ...] = (
            ("state", self.spec.state, "measured"),
            ("action", self.spec.action, "command"),
        )
        for role, channels, kind in groups:
            for i, channel in enumerate(channels):
                if channel.name in names:
                    self.error((role, i, "name"), f"channel name '{channel.name}' is used twice")
                names.add(channel.name)
                if catalog is None:
                    continue
                if channel.signal not in catalog:
                    suggestions = catalog.of_kind(kind).names  # type: ignore[arg-type]
                    self.error(
                        (role, i, "signal"),
                        f"unknown signal '{channel.signal}'{did_you_mean(channel.signal, suggestions)}"
                        f" (`abstractor plugins show {self.spec.backend.plugin}` lists the catalog)",
                    )
                elif catalog[channel.signal].kind != kind:
                    self.error(
                        (role, i, "signal"),
                        f"signal '{channel.signal}' is a {catalog[channel.signal].kind} signal;"
                        f" {role} channels need {kind} signals",
                    )
        state_names = [c.name for c in self.spec.state]
        integrated = {c.name for c in self.spec.state if c.integral_of is not None}
        for i, channel in enumerate(self.spec.state):
            rate = channel.integral_of
            if rate is None:
                continue
            if rate == channel.name:
                self.error(
                    ("state", i, "integral_of"), f"state channel '{rate}' cannot be its own derivative"
                )
            elif rate not in state_names:
                self.error(
                    ("state", i, "integral_of"),
                    f"unknown state channel '{rate}'{did_you_mean(rate, state_names)}",
                )
            elif rate in integrated:
                self.error(
                    ("state", i, "integral_of"),
                    f"state channel '{rate}' is integrated itself; integral_of needs a learned channel",
                )
        for i, action in enumerate(self.spec.action):
            if action.range is not None and not action.range[0] < action.range[1]:
                self.error(
                    ("action", i, "range"), f"range must be ordered [low, high], got {list(action.range)}"
                )
        return names

    def check_context(self) -> None:
        for var, spec in self.spec.context.items():
            if len(set(spec.values)) != len(spec.values):
                self.error(("context", var, "values"), "context values must be unique")
        for name, regime in self.spec.regimes.items():
            for var, value in regime.context.items():
                if var not in self.spec.context:
                    self.error(
                        ("regimes", name, "context", var),
                        f"unknown context variable '{var}'{did_you_mean(var, self.spec.context)}",
                    )
                elif value not in self.spec.context[var].values:
                    values = self.spec.context[var].values
                    self.error(
                        ("regimes", name, "context", var),
                        f"'{value}' is not a value of context '{var}'{did_you_mean(value, values)}"
                        f" (values: {', '.join(values)})",
                    )
            for var in self.spec.context:
                if var not in regime.context:
                    self.error(
                        ("regimes", name, "context"), f"regime '{name}' sets no value for context '{var}'"
                    )

    def check_derived(self, channels: set[str], catalog: SignalCatalog | None) -> None:
        """Each entry's inputs name a state or action channel or an output of an earlier entry."""
        sources = set(channels)  # grows by `<entry>.<output>` as the entries are read in order
        for name, section in self.spec.derived.items():
            path: FieldPath = ("derived", name)
            found = self.plugin("derived", section, path)
            if found is None:
                continue
            info, params = found
            plugin: Derived = info.obj(params, self.spec.sample_dt)
            needed = plugin.inputs()
            for key, channel in section.inputs.items():
                if key not in needed:
                    self.error(
                        (*path, "inputs", key),
                        f"'{section.plugin}' has no input '{key}'{did_you_mean(key, needed)}"
                        f" (inputs: {', '.join(needed)})",
                    )
                elif channel not in sources:
                    self.error(
                        (*path, "inputs", key),
                        f"input '{key}' names no channel and no output of an earlier derived entry: "
                        f"'{channel}'{did_you_mean(channel, sources)}",
                    )
            for key in needed:
                if key not in section.inputs:
                    self.error(
                        (*path, "inputs"), f"'{section.plugin}' needs input '{key}', which is not mapped"
                    )
            sources |= {f"{name}.{output}" for output in plugin.outputs()}

    def check_task(self) -> None:
        """The task's params against the spec's channel and derived names (`Task.layout_problems`)."""
        section = self.spec.task
        if section is None or self.issues:  # names are only worth checking in an otherwise valid spec
            return
        found = self.plugin("task", section, ("task",))
        if found is None:
            return
        from abstractor.contracts.task import TaskParams
        from abstractor.env.provider import Layout  # torch: only when a spec is validated

        info, params = found
        if not isinstance(params, TaskParams):
            self.error(("task", "plugin"), f"task plugin '{section.plugin}': its params model {info.params.__name__} "
                       "must derive from abstractor.contracts.task.TaskParams (reference_s, history, action_repeat)")  # fmt: skip
            return
        derived: dict[str, tuple[str, ...]] = {}
        for name, entry in self.spec.derived.items():
            plugin_info = reg.registry("derived").get(entry.plugin)
            plugin = plugin_info.obj(
                reg.validate_params(plugin_info.params, entry.params), self.spec.sample_dt
            )
            derived[name] = tuple(plugin.outputs())
        layout = Layout(
            tuple(c.name for c in self.spec.state), tuple(c.name for c in self.spec.action), derived, ()
        )
        for param, message in info.obj.layout_problems(params, layout):
            self.error(("task", "params", param), message)

    def check_regime_maps(self) -> None:
        regimes = self.spec.regimes
        state_names = {channel.name for channel in self.spec.state}
        maps: list[tuple[FieldPath, Iterable[str]]] = [
            (("training", "domain_mix"), self.spec.training.domain_mix),
            (("selection", "balance"), self.spec.selection.balance),
            (("transfer", "regimes"), self.spec.transfer.regimes),
        ]
        if self.spec.collection is not None:
            maps.append((("collection", "episodes"), self.spec.collection.episodes))
        for path, names in maps:
            for i, name in enumerate(names):
                key: str | int = i if isinstance(names, tuple) else name
                if name not in regimes:
                    self.error((*path, key), f"unknown regime '{name}'{did_you_mean(name, regimes)}")
                elif regimes[name].held_out and path[0] in ("training", "selection"):
                    self.error((*path, key), f"regime '{name}' is held out and cannot be used here")
        for path, fractions in (
            (("training", "domain_mix"), self.spec.training.domain_mix),
            (("selection", "balance"), self.spec.selection.balance),
        ):
            if fractions and not math.isclose(sum(fractions.values()), 1.0, abs_tol=1e-6):
                self.error(path, f"fractions must sum to 1, got {sum(fractions.values()):.6g}")
        for name in self.spec.training.explicit_weights:
            if name not in state_names:
                self.error(
                    ("training", "explicit_weights", name),
                    f"unknown state channel '{name}'{did_you_mean(name, state_names)}",
                )
        trajectory = self.spec.selection.trajectory
        if trajectory is not None and trajectory not in self.spec.derived:
            self.error(
                ("selection", "trajectory"),
                f"no derived output '{trajectory}'{did_you_mean(trajectory, self.spec.derived)}",
            )
        learner = self.spec.learner
        if learner is not None and learner.uncertainty is not None:
            members = self.spec.model.ensemble if self.spec.model is not None else 1
            if members < 2:
                self.error(
                    ("learner", "uncertainty"),
                    f"needs an ensemble to measure disagreement; set model.ensemble to 2 or more (it is {members})",
                )
        if self.spec.search is not None:
            self.check_search(state_names)

    def check_search(self, state_names: set[str]) -> None:
        search = self.spec.search
        assert search is not None
        owner: dict[str, str] = {}
        for group, members in search.groups.items():
            for i, member in enumerate(members):
                if member not in state_names:
                    self.error(
                        ("search", "groups", group, i),
                        f"unknown state channel '{member}'{did_you_mean(member, state_names)}",
                    )
                elif member in owner:
                    self.error(
                        ("search", "groups", group, i),
                        f"state channel '{member}' is already in group '{owner[member]}'",
                    )
                owner.setdefault(member, group)
        if search.min_groups_kept > len(search.groups):
            self.error(
                ("search", "min_groups_kept"),
                f"only {len(search.groups)} optional groups are declared, fewer than {search.min_groups_kept}",
            )
        for field, values in (("context", search.context), ("history", search.history)):
            if len(set(values)) != len(values):
                self.error(("search", field), "candidate values must be unique")
        if False in search.context and not self.spec.context:
            self.error(("search", "context"), "the spec has no context variables to leave out")
        for name, options in search.alternatives.items():
            if not options:
                self.error(("search", "alternatives", name), "an alternative needs at least one option")
            for option, body in options.items():
                for i, channel in enumerate(body.drop):
                    if channel not in state_names:
                        self.error(
                            ("search", "alternatives", name, option, "drop", i),
                            f"unknown state channel '{channel}'{did_you_mean(channel, state_names)}",
                        )
