"""The documentation's generated references are complete, checked against the code itself.

The generators (``docs/gen/reference.py``) are called as functions; mkdocs is not run, so
these tests stay fast and need no docs extra. What each test expects is read from the typer
app and the pydantic schema here, by a walk of their own (the click command, the JSON
schema), not from the generator's output.
"""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _generators():
    name = "pumpdiag_docs_reference"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / "docs" / "gen" / "reference.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def _sections(markdown: str) -> dict[str, str]:
    """Second-level heading line → the text below it, up to the next such heading."""
    parts = re.split(r"^(## .*)$", markdown, flags=re.M)
    return {parts[i]: parts[i + 1] for i in range(1, len(parts) - 1, 2)}


# ---------------------------------------------------------------- the CLI reference

def _click_commands(app):
    """(name, command) for the program and each of its subcommands, from typer's click command."""
    import inspect

    import typer

    if inspect.ismodule(app):        # `from pumpdiag_cli.cli import app` may give the module cli/app.py
        app = app.app

    group = typer.main.get_command(app)
    ctx = group.make_context("pumpdiag", [], resilient_parsing=True)
    return group, [(name, group.get_command(ctx, name)) for name in group.list_commands(ctx)]


def _option_names(command) -> list[str]:
    names = []
    for param in command.params:
        if getattr(param, "hidden", False):
            continue
        if getattr(param, "param_type_name", "option") == "argument":   # shown by its metavar, FILE
            names.append((getattr(param, "metavar", None) or param.name).upper())
            continue
        names += list(getattr(param, "opts", [])) + list(getattr(param, "secondary_opts", []))
    return names


def test_cli_reference_lists_every_command_and_every_option():
    from pumpdiag_cli.cli import app

    text = _generators().cli_reference()
    group, commands = _click_commands(app)
    assert len(commands) >= 8
    sections = _sections(text)
    for name, command in commands:
        heading = [h for h in sections if re.search(rf"`pumpdiag {re.escape(name)}`", h)]
        assert len(heading) == 1, f"no section for the command {name}"
        body = sections[heading[0]]
        first_line = (command.help or "").strip().splitlines()[0]
        assert first_line and first_line in body, f"{name}: its help is missing"
        for option in _option_names(command):
            assert f"`{option}`" in body, f"{name}: option {option} is missing"
    top = [h for h in sections if h.strip() == "## `pumpdiag`"]
    assert top and all(f"`{o}`" in sections[top[0]] for o in _option_names(group))


def test_cli_reference_shows_an_options_default_and_type():
    """The rows carry what the parameters say: an option with a default shows it, a choice
    shows its choices, a flag pair shows both spellings."""
    from pumpdiag_cli.cli import app

    text = _generators().cli_reference()
    _, commands = _click_commands(app)
    sections = _sections(text)
    for name, command in commands:
        body = next(b for h, b in sections.items() if f"`pumpdiag {name}`" in h)
        rows = {line.split("|")[1]: line for line in body.splitlines() if line.startswith("| `")}
        for param in command.params:
            if getattr(param, "param_type_name", "option") == "argument":   # a row of its own, FILE (argument)
                label = (getattr(param, "metavar", None) or param.name).upper()
                assert any(f"`{label}` (argument)" in k for k in rows), f"{name}: no row for {label}"
                continue
            row = next((r for k, r in rows.items() if f"`{param.opts[-1]}`" in k), None)
            assert row is not None, f"{name}: no row for {param.opts}"
            choices = getattr(getattr(param, "type", None), "choices", None)
            if choices:
                assert all(str(getattr(c, "value", c)) in row for c in choices)
            default = getattr(param, "default", None)
            if isinstance(default, (int, float, str)) and not isinstance(default, bool) and default != "":
                assert f"`{getattr(default, 'value', default)}`" in row, f"{name} {param.opts}: default {default!r}"


def test_cli_generator_follows_the_app_it_is_given():
    """A command or option added to the app appears without any change to the generator."""
    import typer

    toy = typer.Typer()

    @toy.command("frobnicate")
    def frobnicate(level: int = typer.Option(3, "--level", help="How much."),
                   loud: bool = typer.Option(False, "--loud/--soft", help="Volume.")):
        """Frobnicate the pump."""

    @toy.command("other")
    def other():
        """Something else."""

    text = _generators().cli_reference(toy, prog="toy")
    sections = _sections(text)
    frob = next(b for h, b in sections.items() if "`toy frobnicate`" in h)
    assert "Frobnicate the pump." in frob
    assert "`--level`" in frob and "`3`" in frob and "How much." in frob
    assert "`--loud`" in frob and "`--soft`" in frob
    assert any("`toy other`" in h for h in sections)


# ---------------------------------------------------------------- the config reference

def _schema_leaves(schema: dict) -> set[str]:
    """Every leaf key of a pydantic JSON schema as a dotted path; ``*`` for a map's key."""
    defs = schema.get("$defs", {})

    def resolve(node):
        while "$ref" in node:
            node = defs[node["$ref"].split("/")[-1]]
        return node

    def alternatives(node):
        node = resolve(node)
        for key in ("anyOf", "oneOf"):
            if key in node:
                return [a for alt in node[key] for a in alternatives(alt)]
        return [node]

    leaves: set[str] = set()

    def walk(node, path):
        objects = [a for a in alternatives(node) if a.get("properties")]
        maps = [a for a in alternatives(node) if isinstance(a.get("additionalProperties"), dict)
                and any(alt.get("properties") for alt in alternatives(a["additionalProperties"]))]
        if not objects and not maps:
            leaves.add(path)
            return
        for obj in objects:
            for key, sub in obj["properties"].items():
                walk(sub, f"{path}.{key}" if path else key)
        for mapping in maps:
            walk(mapping["additionalProperties"], f"{path}.*")

    walk(schema, "")
    return leaves


