"""The candidate space of a spec's `search:` section, and candidates compiled into full specs.

A candidate is a dict of Optuna params, one per dimension with more than one choice:
``group.<name>`` (kept: True / dropped: False), ``context`` (bool), ``history`` (int),
``model_size`` (name) and ``alt.<name>`` (option name). The first choice of every dimension is the
spec's own (every group kept), so `SearchSpace.base` is the candidate the spec describes.

A candidate compiles into `-o dotted.key=value` overrides of the spec it came from (`overrides`), so
that every trial is an ordinary spec that `abstractor train`/`run` accept, and its stages are cached by
the same section hashes. Datasets do not depend on the state, action or context (`runs.COLLECTION_SECTIONS`),
so every candidate trains on the one dataset of the spec.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from abstractor.errors import UsageError
from abstractor.spec import AbstractionSpec, SpecError, load_spec
from abstractor.spec.models import Search, SearchOption
from abstractor.spec.source import format_path

Params = dict[str, Any]

GRID_LIMIT = 100_000
"""Largest candidate space the grid sampler enumerates."""

INTEGRAL_OVERRIDE = re.compile(r"state\.(\d+)\.integral_of")
"""An option override that makes a kept state channel integrated (not learned)."""


def yaml_value(value: Any) -> str:
    """`value` as the YAML text of an override (`1.0e+30`, `{a: 1}`, `[x, y]`), read back equal."""
    text = yaml.safe_dump(value, default_flow_style=True, width=math.inf, sort_keys=False).strip()
    return text.removesuffix("...").strip()


@dataclass(frozen=True)
class SpecSource:
    """Where the searched spec comes from: its file, profile and the user's `-o` overrides."""

    path: Path
    profile: str | None = None
    overrides: tuple[str, ...] = ()

    def load(self, extra: Sequence[str] = ()) -> AbstractionSpec:
        """The spec with `extra` overrides applied after the user's."""
        return load_spec(self.path, self.profile, [*self.overrides, *extra])


@dataclass(frozen=True)
class Dimension:
    """One searched choice: its Optuna param name and its choices, the spec's own first."""

    name: str
    choices: tuple[Any, ...]


