"""The AbstractionSpec DSL: models, loading (extends, profiles, overrides) and validation."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from abstractor.spec.check import validate_tree
from abstractor.spec.models import AbstractionSpec
from abstractor.spec.source import (
    Location,
    SpecError,
    SpecIssue,
    apply_override,
    apply_profile,
    load_tree,
)

__all__ = ["AbstractionSpec", "Location", "SpecError", "SpecIssue", "load_spec", "validate_all_profiles"]


def load_spec(path: str | Path, profile: str | None = None, overrides: Sequence[str] = ()) -> AbstractionSpec:
    """Load, merge and validate a spec file.

    Args:
        path: The YAML spec.
        profile: Name of a profile to merge over it, or None for the default profile.
        overrides: `dotted.key=value` strings applied last, in order.

    Raises:
        SpecError: anything wrong; each issue names the file, the line and the field path.
    """
    tree = load_tree(Path(path))
    if profile is not None:
        tree = apply_profile(tree, profile)
    for override in overrides:
        tree = apply_override(tree, override)
    return validate_tree(tree)


def validate_all_profiles(path: str | Path) -> dict[str | None, AbstractionSpec]:
    """Validate the default profile and every named profile of a spec.

    Returns:
        The resolved spec of each profile, keyed by profile name (None for the default).

    Raises:
        SpecError: with the issues of every profile that fails.
    """
    tree = load_tree(Path(path))
    resolved: dict[str | None, AbstractionSpec] = {}
    issues: list[SpecIssue] = []
    profiles = tree.data.get("profiles")
    names: list[str | None] = [None, *(profiles if isinstance(profiles, dict) else [])]
    for name in names:
        try:
            resolved[name] = validate_tree(apply_profile(tree, name) if name else tree)
        except SpecError as exc:
            issues += [issue for issue in exc.issues if str(issue) not in {str(i) for i in issues}]
    if issues:
        raise SpecError(issues)
    return resolved