def test_config_reference_lists_every_leaf_key_of_the_schema():
    from pumpdiag_cli.config import Config

    text = _generators().config_reference()
    leaves = _schema_leaves(Config.model_json_schema())
    assert len(leaves) > 80 and "pump.speed_rpm" in leaves and "faults.*.change.d_stroke" in leaves
    keys = set(re.findall(r"^\| `([^`]+)` \|", text, flags=re.M))   # the first cell of each table row
    for leaf in sorted(leaves):
        pattern = re.compile("^" + r"\.".join("<[^>]+>" if p == "*" else re.escape(p) for p in leaf.split(".")) + "$")
        assert any(pattern.match(k) for k in keys), f"config key {leaf} is missing from the reference"


def test_config_reference_gives_defaults_units_and_the_codes_own_words():
    from pumpdiag_cli.config import Config

    gen = _generators()
    rows = {k.path: k for k in gen.config_keys()}
    defaults = Config()
    assert rows["pump.speed_rpm"].default == repr(defaults.pump.speed_rpm) and rows["pump.speed_rpm"].unit == "r/min"
    assert rows["pump.outlet_pressure_mpa"].unit == "MPa"
    assert rows["monte_carlo.seeds"].default == str(defaults.monte_carlo.seeds)
    # a meaning is the field's #: comment in the source, not a copy in the generator
    source = (Path(sys.modules[type(defaults.calibration).__module__].__file__)).read_text(encoding="utf-8")
    meaning = rows["calibration.min_steps"].meaning
    assert meaning and meaning.split()[0] in source
    assert "min_steps" not in Path(gen.__file__).read_text(encoding="utf-8")
    assert set(gen.missing_meanings()) == {p for p, k in rows.items() if not k.meaning}


def test_config_generator_follows_the_schema_it_is_given():
    """A key added to a schema appears with its description, unit and default, nested models,
    maps of models and unions of models included."""
    from typing import Literal

    from pydantic import BaseModel, Field

    class Inner(BaseModel):
        #: The depth, in the code's comment.
        depth_mm: float = 2.5

    class A(BaseModel):
        kind: Literal["a"] = "a"
        size: int = 1

    class B(BaseModel):
        kind: Literal["b"]
        width_deg: float = 3.0

    class Toy(BaseModel):
        """A toy schema."""

        rate_rpm: float = Field(10.0, description="How fast.")
        inner: Inner = Inner()
        things: dict[str, Inner] = {}
        shape: A | B = Field(A(), discriminator="kind")

    gen = _generators()
    text = gen.config_reference(Toy)
    rows = {k.path: k for k in gen.config_keys(Toy)}
    assert {"rate_rpm", "inner.depth_mm", "things.<key>.depth_mm", "shape.kind", "shape.size", "shape.width_deg"} <= set(rows)
    assert rows["rate_rpm"].meaning == "How fast." and rows["rate_rpm"].unit == "r/min" and rows["rate_rpm"].default == "10.0"
    assert rows["inner.depth_mm"].meaning == "The depth, in the code's comment." and rows["inner.depth_mm"].unit == "mm"
    assert "`shape.width_deg`" in text and "A toy schema." in text


# ---------------------------------------------------------------- the site and the README

def test_every_page_in_the_nav_exists_or_is_generated():
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    generated = {"reference/cli.md", "reference/config-keys.md"}
    assert generated <= set(re.findall(r'"(reference/[\w-]+\.md)"', (ROOT / "docs" / "gen" / "write_reference.py").read_text()))

    def pages(nav):
        for item in nav:
            value = next(iter(item.values())) if isinstance(item, dict) else item
            if isinstance(value, list):
                yield from pages(value)
            else:
                yield value

    listed = list(pages(config["nav"]))
    assert len(listed) == len(set(listed)) >= 20
    for page in listed:
        assert page in generated or (ROOT / "docs" / page).is_file(), f"nav names a missing page: {page}"
    assert "SPEC.md" in listed          # docs/SPEC.md stays where code and tests point to it


def test_readme_fits_on_a_few_screens_and_points_to_the_docs():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 200
    for command in ("pip install -e .", "pumpdiag reproduce", "python -m pytest -q", "mkdocs"):
        assert command in readme
    for link in re.findall(r"\]\((docs/[^)#]+)", readme):
        assert (ROOT / link).is_file(), f"README links to a missing file: {link}"


@pytest.mark.parametrize("page", sorted(p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")))
def test_pages_link_only_to_pages_that_exist(page):
    """Relative links between pages resolve (mkdocs --strict checks the same, slower)."""
    text = (ROOT / "docs" / page).read_text(encoding="utf-8")
    generated = {"reference/cli.md", "reference/config-keys.md"}
    for target in re.findall(r"\]\(([^)#:\s]+\.md)(?:#[^)]*)?\)", text):
        resolved = (ROOT / "docs" / page).parent.joinpath(target).resolve()
        relative = resolved.relative_to((ROOT / "docs").resolve()).as_posix() if resolved.is_relative_to((ROOT / "docs").resolve()) else None
        assert relative and (relative in generated or resolved.is_file()), f"{page} links to a missing page {target}"
