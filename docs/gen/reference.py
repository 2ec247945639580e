"""Generators of the documentation's reference pages: pure functions that return Markdown.

* :func:`cli_reference` walks the typer app (``pumpdiag_cli.cli.app``) through the click
  command typer builds from it: every command, its help and usage, every option with its
  type, default and help, as ``pumpdiag <command> --help`` would show them.
* :func:`config_reference` walks the pydantic schema (``pumpdiag_cli.config.Config``): every
  leaf key by its dotted path, with its type, unit, default and meaning.

Neither holds a copy of what it documents. A key's meaning is its field's ``description``,
else the ``#:`` comment written above the field in the model's source, else it is left
blank (and counted by :func:`missing_meanings`); each section shows its model's docstring.
A key's unit is ``json_schema_extra={"unit": …}`` if a field declares one, else it is read
from the key's name by the naming convention in :data:`UNIT_SUFFIXES`.

``docs/gen/write_reference.py`` writes the pages during ``mkdocs build`` (mkdocs-gen-files);
``tests/test_docs.py`` calls these functions directly, without mkdocs.
"""

from __future__ import annotations

import ast
import enum
import inspect
import json
import re
import textwrap
import types
import typing
from dataclasses import dataclass, field
from typing import Any

import yaml

# ---------------------------------------------------------------------------- shared helpers


def _cell(text: str) -> str:
    """Text that is safe inside one Markdown table cell."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _code(text: str) -> str:
    """``text`` as an inline code span, whatever backticks it holds."""
    text = str(text)
    fence = "``" if "`" in text else "`"
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}".replace("|", "\\|")


def _doc(obj: Any) -> str:
    """The object's docstring, dedented, Sphinx roles (``:mod:`x` ``) as plain code, or ''."""
    text = inspect.cleandoc(obj.__doc__) if obj.__doc__ else ""
    return re.sub(r":[a-z]+:`", "`", text)


