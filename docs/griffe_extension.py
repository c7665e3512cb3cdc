"""A griffe extension for the API reference (mkdocs.yml loads it for mkdocstrings' python handler).

griffe reads the code statically; this fills in what `inspect` gave the reference before:

- an attribute or method that a class redefines without a docstring (or an attribute without an
  annotation) takes them from the nearest base that has them: a contract suite that only sets
  ``kind = "backend"`` shows `PluginContract.kind`'s type, class-variable label and description;
- a pydantic model gets the keyword-only constructor of its fields (its bases' included), and a
  field's ``Field(description=...)`` becomes its docstring where it has none;
- the labels "abstract" (a class with abstract methods left) and "frozen" (a frozen dataclass);
- docstrings are Markdown: ``<`` outside code spans is escaped (``"failed: <reason>"`` would be an
  HTML tag) and an RST ``Example::`` becomes ``Example:`` (the indented block is a code block);
- an entry ``a, b: description`` of an ``Args:``/``Attributes:`` section becomes one entry per name
  (griffe would read ``b`` as the type of ``a,``), and an ``Attributes:`` entry naming no member
  and giving no type shows no type (griffe would show the previous entry's).
"""

from __future__ import annotations

import ast
import re
from typing import Any

import griffe

PYDANTIC_BASES = {"pydantic.BaseModel", "pydantic.main.BaseModel"}
FIELD_CALLS = {"pydantic.Field", "pydantic.fields.Field"}
_CODE_SPAN = re.compile(r"(`+)(?:.+?)\1", re.S)
_TAG_START = re.compile(r"<(?=[A-Za-z/!?])")
_SECTION = re.compile(r"^[A-Z][a-z]+(?: [a-z]+)?:$")
_SHARED_ENTRY = re.compile(r"^(\s+)(\w+(?:, \w+)+):(.*)$")


def _split_shared_entries(value: str) -> str:
    """``a, b: text`` entries of a docstring section as ``a: text`` and ``b: text``."""
    lines, out = value.split("\n"), []
    entry_indent: int | None = None
    i = 0
    while i < len(lines):
        line = lines[i]
        indent = len(line) - len(line.lstrip())
        if _SECTION.match(line):
            entry_indent = None
        elif line.strip() and indent == 0:
            entry_indent = -1  # prose: not in a section
        elif line.strip() and entry_indent is None:
            entry_indent = indent
        shared = _SHARED_ENTRY.match(line)
        if shared and indent == entry_indent:
            more = []
            while i + 1 < len(lines) and (
                not lines[i + 1].strip() or len(lines[i + 1]) - len(lines[i + 1].lstrip()) > indent
            ):
                i += 1
                more.append(lines[i])
            while more and not more[-1].strip():  # a blank line after the entry stays after the last copy
                more.pop()
                i -= 1
            for name in shared.group(2).split(", "):
                out += [f"{shared.group(1)}{name}:{shared.group(3)}", *more]
        else:
            out.append(line)
        i += 1
    return "\n".join(out)


def markdown_safe(value: str) -> str:
    """A docstring's text with ``<`` escaped outside code spans, ``Example::`` as ``Example:``."""
    pieces, last = [], 0
    for span in _CODE_SPAN.finditer(value):
        pieces += [_TAG_START.sub("&lt;", value[last : span.start()]), span.group(0)]
        last = span.end()
    pieces.append(_TAG_START.sub("&lt;", value[last:]))
    return _split_shared_entries(re.sub(r"(\w)::$", r"\1:", "".join(pieces), flags=re.M))


def _objects(obj: griffe.Module | griffe.Class) -> list[griffe.Object]:
    """`obj` and every module, class, function and attribute under it (aliases left out)."""
    found: list[griffe.Object] = [obj]
    for member in obj.members.values():
        if member.is_alias:
            continue
        if isinstance(member, griffe.Module | griffe.Class):
            found += _objects(member)
        else:
            found.append(member)  # type: ignore[arg-type]
    return found


def _mro(cls: griffe.Class) -> list[griffe.Class]:
    try:
        return cls.mro()
    except Exception:  # a base griffe cannot resolve (outside the package): no bases to read
        return []


def _is_class_variable(attr: griffe.Attribute) -> bool:
    return "class-attribute" in attr.labels and "instance-attribute" not in attr.labels


