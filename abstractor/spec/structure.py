"""Structural issues of a spec tree, each located in its source: keys a model does not declare (with the
closest declared name), and pydantic's validation errors as issues on the data's field paths."""

from __future__ import annotations

import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any

from pydantic import BaseModel, ValidationError

from abstractor.errors import did_you_mean
from abstractor.spec.source import FieldPath, SourceTree, SpecIssue


def _model_of(annotation: Any) -> tuple[str, type[BaseModel]] | None:
    """('model' | 'dict' | 'seq', Model) when `annotation` holds pydantic models."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _model_of(arg)
            if found:
                return found
        return None
    if origin is typing.Annotated:
        return _model_of(typing.get_args(annotation)[0])
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return ("model", annotation)
    if origin in (dict, Mapping):
        inner = _model_of(typing.get_args(annotation)[1])
        return ("dict", inner[1]) if inner and inner[0] == "model" else None
    if origin in (tuple, list):
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        inner = _model_of(args[0]) if args else None
        return ("seq", inner[1]) if inner and inner[0] == "model" else None
    return None


def unknown_keys(tree: SourceTree, data: Any, model: type[BaseModel], path: FieldPath) -> Iterable[SpecIssue]:
    """Keys of `data` that `model` does not declare, with the closest declared name."""
    if not isinstance(data, dict) or model.model_config.get("extra") != "forbid":
        return
    fields = model.model_fields
    for key, value in data.items():
        if key not in fields:
            yield tree.issue((*path, key), f"unknown key '{key}'{did_you_mean(str(key), fields)}")
            continue
        found = _model_of(fields[key].annotation)
        if not found:
            continue
        how, inner = found
        if how == "model":
            yield from unknown_keys(tree, value, inner, (*path, key))
        elif how == "dict" and isinstance(value, dict):
            for name, item in value.items():
                yield from unknown_keys(tree, item, inner, (*path, key, name))
        elif how == "seq" and isinstance(value, list):
            for i, item in enumerate(value):
                yield from unknown_keys(tree, item, inner, (*path, key, i))


def pydantic_issues(tree: SourceTree, exc: ValidationError, prefix: FieldPath) -> list[SpecIssue]:
    """Turn pydantic errors into issues located in the source tree."""
    issues = []
    for error in exc.errors():
        loc = (*prefix, *error["loc"])
        path = _data_path(tree.data, loc, missing=error["type"] == "missing")
        if error["type"] == "extra_forbidden":
            message = f"unknown key '{path[-1]}'"
        elif error["type"] == "missing":
            message = f"required field '{path[-1]}' is missing"
        else:
            message = error["msg"][0].lower() + error["msg"][1:]
            if error["type"] not in ("model_type", "dict_type") and "input" in error:
                shown = repr(error["input"])
                message += f", got {shown if len(shown) <= 60 else shown[:57] + '...'}"
        issues.append(tree.issue(path, message))
    return issues


def _data_path(data: Any, loc: tuple[Any, ...], missing: bool) -> FieldPath:
    """The part of a pydantic `loc` that exists in the data (drops union-member tags)."""
    path: list[str | int] = []
    node = data
    for i, part in enumerate(loc):
        if (isinstance(node, dict) and part in node) or (
            isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node)
        ):
            node = node[part]
        else:
            if missing and i == len(loc) - 1:
                path.append(part)
            break
        path.append(part)
    return tuple(path)
