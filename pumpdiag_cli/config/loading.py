"""Loading a config: YAML (strict: no duplicate keys, no surprises), ``--set`` overrides,
validation with messages that name the field, and the resolved config written back.
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from pumpdiag_cli.config.base import MAX_CONFIG_BYTES, grid_problem
from pumpdiag_cli.config.schema import Config
from pumpdiag_cli.errors import ConfigError


def _format_loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(part) for part in loc) or "(top level)"


def format_validation_error(err: ValidationError, source: str) -> str:
    lines = [f"invalid configuration in {source}:"]
    for item in err.errors():
        msg = item["msg"]
        if item["type"] == "extra_forbidden":
            msg = "unknown key (misspelt?)"
        elif item["type"] == "missing":
            msg = "required key is missing"
        elif item["type"] == "value_error":
            msg = str(item.get("ctx", {}).get("error", msg))  # our own text, without "Value error, "
        elif item["type"].endswith(("_type", "_parsing")) and isinstance(item.get("input"), (str, int, float, bool)):
            msg = f"{msg} (got {item['input']!r})"
        if not item["loc"] and msg != item["msg"]:
            lines.append(f"  {msg}")  # a cross-field check: its message names the fields itself
        else:
            lines.append(f"  {_format_loc(item['loc'])}: {msg}")
    return "\n".join(lines)


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` (no python tags, ever) that refuses a repeated key instead of
    keeping the later value, and reads ``1e-3`` as a number as YAML 1.2 does (1.1 would
    make it a string)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    continue   # an unhashable key: the base constructor says so
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r} (also at line {first + 1}); YAML would silently "
                        "keep the later value", key_node.start_mark)
                seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def _load_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected dotted.key=value")
    key, _, raw = text.partition("=")
    parts = [p for p in key.strip().split(".")]
    if not key.strip() or any(not p for p in parts):
        raise ConfigError(f"--set {text!r}: the key must be dotted names, like filter.ukf_alpha")
    try:
        value = _load_yaml(raw) if raw.strip() else ""
    except yaml.constructor.ConstructorError as exc:
        raise ConfigError(f"--set {text!r}: refused: {_yaml_problem(exc)} (only plain YAML is read; "
                          "python tags are never executed)") from None
    except (yaml.YAMLError, ValueError, RecursionError) as exc:
        # safe_load raises a bare ValueError for an impossible date (2001-13-45) or a bad !!int/!!float
        raise ConfigError(f"--set {text!r}: the value is not valid YAML ({_yaml_problem(exc)})") from None
    return parts, value


def parse_value(text: str) -> Any:
    """One value as ``--set`` and the config file read it (this module's YAML reader: a
    repeated key refused, ``1e-2`` a number), which must be plain data: a date or another
    non-JSON type is refused. ValueError with the reason (to be prefixed with the value)."""
    try:
        value = _load_yaml(text)
    except yaml.constructor.ConstructorError as exc:
        raise ValueError(f"is refused: {_yaml_problem(exc)} (only plain YAML is read)") from None
    except (yaml.YAMLError, ValueError, RecursionError) as exc:
        raise ValueError(f"is not valid YAML ({_yaml_problem(exc)})") from None
    _check_plain(value)
    return value


def _check_plain(value: Any) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _check_plain(k)
            _check_plain(v)
    elif isinstance(value, list):
        for v in value:
            _check_plain(v)
    elif not (value is None or isinstance(value, (str, int, float, bool))):
        raise ValueError(f"is read as a {type(value).__name__}, not a number, text, list or mapping "
                         "(quote it if you mean text)")


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``dotted.key=value`` overrides (values parsed as YAML) to a raw config dict."""
    for text in overrides:
        parts, value = _parse_override(text)
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = {}
                node[part] = child
            if not isinstance(child, dict):
                raise ConfigError(f"--set {text!r}: {'.'.join(parts[:i + 1])} is not a section")
            node = child
        node[parts[-1]] = value
    return data


def _yaml_problem(exc: BaseException) -> str:
    problem = getattr(exc, "problem", None) or str(exc) or exc.__class__.__name__
    return str(problem).strip()


def _yaml_where(exc: BaseException) -> str:
    mark = getattr(exc, "problem_mark", None)
    return f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""


def parse_yaml(text: str, source: str) -> dict[str, Any]:
    """Parse YAML with ``safe_load`` only; a python tag or malformed YAML is a ConfigError."""
    try:
        data = _load_yaml(text)
    except yaml.constructor.ConstructorError as exc:
        problem = _yaml_problem(exc)
        if "tag" in problem:
            raise ConfigError(f"{source}: refused{_yaml_where(exc)}: {problem} (only plain YAML is read; "
                              "python tags are never executed)") from None
        raise ConfigError(f"{source}: not valid YAML{_yaml_where(exc)}: {problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML{_yaml_where(exc)}: {_yaml_problem(exc)}") from None
    except (ValueError, RecursionError) as exc:
        # safe_load raises a bare ValueError for an impossible date (2001-13-45) or a bad
        # !!int/!!float, and RecursionError for absurdly deep nesting
        raise ConfigError(f"{source}: not valid YAML: {exc.__class__.__name__}: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of sections, got {type(data).__name__}")
    return data


def validate(data: dict[str, Any], source: str) -> Config:
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def load_config(path: Path | None = None, overrides: list[str] | None = None) -> Config:
    """The configuration from ``path`` (or the built-in paper defaults) with overrides applied."""
    if path is None:
        data: dict[str, Any] = {}
        source = "the built-in defaults"
    else:
        path = Path(path)
        source = str(path)
        data = parse_yaml(_read_config_text(path), source)
    if not overrides:
        return validate(data, source)
    # Structural problems of an override (a key below a value) are found on the raw data.
    raw = apply_overrides(copy.deepcopy(data), overrides)
    try:
        base = validate(data, source)
    except ConfigError:   # the file alone is invalid: an override may be what fixes it
        return validate(raw, f"{source} with --set overrides")
    # An override changes one key of the resolved config (the defaults included), so
    # --set faults.S3.change.d_plungers=-0.5 keeps the rest of the catalogue.
    merged = apply_overrides(base.model_dump(mode="json"), overrides)
    return validate(merged, f"{source} with --set overrides")


def _read_config_text(path: Path) -> str:
    """The text of a config file, read with a size cap (so /dev/zero is refused, not read)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.__class__.__name__}") from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"config file {path} is larger than {MAX_CONFIG_BYTES // 1024} kB; a pumpdiag config is a "
                          "few kB of YAML (is it the right file?)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.__class__.__name__}") from None


def dump_config(config: Config) -> str:
    """The resolved configuration as YAML (what each run folder stores as config.yaml)."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False, allow_unicode=True)


def alpha_grid(start: float, stop: float, step: float) -> list[float]:
    """An inclusive α_p grid, rounded so that 0.90:1.00:0.005 gives exactly 21 clean values.

    ValueError (with :func:`grid_problem`'s reason) for a grid that is not finite or has
    more than :data:`MAX_ALPHA_POINTS` points, before anything is allocated.
    """
    problem = grid_problem(start, stop, step)
    if problem:
        raise ValueError(problem)
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    return [round(start + i * step, 10) for i in range(count)]
