"""Markdown helpers and the readable names of pydantic field types, for the generated reference pages.

`docs/hooks.py` imports them (the spec, CLI and plugin pages); `mkdocs.yml` leaves ``*.py`` out of the
site.
"""

from __future__ import annotations

import html
import inspect
import json
import types
import typing
from collections.abc import Iterator
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo

REQUIRED = "required"
SECTION_DEFAULTS = "its fields' defaults"


# ----------------------------------------------------------------------------------- markdown helpers


def text(value: str) -> str:
    """Plain text for a markdown table cell: backtick spans kept, HTML and table syntax escaped."""
    parts = value.replace("\n", " ").split("`")
    for i in range(0, len(parts), 2):
        parts[i] = html.escape(parts[i], quote=False).replace("*", r"\*").replace("_", r"\_")
    return "`".join(parts).replace("|", r"\|")


def code(value: str) -> str:
    """A code span for a table cell (backticks inside doubled spans)."""
    value = value.replace("|", r"\|")
    return f"`` {value} ``" if "`" in value else f"`{value}`"


def table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table; cells must already be escaped."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def first_paragraph(doc: str | None) -> str:
    """The first paragraph of a docstring, joined into one line."""
    cleaned = inspect.cleandoc(doc or "")
    return " ".join(cleaned.split("\n\n", 1)[0].split())


# ------------------------------------------------------------------------------------ pydantic types

_IDENTIFIER_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]*$"


def _constraints(metadata: list[Any]) -> list[str]:
    """Readable constraints of pydantic / annotated-types metadata."""
    out = []
    for item in metadata:
        if isinstance(item, FieldInfo):
            out += _constraints(list(item.metadata))
            continue
        name = type(item).__name__
        if name == "Gt":
            out.append(f"> {item.gt}")
        elif name == "Ge":
            out.append(f"≥ {item.ge}")
        elif name == "Lt":
            out.append(f"< {item.lt}")
        elif name == "Le":
            out.append(f"≤ {item.le}")
        elif name == "MinLen":
            out.append("non-empty" if item.min_length == 1 else f"at least {item.min_length} items")
        elif name == "MaxLen":
            pass  # the identifier's length limit; shown by "identifier"
        elif getattr(item, "pattern", None) == _IDENTIFIER_PATTERN:
            out.append("identifier")
        elif getattr(item, "pattern", None):
            out.append(f"matches {item.pattern}")
    return out


def type_name(annotation: Any, metadata: list[Any] | None = None) -> str:
    """A short readable name of a field's type, its constraints included."""
    base = _type_name(annotation)
    extra = _constraints(metadata or [])
    if "identifier" in extra and base == "str":
        extra.remove("identifier")
        base = "identifier"
    return f"{base} ({', '.join(extra)})" if extra else base


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        return type_name(args[0], list(args[1:]))
    if origin in (typing.Union, types.UnionType):
        names = [_type_name(a) for a in args if a is not type(None)]
        optional = " or null" if type(None) in args else ""
        return " or ".join(names) + optional
    if origin is typing.Literal:
        return "one of " + ", ".join(json.dumps(a) for a in args)
    if origin is list and args:
        return f"list of {_type_name(args[0])}"
    if origin in (tuple, list):
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        if args and Ellipsis not in args:
            return "[" + ", ".join(_type_name(a) for a in args) + "]"
        return "list"
    if origin is dict:
        key, value = args or (str, Any)
        return f"mapping {_type_name(key)} → {_type_name(value)}"
    if annotation is Any:
        return "any"
    if isinstance(annotation, type):
        return {"str": "str", "int": "int", "float": "float", "bool": "bool"}.get(
            annotation.__name__, annotation.__name__
        )
    return str(annotation).replace("typing.", "")


def models_in(annotation: Any) -> tuple[str, type[BaseModel]] | None:
    """Where `annotation` holds a pydantic model: ('' | '.*' | '[]', the model)."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        return models_in(args[0])
    if origin in (typing.Union, types.UnionType):
        for arg in args:
            found = models_in(arg)
            if found:
                return found
        return None
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return ("", annotation)
    if origin is dict and args:
        inner = models_in(args[1])
        return (".*" + inner[0], inner[1]) if inner else None
    if origin in (tuple, list) and args:
        inner = models_in(args[0])
        return ("[]" + inner[0], inner[1]) if inner else None
    return None


def default_text(field: FieldInfo) -> str:
    """The default of a field as YAML-ish text, or "required"."""
    if field.is_required():
        return REQUIRED
    value = field.get_default(call_default_factory=True)
    if isinstance(value, BaseModel):
        return SECTION_DEFAULTS
    if isinstance(value, tuple):
        value = list(value)
    return json.dumps(value, ensure_ascii=False)


def default_cell(field: FieldInfo) -> str:
    shown = default_text(field)
    return f"*{shown}*" if shown in (REQUIRED, SECTION_DEFAULTS) else code(shown)


def spec_fields(model: type[BaseModel], prefix: str = "") -> Iterator[tuple[str, FieldInfo]]:
    """Every field of `model` and of the models inside it, depth first, with its path."""
    for name, field in model.model_fields.items():
        path = f"{prefix}{name}"
        yield path, field
        found = models_in(field.annotation)
        if found:
            suffix, inner = found
            yield from spec_fields(inner, f"{path}{suffix}.")