def _number(value: Any) -> str:
    """A bound as written in the code: integers with thousands separators, floats short."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if isinstance(value, int):
        return f"{value:,}"
    return f"{value:,.0f}" if value.is_integer() and abs(value) >= 1000 else f"{value:g}"


# ---------------------------------------------------------------------------- the CLI


def _command(app: Any):
    import typer

    return typer.main.get_command(app)


def _record(param: Any, ctx: Any) -> tuple[str, str]:
    """(declaration, help) as ``--help`` prints them; ('', '') for a hidden parameter."""
    record = param.get_help_record(ctx) if hasattr(param, "get_help_record") else None
    return record if record else ("", "")


#: How ``--help``'s metavars read in the reference (choices such as ``a|b`` are kept as they are).
TYPE_WORDS = {"str": "text", "text": "text", "path": "path", "int": "integer", "int range": "integer",
              "integer": "integer", "float": "number", "float range": "number", "bool": "boolean"}


def _option_type(param: Any, declaration: str) -> str:
    if getattr(param, "is_flag", False):
        return "flag"
    match = re.search(r"<([^<>]*)>\s*$", declaration)         # '<int range>', '<a|b>', '<list[str]>'
    tail = declaration.split()[-1] if declaration.split() else ""
    text = match.group(1) if match else (tail if tail and not tail.startswith("-") else str(getattr(param, "type", "")))
    inner = re.fullmatch(r"(?:list|tuple)\[(.*)\]", text)      # a repeatable option: its item type
    if inner:
        text = inner.group(1)
    return TYPE_WORDS.get(text.lower(), text)


def _default_text(param: Any) -> str:
    default = getattr(param, "default", None)
    if callable(default):
        return "(computed)"
    if getattr(param, "is_flag", False) and getattr(param, "secondary_opts", None):
        return (param.opts if default else param.secondary_opts)[-1]
    if getattr(param, "is_flag", False):
        return "off" if not default else "on"
    if default is None or default == () or default == []:
        return "—"
    if isinstance(default, enum.Enum):
        default = default.value
    if isinstance(default, (list, tuple)):
        return ", ".join(str(d.value if isinstance(d, enum.Enum) else d) for d in default)
    return str(default)


def _notes(param: Any, help_text: str) -> str:
    """The bracketed notes ``--help`` adds after the help (ranges, 'required'), default left out."""
    own = getattr(param, "help", None) or ""
    extra = help_text[len(own):] if help_text.startswith(own) else ""
    notes = re.findall(r"\[([^\]]*)\]", extra)
    kept = []
    for note in notes:
        parts = [p.strip() for p in note.split(";") if not p.strip().startswith("default:")]
        kept.extend(p for p in parts if p)
    if getattr(param, "multiple", False) and "repeatable" not in own:
        kept.append("repeatable")
    if getattr(param, "envvar", None):
        kept.append(f"env: {param.envvar}")
    return "; ".join(kept)


def _options_table(command: Any, ctx: Any) -> list[str]:
    rows = ["| option | type | default | help |", "|---|---|---|---|"]
    for param in command.params:
        if getattr(param, "hidden", False):
            continue
        declaration, help_text = _record(param, ctx)
        if getattr(param, "param_type_name", "option") == "argument":
            name = (getattr(param, "metavar", None) or param.name).upper()
            rows.append(f"| {_code(name)} (argument) | {_cell(_option_type(param, declaration))} | "
                        f"{'required' if param.required else _cell(_default_text(param))} | "
                        f"{_cell(getattr(param, 'help', None) or '')} |")
            continue
        names = list(param.opts)
        if getattr(param, "secondary_opts", None):
            names.append(" / ".join(param.secondary_opts))
        opts = ", ".join(_code(n) for n in sorted(names, key=lambda n: n.startswith("--")))
        note = _notes(param, help_text)
        text = (getattr(param, "help", None) or "") + (f" *({note})*" if note else "")
        rows.append(f"| {opts} | {_cell(_option_type(param, declaration))} | "
                    f"{_code(_default_text(param)) if _default_text(param) != '—' else '—'} | {_cell(text)} |")
    return rows


def cli_reference(app: Any = None, prog: str = "pumpdiag") -> str:
    """The CLI reference page: the program's own options, then every command in order."""
    if app is None:
        from pumpdiag_cli.cli import app
    if inspect.ismodule(app):        # ``pumpdiag_cli.cli.app`` may name the module app.py of a cli package
        app = app.app
    group = _command(app)
    ctx = group.make_context(prog, [], resilient_parsing=True)
    lines = [
        "# Command-line reference",
        "",
        "Generated from the typer app (`pumpdiag_cli.cli.app`) when the site is built, so it "
        "lists exactly what `pumpdiag <command> --help` shows. Options shared by every command "
        "(`--config`, `--set`, `--out`, `--force`, `-q`, `-v`, `--json`) are described once more "
        "in [Run folders and conventions](conventions.md).",
        "",
        f"## `{prog}`",
        "",
        _cell(group.help or ""),
        "",
        "```text",
        group.get_usage(ctx).strip(),
        "```",
        "",
        *_options_table(group, ctx),
        "",
        "Commands: " + ", ".join(f"[`{n}`](#{prog}-{n})" for n in group.list_commands(ctx)) + ".",
        "",
    ]
    for name in group.list_commands(ctx):
        command = group.get_command(ctx, name)
        if command is None or getattr(command, "hidden", False):
            continue
        sub = command.make_context(name, [], parent=ctx, resilient_parsing=True)
        lines += [
            f"## `{prog} {name}` {{ #{prog}-{name} }}",
            "",
            textwrap.dedent(command.help or command.short_help or "").strip(),
            "",
            "```text",
            command.get_usage(sub).strip(),
            "```",
            "",
            *_options_table(command, sub),
            "",
        ]
    return "\n".join(lines).rstrip() + "\n"


# ---------------------------------------------------------------------------- the config schema

#: Units read from a key's name (its last part): the project's naming convention. A field's
#: ``json_schema_extra={"unit": ...}``, where given, wins.
UNIT_SUFFIXES: dict[str, str] = {
    "_mpa": "MPa",
    "_rpm": "r/min",
    "_mm": "mm",
    "_deg": "°",
    "_steps": "steps",
    "_seeds": "seeds",
    "_relative": "relative to nominal",
}
UNIT_PREFIXES: dict[str, str] = {"relative_": "relative to nominal"}


@dataclass
class Key:
    """One leaf of the schema."""

    path: str
    type: str
    unit: str
    default: str
    meaning: str
    variant: str = ""          # for a member of a union of models: which member


@dataclass
class Section:
    """A model reached at ``path``: its docstring and its leaf keys."""

    path: str
    model: type
    doc: str
    keys: list[Key] = field(default_factory=list)
    variant: str = ""


def _is_model(tp: Any) -> bool:
    from pydantic import BaseModel

    return inspect.isclass(tp) and issubclass(tp, BaseModel)


def _strip_annotated(tp: Any) -> tuple[Any, list]:
    metadata: list = []
    while typing.get_origin(tp) is typing.Annotated:
        args = typing.get_args(tp)
        tp, metadata = args[0], [*metadata, *args[1:]]
    return tp, metadata


