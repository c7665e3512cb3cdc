"""MkDocs hooks: the reference pages, generated from the code at every build.

`mkdocs.yml` names this file under ``hooks:``. `on_files` adds five pages that exist only in the
built site, so they can never drift from the code:

- ``reference/spec.md``: every field of the `AbstractionSpec` pydantic models (path, type, default,
  description), walked from `abstractor.spec.models`.
- ``reference/cli.md``: every command of the typer app with its arguments and options.
- ``reference/plugins.md``: every built-in plugin of the registry with its params (and, for
  backends, the regime params and the signal catalog).
- ``reference/errors.md``: the error classes a user can meet, with their exit codes.
- ``reference/api.md``: the Python API a plugin author programs against (the contracts, the
  provider, the segments, the contract suites), walked with `inspect`: every public class with its
  import path, constructor, class variables, methods and properties, signatures and docstrings.

Field paths use ``a.b`` for a nested field, ``a.*`` for the keys of a mapping that the spec author
names (regimes, context variables, derived outputs) and ``a[]`` for the items of a list.
"""

from __future__ import annotations

import ast
import dataclasses
import html
import importlib
import inspect
import itertools
import json
import re
import textwrap
import types
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo

GENERATED_NOTE = "*Generated from the code when the site is built; do not edit.*"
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


