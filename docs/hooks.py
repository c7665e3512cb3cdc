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
  provider, the segments, the contract suites): one mkdocstrings ``::: module`` block per module,
  which griffe renders with every public class, function and attribute, constructors, class
  variables, methods and properties, signatures and Google-style docstrings (the options are in
  `mkdocs.yml`, and `docs/griffe_extension.py` fills in what griffe's static reading leaves out).

Field paths use ``a.b`` for a nested field, ``a.*`` for the keys of a mapping that the spec author
names (regimes, context variables, derived outputs) and ``a[]`` for the items of a list.
"""

from __future__ import annotations

import inspect
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:  # the helpers beside this file
    sys.path.insert(0, HERE)
from reference_tables import (  # noqa: E402 (after the sys.path entry above)
    code,
    default_cell,
    first_paragraph,
    models_in,
    spec_fields,
    table,
    text,
    type_name,
)

GENERATED_NOTE = "*Generated from the code when the site is built; do not edit.*"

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
                     default_cell(field), text(field.description or "")])  # fmt: skip
    out.append(table(["field", "type", "default", "description"], rows))
    for name, field in top.model_fields.items():
        found = models_in(field.annotation)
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
                         default_cell(sub), text(sub.description or "")])  # fmt: skip
        out.append(table(["path", "type", "default", "description"], rows))
    return "\n".join(out)


# ------------------------------------------------------------------------------------------ CLI page


def _param_type(param: Any) -> str:
    descriptor = getattr(param, "type_descriptor", None)
    if descriptor is not None:
        annotation = descriptor.annotation
        if getattr(param, "is_flag", False):
            return "flag"
        name = type_name(annotation).replace("PosixPath", "path").replace("Path", "path")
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
        [code(name), text(type_name(f.annotation, list(f.metadata))), default_cell(f),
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
    "abstractor.contracts.mujoco_sim",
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


def api_page() -> str:
    """One `::: module` block per module, rendered by mkdocstrings (griffe; options in mkdocs.yml).

    The module headings are plain markdown, so their anchors (`#abstractortesting`) stay what the
    other pages link to; mkdocstrings renders the module's docstring and its public members.
    """
    out = [
        "# API reference\n",
        GENERATED_NOTE + "\n",
        "The Python API a plugin is written against, read from the code by "
        "[mkdocstrings](https://mkdocstrings.github.io/) (griffe, Google-style docstrings): every "
        "public class, function and attribute of the modules below, with its constructor, its class "
        "variables (inherited ones included), and its methods and properties with their signatures and "
        "docstrings. Import each object from the module whose section it is in. "
        "Shapes are written `(num_envs, n_state)`-style: `num_envs` is the batch of a task or "
        "provider, `n` the envs being reset, `H` the warm-start history, `n_state` / `n_action` the "
        "widths of the spec's state and action channels. Values are in the units of the backend's "
        "signal catalog (SI). How the pieces are used, and in which order the framework calls them, "
        "is in [Writing plugins](../plugins.md).\n",
    ]
    for module_name in API_MODULES:
        out.append(f"## {module_name}\n")
        out.append(f"::: {module_name}\n")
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
    if root not in sys.path:
        sys.path.insert(0, root)
    return config