@dataclass
class SearchSpace:
    """The dimensions, constraints and compilation of a spec's candidates."""

    spec: AbstractionSpec
    dimensions: list[Dimension] = field(default_factory=list)

    @classmethod
    def of(cls, spec: AbstractionSpec) -> SearchSpace:
        """The space of `spec.search`.

        Raises:
            UsageError: the spec has no search section.
        """
        if spec.search is None:
            raise UsageError(f"spec '{spec.name}' has no search section; add one to search abstractions")
        search = spec.search
        dims = [Dimension(f"group.{name}", (True, False)) for name in search.groups]
        if len(search.context) > 1:
            dims.append(Dimension("context", tuple(search.context)))
        if len(search.history) > 1:
            dims.append(Dimension("history", tuple(search.history)))
        if len(search.model_sizes) > 1:
            dims.append(Dimension("model_size", tuple(search.model_sizes)))
        dims += [
            Dimension(f"alt.{name}", tuple(options))
            for name, options in search.alternatives.items()
            if len(options) > 1
        ]
        return cls(spec, dims)

    @property
    def search(self) -> Search:
        assert self.spec.search is not None
        return self.spec.search

    @property
    def size(self) -> int:
        """Number of candidates, feasible or not."""
        return math.prod(len(d.choices) for d in self.dimensions)

    def base(self) -> Params:
        """The spec's own candidate: the first choice of every dimension."""
        return {d.name: d.choices[0] for d in self.dimensions}

    def candidates(self) -> Iterator[Params]:
        """Every feasible candidate, the base first, then in product order."""
        for values in itertools.product(*(d.choices for d in self.dimensions)):
            params = dict(zip((d.name for d in self.dimensions), values, strict=True))
            if self.violation(params) is None:
                yield params

    def grid(self) -> list[Params]:
        """The feasible candidates of a grid search.

        Raises:
            UsageError: the space is too large to enumerate, or no candidate satisfies the constraints.
        """
        if self.size > GRID_LIMIT:
            raise UsageError(
                f"the search space has {self.size} candidates, too many for search.sampler 'grid' "
                f"(at most {GRID_LIMIT}); use tpe, nsga2 or random"
            )
        grid = list(self.candidates())
        if not grid:
            raise UsageError("no candidate satisfies the search constraints (min_groups_kept, max_state_dim)")
        return grid

    # ------------------------------------------------------------------------------ one candidate

    def value(self, params: Params, name: str) -> Any:
        """The choice of dimension `name` in `params`, or the spec's own when it is not searched."""
        if name in params:
            return params[name]
        search = self.search
        if name == "context":
            return search.context[0]
        if name == "history":
            return search.history[0] if search.history else None
        if name == "model_size":
            return next(iter(search.model_sizes), None)
        if name.startswith("group."):
            return True
        if name.startswith("alt."):
            return next(iter(search.alternatives[name.removeprefix("alt.")]))
        raise KeyError(name)

    def kept_groups(self, params: Params) -> list[str]:
        return [g for g in self.search.groups if self.value(params, f"group.{g}")]

    def options(self, params: Params) -> dict[str, SearchOption]:
        """The option each alternative takes."""
        return {
            name: options[self.value(params, f"alt.{name}")]
            for name, options in self.search.alternatives.items()
        }

    def history_params(self, history: int) -> dict[str, Any]:
        """The model params a history of `history` tokens changes (`DynamicsModel.history_params`).

        Raises:
            UsageError: the spec's model has no history length to search over.
        """
        from abstractor import registry as reg

        model = self.spec.model
        if model is None:
            raise UsageError("search.history needs a model section")
        changed = reg.models.get(model.plugin).obj.history_params(history)
        if changed is None:
            raise UsageError(f"search.history: model '{model.plugin}' has no history length to change")
        return changed

    def dropped_channels(self, params: Params) -> set[str]:
        dropped = {
            c
            for g, members in self.search.groups.items()
            if g not in self.kept_groups(params)
            for c in members
        }
        for option in self.options(params).values():
            dropped |= set(option.drop)
        return dropped

    def state_dim(self, params: Params) -> int:
        """The channels a candidate learns: kept ones that are not integrated (``integral_of``)."""
        dropped = self.dropped_channels(params)
        kept = [channel for channel in self.spec.state if channel.name not in dropped]
        integrated = {i for i, channel in enumerate(kept) if channel.integral_of is not None}
        for option in self.options(params).values():  # `state.N.integral_of` indexes the kept channels
            for key, value in option.overrides.items():
                found = INTEGRAL_OVERRIDE.fullmatch(key)
                if found:
                    (integrated.add if value is not None else integrated.discard)(int(found.group(1)))
        return len(kept) - len(integrated & set(range(len(kept))))

    def violation(self, params: Params) -> str | None:
        """Which constraint `params` breaks, or None."""
        search = self.search
        kept = len(self.kept_groups(params))
        if kept < search.min_groups_kept:
            return f"keeps {kept} of the optional groups, fewer than search.min_groups_kept={search.min_groups_kept}"
        dim = self.state_dim(params)
        if dim == 0:
            return "drops every state channel"
        if search.max_state_dim is not None and dim > search.max_state_dim:
            return f"has {dim} state channels, more than search.max_state_dim={search.max_state_dim}"
        return None

    def overrides(self, params: Params, budget: bool = False) -> list[str]:
        """The `-o` overrides that turn the spec into candidate `params`.

        Args:
            budget: Also apply the search's training overrides (`search.training`).
        """
        spec, out = self.spec, []
        dropped = self.dropped_channels(params)
        if dropped:
            kept = [
                c.model_dump(mode="json", exclude_defaults=True) for c in spec.state if c.name not in dropped
            ]
            out.append(f"state={yaml_value(kept)}")
            weights = spec.training.explicit_weights
            if any(name in dropped for name in weights):
                out.append(
                    f"training.explicit_weights={yaml_value({k: v for k, v in weights.items() if k not in dropped})}"
                )
        if not self.value(params, "context") and spec.context:
            out.append("context={}")
            out += [f"regimes.{name}.context={{}}" for name in spec.regimes]
        history = self.value(params, "history")
        if history is not None:
            out += [f"model.params.{k}={yaml_value(v)}" for k, v in self.history_params(history).items()]
        size = self.value(params, "model_size")
        if size is not None:
            out += [f"model.params.{k}={yaml_value(v)}" for k, v in self.search.model_sizes[size].items()]
        for option in self.options(params).values():
            out += [f"{k}={yaml_value(v)}" for k, v in option.overrides.items()]
        out.append("search=null")
        if budget:
            out += [f"training.{k}={yaml_value(v)}" for k, v in self.search.training.items()]
        return out

    def label(self, params: Params) -> str:
        """A short description: dropped groups, context, history, size and options."""
        parts = [("+" if self.value(params, f"group.{g}") else "-") + g for g in self.search.groups]
        if self.spec.context:
            parts.append("context" if self.value(params, "context") else "no context")
        for name, shown in (("history", "history"), ("model_size", "size")):
            value = self.value(params, name)
            if value is not None:
                parts.append(f"{shown} {value}")
        parts += [f"{name}={self.value(params, f'alt.{name}')}" for name in self.search.alternatives]
        return " ".join(parts) or "the spec"

    def deletions(self, params: Params) -> dict[str, Params]:
        """Candidate `params` without each of its kept groups, and without its context when it has one."""
        out = {}
        for group in self.kept_groups(params):
            out[group] = {**self.full(params), f"group.{group}": False}
        if self.spec.context and self.value(params, "context"):
            out["context"] = {**self.full(params), "context": False}
        return out

    def full(self, params: Params) -> Params:
        """`params` with the searched dimensions filled in from the spec where missing."""
        return {d.name: self.value(params, d.name) for d in self.dimensions} | params


def compile_candidate(
    source: SpecSource, space: SearchSpace, params: Params, budget: bool
) -> AbstractionSpec:
    """The full spec of a candidate.

    Raises:
        UsageError: the candidate does not make a valid spec (with the first issue).
    """
    try:
        return source.load(space.overrides(params, budget))
    except SpecError as exc:
        first = exc.issues[0]
        where = format_path(first.path) or "<spec>"
        raise UsageError(
            f"candidate '{space.label(params)}' is not a valid spec: {where}: {first.message}"
        ) from None


def check_space(source: SpecSource, space: SearchSpace) -> None:
    """Compile the base candidate and one variant per choice, so that a bad space fails before any trial.

    Raises:
        UsageError: a candidate does not make a valid spec.
    """
    base = space.base()
    variants = [base] + [{**base, d.name: choice} for d in space.dimensions for choice in d.choices[1:]]
    for params in variants:
        if space.violation(params) is None:
            compile_candidate(source, space, params, budget=True)