def _models_in(annotation: Any) -> tuple[str, type[BaseModel]] | None:
    """Where `annotation` holds a pydantic model: ('' | '.*' | '[]', the model)."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        return _models_in(args[0])
    if origin in (typing.Union, types.UnionType):
        for arg in args:
            found = _models_in(arg)
            if found:
                return found
        return None
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return ("", annotation)
    if origin is dict and args:
        inner = _models_in(args[1])
        return (".*" + inner[0], inner[1]) if inner else None
    if origin in (tuple, list) and args:
        inner = _models_in(args[0])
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


def _default_cell(field: FieldInfo) -> str:
    shown = default_text(field)
    return f"*{shown}*" if shown in (REQUIRED, SECTION_DEFAULTS) else code(shown)


def spec_fields(model: type[BaseModel], prefix: str = "") -> Iterator[tuple[str, FieldInfo]]:
    """Every field of `model` and of the models inside it, depth first, with its path."""
    for name, field in model.model_fields.items():
        path = f"{prefix}{name}"
        yield path, field
        found = _models_in(field.annotation)
        if found:
            suffix, inner = found
            yield from spec_fields(inner, f"{path}{suffix}.")


# ----------------------------------------------------------------------------------------- spec page


def spec_page() -> str:
    from abstractor.spec.models import AbstractionSpec
    from abstractor.spec.sections import PluginSection

    out = [
        "# Spec reference\n",
        GENERATED_NOTE + "\n",
        "Every field of an abstraction spec, from the pydantic models in `abstractor/spec/models.py` and "
        "`abstractor/spec/sections.py`. "
        "Paths use `a.b` for a nested field, `a.*` for the entries of a mapping whose keys you choose "
        "(regime names, context variables, derived outputs, search groups) and `a[]` for the items of "
        "a list. The models are strict: an unknown key is an error (naming the closest known key) and "
        'values are not coerced (`"4"` is not an integer, `1.0` is not an integer, `"true"` is '
        "not a boolean), though an integer is accepted where a float is expected.\n",
        "The `params` of every plugin section are validated by the params model the named plugin "
        "registered; they are listed in the [plugin reference](plugins.md). `abstractor spec schema` "
        "prints the same models as JSON Schema, for editor completion.\n",
    ]
    top = AbstractionSpec
    out.append(f"## The spec (`{top.__name__}`)\n")
    out.append(text(first_paragraph(top.__doc__)) + "\n")
    rows = []
    for name, field in top.model_fields.items():
        rows.append([code(name), text(type_name(field.annotation, list(field.metadata))),
                     _default_cell(field), text(field.description or "")])  # fmt: skip
    out.append(table(["field", "type", "default", "description"], rows))
    for name, field in top.model_fields.items():
        found = _models_in(field.annotation)
        if not found:
            continue
        suffix, model = found
        out.append(f"## {name}\n")
        doc = first_paragraph(model.__doc__)
        out.append(f"{text(field.description or '')} Model `{model.__name__}`: {text(doc)}\n")
        if issubclass(model, PluginSection):
            out.append(
                f"Names a plugin of kind `{model.kind}`; see the [{model.kind} plugins]"
                f"(plugins.md#{model.kind}-plugins) for their params.\n"
            )
        rows = []
        for path, sub in spec_fields(model, f"{name}{suffix}."):
            rows.append([code(path), text(type_name(sub.annotation, list(sub.metadata))),
                         _default_cell(sub), text(sub.description or "")])  # fmt: skip
        out.append(table(["path", "type", "default", "description"], rows))
    return "\n".join(out)


# ------------------------------------------------------------------------------------------ CLI page


def _param_type(param: Any) -> str:
    descriptor = getattr(param, "type_descriptor", None)
    if descriptor is not None:
        annotation = descriptor.annotation
        if getattr(param, "is_flag", False):
            return "flag"
        name = _type_name(annotation).replace("PosixPath", "path").replace("Path", "path")
        return name
    kind = getattr(param, "type", None)
    return getattr(kind, "name", "") or ""


def _param_default(param: Any) -> str:
    if getattr(param, "required", False):
        return "required"
    default = getattr(param, "default", None)
    if default is None or (isinstance(default, list | tuple) and not default):
        return ""
    if isinstance(default, bool) and getattr(param, "secondary_opts", None):
        return param.opts[0] if default else param.secondary_opts[0]
    return str(default)


def _param_help(param: Any) -> str:
    help_text = getattr(param, "help", None) or ""
    bounds = []
    if getattr(param, "min", None) is not None:
        bounds.append(f"≥ {param.min}")
    if getattr(param, "max", None) is not None:
        bounds.append(f"≤ {param.max}")
    if getattr(param, "multiple", False) and "repeatable" not in help_text:
        bounds.append("repeatable")
    return help_text + (f" ({', '.join(bounds)})" if bounds else "")


def commands(command: Any, path: str) -> Iterator[tuple[str, Any]]:
    """The command and its subcommands, depth first, as (command path, click command)."""
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        if not getattr(sub, "hidden", False):
            yield from commands(sub, f"{path} {name}")


def _usage(path: str, command: Any) -> str:
    pieces = []
    for param in command.params:
        if getattr(param, "hidden", False):
            continue
        if getattr(param, "param_type_name", "") == "argument":
            many = getattr(param, "nargs", 1) != 1
            pieces.append(param.name.upper() + ("..." if many else ""))
    has_options = any(getattr(p, "param_type_name", "") == "option" for p in command.params)
    sub = " COMMAND [ARGS]..." if getattr(command, "commands", None) else ""
    return f"{path}{' [OPTIONS]' if has_options else ''}{''.join(' ' + p for p in pieces)}{sub}"


def cli_page() -> str:
    import typer.main

    from abstractor.cli.main import app

    root = typer.main.get_command(app)
    out = [
        "# CLI reference\n",
        GENERATED_NOTE + "\n",
        "Every command of `abstractor`, walked from the typer app in `abstractor/cli/main.py`. Global "
        "options (`--debug` for tracebacks) go before the command: `abstractor --debug run SPEC`. "
        "Commands that take a spec also take `--profile/-p NAME` (merge a profile over the spec) and "
        "`--override/-o dotted.key=value` (applied last, repeatable; the value is parsed as YAML).\n",
    ]
    for path, command in commands(root, "abstractor"):
        level = "###" if path.count(" ") >= 2 else "##"
        out.append(f"{level} {path}\n")
        if command.help:
            out.append(text(inspect.cleandoc(command.help)) + "\n")
        out.append(f"```text\n{_usage(path, command)}\n```\n")
        rows = []
        for param in command.params:
            if getattr(param, "hidden", False):
                continue
            is_argument = getattr(param, "param_type_name", "") == "argument"
            names = [param.name.upper()] if is_argument else [*param.opts, *param.secondary_opts]
            rows.append([
                " ".join(code(n) for n in names), "argument" if is_argument else "option",
                text(_param_type(param)), text(_param_default(param)), text(_param_help(param)),
            ])  # fmt: skip
        if rows:
            out.append(table(["name", "kind", "type", "default", "help"], rows))
        subs = getattr(command, "commands", None)
        if subs:
            rows = [[code(f"{path} {n}"), text(first_paragraph(c.help))] for n, c in subs.items()]
            out.append(table(["command", "what it does"], rows))
    return "\n".join(out)


# --------------------------------------------------------------------------------------- plugin page


def _params_table(params: type[BaseModel]) -> str:
    rows = [
        [code(name), text(type_name(f.annotation, list(f.metadata))), _default_cell(f),
         text(f.description or "")]
        for name, f in params.model_fields.items()
    ]  # fmt: skip
    return table(["param", "type", "default", "description"], rows) if rows else "Takes no params.\n"


def plugins_page() -> str:
    from abstractor import registry as reg

    out = [
        "# Plugin reference\n",
        GENERATED_NOTE + "\n",
        "The built-in plugins, read from the registry (`abstractor.registry`) after loading the "
        "`abstractor.plugins` entry points. Installed third-party plugins are not listed here; "
        "`abstractor plugins list` and `abstractor plugins show NAME` show every registered plugin, "
        "theirs included. To write one, see [Writing plugins](../plugins.md).\n",
    ]
    for kind in reg.KINDS:
        out.append(f"## {kind} plugins\n")
        infos = [info for info in reg.registry(kind) if info.origin == "built-in"]
        out.append(table(["name", "summary"], [[code(i.name), text(i.summary)] for i in infos]))
        for info in infos:
            out.append(f"### {info.name}\n")
            out.append(f"{text(first_paragraph(info.obj.__doc__))} (`{info.obj.__module__}`)\n")
            out.append(f"**params** (`{info.params.__name__}`):\n")
            out.append(_params_table(info.params))
            if kind == "backend":
                backend = info.obj(info.params.model_validate({}))
                out.append(f"**regime params** (`regimes.*.backend`, `{backend.regime_params.__name__}`):\n")
                out.append(_params_table(backend.regime_params))
                catalog = backend.catalog()
                out.append(f"**signal catalog** ({len(catalog)} signals, with the default params):\n")
                rows = [
                    [code(s.name), s.kind, text(s.unit), "" if s.bounds is None else text(str(list(s.bounds))),
                     "yes" if s.circular else "", text(s.description)]
                    for s in catalog
                ]  # fmt: skip
                out.append(table(["signal", "kind", "unit", "bounds", "circular", "description"], rows))
    return "\n".join(out)


# ---------------------------------------------------------------------------------------- error page


def error_classes() -> list[type[BaseException]]:
    """The error classes a user can meet, from `abstractor.errors` and the modules that subclass it."""
    # Imported for the subclasses they define.
    import abstractor.data.episodes
    import abstractor.registry
    import abstractor.search.run
    import abstractor.spec.source
    from abstractor.errors import AbstractorError

    def subclasses(cls: type[BaseException]) -> Iterator[type[BaseException]]:
        yield cls
        for sub in sorted(cls.__subclasses__(), key=lambda c: c.__name__):
            yield from subclasses(sub)

    found = list(subclasses(AbstractorError))
    found += [abstractor.spec.source.SpecError, abstractor.registry.RegistryError]
    return [c for c in found if c.__module__.startswith("abstractor")]


def errors_page() -> str:
    out = [
        "# Error classes\n",
        GENERATED_NOTE + "\n",
        "The CLI turns each of these into one line `error: <message>` on stderr (a `SpecError`: one "
        "line `error: FILE:LINE: field.path: message` per problem) and exits with the class's exit "
        "code; `abstractor --debug COMMAND` adds the traceback. Ctrl-C prints `error: interrupted` "
        "and exits with 130. Any other exception is a bug (or a plugin's) and prints a traceback. "
        "The messages, and what to do about them, are in [Troubleshooting](../troubleshooting.md).\n",
    ]
    rows = []
    for cls in error_classes():
        base = cls.__mro__[1].__name__
        exit_code = getattr(cls, "exit_code", None)
        shown = str(exit_code) if exit_code is not None else "traceback (a plugin bug)"
        rows.append([code(f"{cls.__module__}.{cls.__name__}"), code(base), shown,
                     text(first_paragraph(cls.__doc__))])  # fmt: skip
    out.append(table(["class", "base", "exit code", "meaning"], rows))
    return "\n".join(out)


# ------------------------------------------------------------------------------------------ API page

API_MODULES = (
    "abstractor.contracts.backend",
    "abstractor.contracts.excitation",
    "abstractor.contracts.derived",
    "abstractor.contracts.kinematics",
    "abstractor.contracts.kit",
    "abstractor.contracts.goal_reach",
    "abstractor.contracts.model",
    "abstractor.contracts.env",
    "abstractor.contracts.task",
    "abstractor.contracts.shield",
    "abstractor.contracts.learner",
    "abstractor.env.references",
    "abstractor.testing",
)
"""The modules of the API page, in order."""

_SECTION = re.compile(r"^(Args|Arguments|Attributes|Returns|Raises|Yields|Examples?|Notes?):(:?)$")
_ENTRY = re.compile(r"^([A-Za-z_][\w.]*(?: \([^)]*\))?):\s*(.*)$")


def _prose(lines: list[str]) -> str:
    """Docstring prose as escaped markdown text (RST double backticks become code spans)."""
    joined = re.sub(r"``([^`]+)``", r"`\1`", " ".join(line.strip() for line in lines))
    return text(joined).replace(r"\|", "|")


def doc_markdown(doc: str | None) -> str:
    """A Google-style docstring as markdown: paragraphs, `Args:`-like sections as lists, `::` code."""
    lines = inspect.cleandoc(doc or "").splitlines()
    out: list[str] = []
    para: list[str] = []

    def flush() -> None:
        if para:
            out.append(_prose(para) + "\n")
            para.clear()

    i = 0
    while i < len(lines):
        line = lines[i]
        section = _SECTION.match(line)
        if section or line.rstrip().endswith("::"):
            flush()
            body: list[str] = []
            i += 1
            while i < len(lines) and (not lines[i].strip() or lines[i].startswith(" ")):
                body.append(lines[i])
                i += 1
            block = textwrap.dedent("\n".join(body)).strip("\n")
            if not section or section.group(1).startswith("Example"):
                lead = line.rstrip()[:-1] if not section else ""
                if lead.strip(":"):
                    out.append(_prose([lead]) + "\n")
                out.append(f"```python\n{block}\n```\n")
                continue
            name = section.group(1)
            out.append(f"**{name}**\n")
            if name in ("Returns", "Yields", "Note", "Notes"):
                out.append(_prose(block.splitlines()) + "\n")
                continue
            items: list[list[str]] = []
            for row in block.splitlines():
                entry = _ENTRY.match(row)
                if entry and not row.startswith(" "):
                    items.append([f"`{entry.group(1)}`: ", entry.group(2)])
                elif items:
                    items[-1].append(row)
            out.append("\n".join(f"- {head}{_prose(rest)}" for head, *rest in items) + "\n")
            continue
        if not line.strip():
            flush()
        else:
            para.append(line)
        i += 1
    flush()
    return "\n".join(out)


def _annotation(annotation: Any) -> str:
    if annotation is inspect.Parameter.empty:
        return ""
    if isinstance(annotation, str):
        return annotation
    return inspect.formatannotation(annotation).replace("typing.", "")


def signature_text(name: str, func: Any, returns: bool = True) -> str:
    """`name(params) -> returns` with the annotations as written in the source."""
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return f"{name}(...)"
    params = []
    for param in sig.parameters.values():
        piece = param.name
        if param.kind is param.VAR_POSITIONAL:
            piece = "*" + piece
        elif param.kind is param.VAR_KEYWORD:
            piece = "**" + piece
        shown = _annotation(param.annotation)
        if shown:
            piece += f": {shown}"
        if param.default is not param.empty:
            default = param.default
            factory = repr(default) if not isinstance(default, type) else default.__name__
            piece += f" = {factory}" if shown else f"={factory}"
        params.append(piece)
    shown_returns = _annotation(sig.return_annotation) if returns else ""
    arrow = f" -> {shown_returns}" if shown_returns else ""
    one_line = f"{name}({', '.join(params)}){arrow}"
    if len(one_line) <= 100:
        return one_line
    inner = "".join(f"\n    {p}," for p in params)
    return f"{name}({inner}\n){arrow}"


def _attribute_docs(cls: type) -> dict[str, str]:
    """The docstrings written under class attributes (a string literal after the assignment)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for node, following in itertools.pairwise(body):
        target = node.target if isinstance(node, ast.AnnAssign) else None
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            target = node.targets[0]
        if (
            isinstance(target, ast.Name)
            and isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[target.id] = inspect.cleandoc(following.value.value)
    return docs


def _own_classes(cls: type) -> list[type]:
    """`cls` and its bases defined in abstractor, nearest first."""
    return [c for c in cls.__mro__ if c.__module__.startswith("abstractor")]


def _class_variables(cls: type) -> list[list[str]]:
    """Rows (name, type, value, description) of the public class attributes, bases' included.

    An attribute's type and description come from the nearest class that gives them, so a suite
    that only sets `kind = "backend"` shows the base's annotation and docstring.
    """
    owners = _own_classes(cls)
    docs = [_attribute_docs(owner) for owner in owners]
    annotations = [inspect.get_annotations(owner) for owner in owners]

    def nearest(found: list[dict[str, Any]], name: str) -> Any:
        return next((d[name] for d in found if name in d), None)

    rows, seen = [], set()
    fields = {f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else set()
    for owner, own in zip(owners, annotations, strict=True):
        for name in [*own, *(n for n in owner.__dict__ if n not in own)]:
            if name.startswith("_") or name in seen or name in fields:
                continue
            if name in owner.__dict__:
                value = owner.__dict__[name]
                if inspect.isfunction(value) or isinstance(value, (property, classmethod, staticmethod)):
                    continue
                shown = value.__name__ if isinstance(value, type) else repr(value)
                shown = shown if len(shown) <= 60 else ""  # a long default: the description says it
            elif re.search(rf"^\s*{name}:", inspect.getdoc(cls) or "", re.M):
                continue  # an instance attribute the docstring already describes
            else:
                shown = ""  # annotated only: set on the instance
            seen.add(name)
            annotation = nearest(annotations, name)
            note = " ".join((nearest(docs, name) or "").split())
            if owner is not cls:
                note = f"{note} (from `{owner.__name__}`)".strip()
            if shown:
                value_cell = code(shown)
            else:
                value_cell = "*see description*" if name in owner.__dict__ else "*set per instance*"
            rows.append([code(name), code(_annotation(annotation)) if annotation is not None else "",
                         value_cell, text(note)])  # fmt: skip
    return rows


def _members(cls: type) -> Iterator[tuple[str, Any, str]]:
    """Public methods and properties defined on `cls` itself: (name, function, kind)."""
    for name, value in cls.__dict__.items():
        if name.startswith("_"):
            continue
        if isinstance(value, property):
            yield name, value.fget, "property"
        elif isinstance(value, classmethod):
            yield name, value.__func__, "classmethod"
        elif isinstance(value, staticmethod):
            yield name, value.__func__, "staticmethod"
        elif inspect.isfunction(value):
            yield name, value, "method"


def _class_section(cls: type, import_from: str) -> str:
    out = [f"### {cls.__name__}\n"]
    bases = [b for b in cls.__bases__ if b is not object]
    kind = "abstract class" if inspect.isabstract(cls) else "class"
    if dataclasses.is_dataclass(cls):
        kind = "frozen dataclass" if cls.__dataclass_params__.frozen else "dataclass"  # type: ignore[attr-defined]
    based = ", ".join(f"`{b.__module__}.{b.__qualname__}`" for b in bases)
    out.append(
        f"`from {import_from} import {cls.__name__}`: {kind}" + (f", bases {based}" if based else "") + "\n"
    )
    out.append(f"```python\n{signature_text(cls.__name__, cls, returns=False)}\n```\n")
    out.append(doc_markdown(cls.__doc__))
    rows = _class_variables(cls)
    if rows:
        out.append("**Class variables**\n")
        out.append(table(["name", "type", "value", "description"], rows))
    for name, func, member in _members(cls):
        abstract = getattr(func, "__isabstractmethod__", False) or getattr(
            cls.__dict__.get(name), "__isabstractmethod__", False
        )
        tags = [t for t in (member if member != "method" else "", "abstract" if abstract else "") if t]
        out.append(f"#### {cls.__name__}.{name}\n")
        if member == "property":
            returns = _annotation(inspect.signature(func).return_annotation)
            sig = f"{name}: {returns}" if returns else name
        else:
            sig = "def " + signature_text(name, func)
        out.append(f"```python\n{sig}\n```\n")
        if tags:
            out.append(f"*{', '.join(tags)}*\n")
        doc = inspect.getdoc(func) if func.__doc__ is None else func.__doc__
        if doc:
            out.append(doc_markdown(doc))
    return "\n".join(out)


def _function_section(func: Any, import_from: str) -> str:
    out = [f"### {func.__name__}()\n", f"`from {import_from} import {func.__name__}`: function\n"]
    out.append(f"```python\ndef {signature_text(func.__name__, func)}\n```\n")
    out.append(doc_markdown(func.__doc__))
    return "\n".join(out)


def api_objects(module_name: str) -> list[Any]:
    """The public classes and functions a module offers: its `__all__`, else those defined in it."""
    module = importlib.import_module(module_name)
    names = getattr(module, "__all__", None) or [
        n for n, v in vars(module).items()
        if not n.startswith("_") and (inspect.isclass(v) or inspect.isfunction(v))
        and getattr(v, "__module__", None) == module_name
    ]  # fmt: skip
    objects = [getattr(module, n) for n in names]

    def where(obj: Any) -> tuple[str, int]:
        return inspect.getsourcefile(obj) or "", inspect.getsourcelines(obj)[1]

    return sorted(objects, key=where)  # in the order of the source


def api_page() -> str:
    out = [
        "# API reference\n",
        GENERATED_NOTE + "\n",
        "The Python API a plugin is written against, walked from the code with `inspect`: every "
        "public class and function of the modules below, with its import path, its constructor, its "
        "class variables, and its public methods and properties with their signatures and docstrings. "
        "Shapes are written `(num_envs, n_state)`-style: `num_envs` is the batch of a task or "
        "provider, `n` the envs being reset, `H` the warm-start history, `n_state` / `n_action` the "
        "widths of the spec's state and action channels. Values are in the units of the backend's "
        "signal catalog (SI). How the pieces are used, and in which order the framework calls them, "
        "is in [Writing plugins](../plugins.md).\n",
    ]
    for module_name in API_MODULES:
        module = importlib.import_module(module_name)
        out.append(f"## {module_name}\n")
        out.append(doc_markdown(module.__doc__))
        for obj in api_objects(module_name):
            if inspect.isclass(obj):
                out.append(_class_section(obj, module_name))
            else:
                out.append(_function_section(obj, module_name))
    return "\n".join(out)


# ---------------------------------------------------------------------------------------- the hooks

PAGES: dict[str, Callable[[], str]] = {
    "reference/spec.md": spec_page,
    "reference/cli.md": cli_page,
    "reference/plugins.md": plugins_page,
    "reference/errors.md": errors_page,
    "reference/api.md": api_page,
}


def on_files(files: Any, config: Any) -> Any:
    """Add the generated reference pages to the site's files."""
    from mkdocs.structure.files import File

    for uri, make in PAGES.items():
        files.append(File.generated(config, uri, content=make()))
    return files


def on_config(config: Any) -> Any:
    """Run from the repository root, so that the project imports from its checkout."""
    root = str(Path(config["config_file_path"]).resolve().parent)
    import sys

    if root not in sys.path:
        sys.path.insert(0, root)
    return config
