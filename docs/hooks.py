"""MkDocs hooks: the reference pages, generated from the code at every build.

`mkdocs.yml` names this file under ``hooks:``. `on_files` adds four pages that exist only in the
built site, so they can never drift from the code:

- ``reference/spec.md``: every field of the `AbstractionSpec` pydantic models (path, type, default,
  description), walked from `abstractor.spec.models`.
- ``reference/cli.md``: every command of the typer app with its arguments and options.
- ``reference/plugins.md``: every built-in plugin of the registry with its params (and, for
  backends, the regime params and the signal catalog).
- ``reference/errors.md``: the error classes a user can meet, with their exit codes.

Field paths use ``a.b`` for a nested field, ``a.*`` for the keys of a mapping that the spec author
names (regimes, context variables, derived outputs) and ``a[]`` for the items of a list.
"""

from __future__ import annotations

import html
import inspect
import json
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
    from abstractor.spec.models import AbstractionSpec, PluginSection

    out = [
        "# Spec reference\n",
        GENERATED_NOTE + "\n",
        "Every field of an abstraction spec, from the pydantic models in `abstractor/spec/models.py`. "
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


# ---------------------------------------------------------------------------------------- the hooks

PAGES: dict[str, Callable[[], str]] = {
    "reference/spec.md": spec_page,
    "reference/cli.md": cli_page,
    "reference/plugins.md": plugins_page,
    "reference/errors.md": errors_page,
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