class ApiReference(griffe.Extension):
    """What the API reference needs on top of griffe's static reading (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        self.loader = loader
        objects = _objects(pkg)
        for obj in objects:
            if obj.docstring is not None:
                obj.docstring.value = markdown_safe(obj.docstring.value)
        classes = [obj for obj in objects if isinstance(obj, griffe.Class)]
        for cls in classes:
            self._inherit(cls)
            if _is_pydantic(cls) and "__init__" not in cls.members:
                self._pydantic_init(cls)
        for cls in classes:
            if _abstract(cls):
                cls.labels.add("abstract")
            if _frozen(cls):
                cls.labels.add("frozen")
            _untyped_attribute_entries(cls)

    def _docstring(self, value: str, parent: griffe.Object) -> griffe.Docstring:
        return griffe.Docstring(value, parent=parent, parser=self.loader.docstring_parser,
                                parser_options=self.loader.docstring_options)  # fmt: skip

    def _inherit(self, cls: griffe.Class) -> None:
        """Docstrings (and attribute annotations) of redefined members, from the nearest base."""
        bases = _mro(cls)
        for name, member in cls.members.items():
            if member.is_alias or not isinstance(member, griffe.Attribute | griffe.Function):
                continue
            for base in bases:
                found = base.members.get(name)
                if found is None or found.is_alias:
                    continue
                if member.docstring is None and found.docstring is not None:
                    member.docstring = self._docstring(found.docstring.value, member)
                if (
                    isinstance(member, griffe.Attribute)
                    and isinstance(found, griffe.Attribute)
                    and member.annotation is None
                    and found.annotation is not None
                ):
                    member.annotation = found.annotation
                    if _is_class_variable(found):  # a ClassVar set again in the subclass
                        member.labels.discard("instance-attribute")
                untyped = isinstance(member, griffe.Attribute) and member.annotation is None
                if member.docstring is not None and not untyped:
                    break

    def _pydantic_init(self, cls: griffe.Class) -> None:
        """The keyword-only constructor of a pydantic model's fields, bases' fields first."""
        parameters: dict[str, griffe.Parameter] = {}
        for owner in [*reversed(_mro(cls)), cls]:
            for name, attr in owner.members.items():
                if attr.is_alias or not isinstance(attr, griffe.Attribute) or attr.annotation is None:
                    continue
                if name.startswith("_") or _is_class_variable(attr):
                    continue  # private or ClassVar: not a field
                default, description = _field(attr)
                if description and attr.docstring is None:
                    attr.docstring = self._docstring(markdown_safe(description), attr)
                kind = griffe.ParameterKind.keyword_only
                parameters.pop(name, None)
                parameters[name] = griffe.Parameter(
                    name, annotation=attr.annotation, kind=kind, default=default
                )
        self_param = griffe.Parameter("self", kind=griffe.ParameterKind.positional_or_keyword)
        init = griffe.Function("__init__", lineno=0, endlineno=0, parent=cls, returns="None",
                               parameters=griffe.Parameters(self_param, *parameters.values()))  # fmt: skip
        cls.set_member("__init__", init)


def _is_pydantic(cls: griffe.Class) -> bool:
    return any(
        not isinstance(base, str) and base.canonical_path in PYDANTIC_BASES
        for owner in [cls, *_mro(cls)]
        for base in owner.bases
    )


def _literal(value: Any) -> Any:
    try:
        return ast.literal_eval(str(value))
    except (ValueError, SyntaxError):
        return None


def _field(attr: griffe.Attribute) -> tuple[str | griffe.Expr | None, str | None]:
    """A pydantic field's default (None: required) and its ``Field(description=...)``."""
    value = attr.value
    if not (isinstance(value, griffe.ExprCall) and value.canonical_path in FIELD_CALLS):
        return value, None
    default: str | griffe.Expr | None = None
    description = None
    for i, argument in enumerate(value.arguments):
        if isinstance(argument, griffe.ExprKeyword):
            if argument.name == "default":
                default = argument.value
            elif argument.name == "default_factory" and isinstance(argument.value, griffe.Expr):
                default = griffe.ExprCall(function=argument.value, arguments=[])
            elif argument.name == "description":
                description = _literal(argument.value)
        elif i == 0 and str(argument) != "...":
            default = argument
    return default, description if isinstance(description, str) else None


def _abstract(cls: griffe.Class) -> bool:
    try:
        members = cls.all_members.values()
        return any(
            isinstance(m, griffe.Function | griffe.Alias) and "abstractmethod" in m.labels for m in members
        )
    except Exception:  # an inherited member griffe cannot resolve
        return False


def _frozen(cls: griffe.Class) -> bool:
    for decorator in cls.decorators:
        value = decorator.value
        if isinstance(value, griffe.ExprCall) and value.canonical_path == "dataclasses.dataclass":
            return any(isinstance(a, griffe.ExprKeyword) and a.name == "frozen" and str(a.value) == "True"
                       for a in value.arguments)  # fmt: skip
    return False


def _untyped_attribute_entries(cls: griffe.Class) -> None:
    """No type for an ``Attributes:`` entry that gives none and names no member of `cls`."""
    if cls.docstring is None or "Attributes:" not in cls.docstring.value:
        return
    try:
        known = set(cls.all_members)
    except Exception:
        known = set(cls.members)
    for section in cls.docstring.parsed:  # parsed once here; mkdocstrings renders this parse
        if section.kind is not griffe.DocstringSectionKind.attributes:
            continue
        for item in section.value:
            typed = re.search(rf"^\s+{re.escape(item.name)} \(", cls.docstring.value, re.M)
            if item.name not in known and not typed:
                item.annotation = None