def _union_members(tp: Any) -> list[Any]:
    tp, _ = _strip_annotated(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        out = []
        for arg in typing.get_args(tp):
            out.extend(_union_members(arg))
        return out
    return [tp]


def _constraints(metadata: list) -> str:
    parts = []
    symbols = {"gt": ">", "ge": "≥", "lt": "<", "le": "≤"}
    for item in metadata:
        for attr, symbol in symbols.items():
            value = getattr(item, attr, None)
            if value is not None and not callable(value):
                parts.append(f"{symbol} {_number(value)}")
        for attr, word in (("min_length", "at least {} item(s)"), ("max_length", "at most {} item(s)")):
            value = getattr(item, attr, None)
            if isinstance(value, int):
                parts.append(word.format(value))
        if getattr(item, "metadata", None):          # a nested FieldInfo (Field(...) inside Annotated)
            inner = _constraints(list(item.metadata))
            if inner:
                parts.append(inner)
    return ", ".join(dict.fromkeys(parts))


def _type_text(tp: Any, metadata: list | None = None) -> str:
    """A reader's name for a field type: 'number > 0', 'one of a, b', 'list of …'."""
    tp, inner = _strip_annotated(tp)
    metadata = [*(metadata or []), *inner]
    bounds = _constraints(metadata)
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in args if a is not type(None)]
        text = " or ".join(_type_text(a) for a in members)
        if len(members) < len(args):
            text += " or null"
    elif origin is typing.Literal:
        text = "one of " + ", ".join(_code(a) for a in args) if len(args) > 1 else _code(args[0])
    elif origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            text = f"list of {_type_text(args[0])}"
        elif args and all(a == args[0] for a in args):
            text = f"{len(args)} × {_type_text(args[0])}"
        else:
            text = "[" + ", ".join(_type_text(a) for a in args) + "]"
    elif origin in (list, set, frozenset):
        text = f"list of {_type_text(args[0])}" if args else "list"
    elif origin is dict:
        text = f"map {_type_text(args[0])} → {_type_text(args[1])}" if args else "map"
    elif tp is bool:
        text = "boolean"
    elif tp is float:
        text = "number"
    elif tp is int:
        text = "integer"
    elif tp is str:
        text = "text"
    elif tp is type(None):
        text = "null"
    elif _is_model(tp):
        text = tp.__name__
    else:
        text = getattr(tp, "__name__", str(tp))
    return f"{text} ({bounds})" if bounds else text


def _comments(model: type) -> dict[str, str]:
    """The ``#:`` comments written directly above each field in the model's class body."""
    try:
        source = textwrap.dedent(inspect.getsource(model))
    except (OSError, TypeError):
        return {}
    lines = source.splitlines()
    tree = ast.parse(source)
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    found = {}
    for node in body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            comment, row = [], node.lineno - 2
            while row >= 0 and lines[row].strip().startswith("#:"):
                comment.insert(0, lines[row].strip()[2:].strip())
                row -= 1
            if comment:
                found[node.target.id] = " ".join(comment)
    return found


def _meaning(model: type, name: str, info: Any) -> str:
    if info.description:
        return info.description
    for klass in model.__mro__:                      # a comment on an inherited field
        if _is_model(klass) and name in getattr(klass, "__annotations__", {}):
            text = _comments(klass).get(name)
            if text:
                return text
    return ""


def _unit(name: str, info: Any) -> str:
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    if "unit" in extra:
        return str(extra["unit"])
    for suffix, unit in UNIT_SUFFIXES.items():
        if name.endswith(suffix):
            return unit
    for prefix, unit in UNIT_PREFIXES.items():
        if name.startswith(prefix):
            return unit
    return ""


def _plain(value: Any) -> Any:
    from pydantic import BaseModel

    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


def _value_text(value: Any) -> str:
    value = _plain(value)
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return repr(value)
    return json.dumps(value, ensure_ascii=False) if not isinstance(value, str) else value


_MISSING = object()


def _field_default(info: Any) -> Any:
    from pydantic_core import PydanticUndefined

    if info.default_factory is not None:
        return info.default_factory()
    return _MISSING if info.default is PydanticUndefined else info.default


def _variant_name(model: type) -> str:
    kind = model.model_fields.get("kind")
    if kind is not None and typing.get_origin(kind.annotation) is typing.Literal:
        return f"kind: {typing.get_args(kind.annotation)[0]}"
    return model.__name__


def _walk(model: type, path: str, instance: Any, sections: list[Section], variant: str = "") -> None:
    """Add the section of ``model`` at ``path`` and those below it. ``instance`` is the default
    config's value there when it is a ``model`` (so a default set by a parent shows), else None."""
    section = Section(path=path, model=model, doc=_doc(model), variant=variant)
    sections.append(section)
    if not isinstance(instance, model):
        instance = None
    for name, info in model.model_fields.items():
        dotted = f"{path}.{name}" if path else name
        annotation = info.annotation
        members = [m for m in _union_members(annotation) if m is not type(None)]
        models = [m for m in members if _is_model(m)]
        below = getattr(instance, name, None) if instance is not None else None
        if models and len(models) == len(members):
            for member in models:
                _walk(member, dotted, below, sections, _variant_name(member) if len(models) > 1 else "")
            continue
        bare, _ = _strip_annotated(annotation)
        if typing.get_origin(bare) is dict:
            key_type, value_type = typing.get_args(bare)
            if _is_model(value_type):
                default = below if below is not None else _field_default(info)
                meaning = _meaning(model, name, info)
                text = f"`{dotted}` maps a key of your choice to a {value_type.__name__}." + (f" {meaning}" if meaning else "")
                if default is not _MISSING:
                    dumped = yaml.safe_dump({name: _plain(default)}, sort_keys=False, allow_unicode=True,
                                            default_flow_style=None).strip()
                    text += f" Default:\n\n```yaml\n{dumped}\n```"
                sub: list[Section] = []
                _walk(value_type, f"{dotted}.<key>", None, sub)
                sub[0].doc = text + ("\n\n" + sub[0].doc if sub[0].doc else "")
                sections.extend(sub)
                continue
        value = below if instance is not None else _MISSING
        if value is _MISSING:
            value = _field_default(info)
        section.keys.append(Key(
            path=dotted,
            type=_type_text(annotation, list(info.metadata)),
            unit=_unit(name, info),
            default="required" if value is _MISSING else _value_text(value),
            meaning=_meaning(model, name, info),
            variant=variant,
        ))


def config_sections(model: type | None = None) -> list[Section]:
    """Every model reached from ``model`` (default: the Config), in schema order."""
    if model is None:
        from pumpdiag_cli.config import Config as model
    try:
        root = model()
    except Exception:                 # a model with required fields has no default instance
        root = None
    sections: list[Section] = []
    _walk(model, "", root, sections)
    return [s for s in sections if s.path] + [s for s in sections if not s.path]   # top-level keys last


def config_keys(model: type | None = None) -> list[Key]:
    """Every leaf key of the schema, in schema order."""
    return [key for section in config_sections(model) for key in section.keys]


def missing_meanings(model: type | None = None) -> list[str]:
    """Dotted paths of the keys whose field has neither a description nor a ``#:`` comment."""
    return [key.path for key in config_keys(model) if not key.meaning]


def config_reference(model: type | None = None) -> str:
    """The config-key reference page: one table per section of the schema."""
    sections = config_sections(model)
    keys = [k for s in sections for k in s.keys]
    blank = sum(1 for k in keys if not k.meaning)
    lines = [
        "# Config keys",
        "",
        "Generated from the pydantic schema (`pumpdiag_cli.config.Config`) when the site is "
        f"built: {len(keys)} keys. Write them in the YAML of `--config` or change one with "
        "`--set dotted.key=value`; the rules the file follows are in "
        "[Configuration](configuration.md).",
        "",
        "*Type* gives the bounds the schema enforces; *unit* comes from the key's name "
        "(`_mpa` MPa, `_rpm` r/min, `_mm` mm, `_deg` degrees, `_steps` steps, `_relative` or "
        "`relative_…` relative to the nominal value); *meaning* is the field's own "
        "documentation in the code, and each section's text is its model's docstring. "
        f"{blank} of the {len(keys)} keys have no documentation of their own in the code yet "
        "(meaning \"—\"): their section's text, [SPEC](../SPEC.md) or the page that uses them "
        "explains them. `<key>` stands for a name you choose (a fault's or a scenario's key).",
        "",
    ]
    for section in sections:
        if not section.keys and not section.doc:
            continue
        heading = (f"## `{section.path}`" if section.path else "## Top-level keys") + (
            f" ({section.variant})" if section.variant else "")
        lines += [heading, ""]
        if section.doc:
            lines += [section.doc, ""]
        if not section.keys:
            continue
        lines += ["| key | type | unit | default | meaning |", "|---|---|---|---|---|"]
        for key in section.keys:
            lines.append(f"| {_code(key.path)} | {_cell(key.type)} | {_cell(key.unit) or '—'} | "
                         f"{_code(key.default) if key.default != 'required' else 'required'} | "
                         f"{_cell(key.meaning) or '—'} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
