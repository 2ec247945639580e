"""``sweep --param``: parsing a key's values, the keys a sweep point reads, and the grid of
points. Nothing heavy is imported here, so the command line refuses a bad ``--param`` at once.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from decimal import Decimal, InvalidOperation
from typing import Any, NamedTuple

from pumpdiag_cli.config import Config, apply_overrides, validate
from pumpdiag_cli.config.loading import parse_value
from pumpdiag_cli.errors import ConfigError, InputError

#: Most values one ``--param`` may list or span.
MAX_PARAM_VALUES = 1000

#: Keys (dotted prefixes) a sweep point reads: the pump, its faults and schedule, the noise,
#: the plant, the filters, the SVM it trains, the probability settings of the MM / SVM-MM
#: recursion and the root of the keyed noise streams (what ``sweep_chunk`` and the SVM use).
READ_KEYS = ("pump", "faults", "schedule", "noise", "plant", "filter", "svm", "diagnosis.alpha_p",
             "diagnosis.threshold", "diagnosis.floor", "diagnosis.feedback", "monte_carlo.base_seed")
#: Read only by the variants named: ``--calibrate`` calibrates each point, ``--matched``
#: sets R and the SVM's window from these.
VARIANT_KEYS = {"calibration": ("calibrated", None),
                "calibration.noise_inflation": ("calibrated", "matched"),
                "calibration.svm_sigma": ("calibrated", "matched")}
#: Why the other keys are never read by a point (its numbers would be the same at every value).
UNREAD = {
    "diagnosis.alarm": "a sweep scores Eq. 13's assessment, without the alarm logic",
    "diagnosis": "it holds the alarm logic, methods and detectors, which a sweep never reads; sweep "
                 "diagnosis.alpha_p, threshold, floor or feedback instead",
    "diagnosis.methods": "a sweep scores MM, the SVM and SVM-MM at each α_p, not diagnose --method's methods",
    "diagnosis.verdict_method": "a sweep writes no verdict line",
    "diagnosis.target_arl0": "a sweep runs no detector",
    "diagnosis.detectors": "a sweep runs no detector",
    "monte_carlo.seeds": "the seeds are --seeds",
    "monte_carlo": "its seeds are --seeds; sweep monte_carlo.base_seed instead",
    "scenarios": "the faults are --fault",
    "prognosis": "a sweep estimates no severity",
    "sweep": "the sweep's own seeds and chunks are --seeds and the plan, not a point",
    "compare": "it configures `pumpdiag compare`",
    "calibration": "only --calibrate (and, for noise_inflation and svm_sigma, --matched) reads it",
    "input_units": "a sweep simulates its data; no measurement file is read",
}


class Param(NamedTuple):
    key: str
    values: tuple[Any, ...]


def _problem(text: str, why: str) -> InputError:
    return InputError(f"--param {text!r}: {why}")


def _range(text: str, raw: str) -> list[Any]:
    """``start:stop:step``, inclusive, computed in decimal so that no value is rounded and a
    step that does not land on ``stop`` is refused (naming the last point it would reach)."""
    try:
        start, stop, step = (Decimal(v.strip()) for v in raw.split(":"))
    except InvalidOperation:
        raise _problem(text, "expected start:stop:step with numbers, like 14.7:15.3:0.1, or a comma list") from None
    if not all(v.is_finite() for v in (start, stop, step)):
        raise _problem(text, "start, stop and step must be finite numbers")
    if step <= 0:
        raise _problem(text, f"the step must be positive (got {step})")
    if stop < start:
        raise _problem(text, f"the range is inverted: stop {stop} is below start {start} (write {stop}:{start}:{step})")
    intervals = (stop - start) / step
    count = int(intervals) + 1
    if count > MAX_PARAM_VALUES:
        raise _problem(text, f"{count:,} values; at most {MAX_PARAM_VALUES:,}")
    if intervals != int(intervals):
        last = start + (count - 1) * step
        raise _problem(text, f"the step {step} does not divide {start}…{stop}: the grid would end at {last}, "
                             f"not {stop}; give a stop of {last} or {last + step}, or another step")
    values = [start + i * step for i in range(count)]
    integral = all(v == v.to_integral_value() for v in (start, stop, step)) and not any(
        ch in raw for ch in ".eE")
    return [int(v) for v in values] if integral else [float(v) for v in values]


def parse_param(text: str) -> Param:
    """``dotted.key=start:stop:step`` (inclusive), ``dotted.key=a,b,c`` or ``dotted.key=v``;
    each listed value is read by the config's own YAML reader (as ``--set`` reads one)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or not raw.strip() or any(not p for p in key.split(".")):
        raise InputError(f"--param {text!r}: expected dotted.key=start:stop:step or dotted.key=a,b,c")
    if raw.count(":") == 2 and not any(ch in raw for ch in "[{,"):
        values = _range(text, raw)
    else:
        values = []
        for part in _top_level_split(raw):
            if not part.strip():
                continue
            try:
                values.append(parse_value(part))
            except ValueError as exc:
                raise _problem(text, f"{part.strip()!r} {exc}") from None
    if not values:
        raise _problem(text, "no values")
    shown = [json.dumps(v, sort_keys=True, default=str) for v in values]
    repeated = sorted({s for s in shown if shown.count(s) > 1})
    if repeated:
        raise _problem(text, f"the value {repeated[0]} is listed twice; each point runs once")
    return Param(key, tuple(values))


def _top_level_split(text: str) -> list[str]:
    """Split at commas outside brackets, so ``[0.01,0.02,0.01,0.01,0.01],0.03`` is two values."""
    parts, depth, current = [], 0, ""
    for ch in text:
        depth += ch in "[{" and 1 or 0
        depth -= ch in "]}" and 1 or 0
        if ch == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += ch
    return parts + [current]


def _under(key: str, prefix: str) -> bool:
    return key == prefix or key.startswith(prefix + ".")


def check_keys(params: Sequence[Param], faults: Sequence[str], config: Config, variants: Sequence[str]) -> None:
    """Every ``--param`` key must be one a sweep point reads, or every point gives the same
    numbers (M15): InputError naming the key and why it is not read."""
    keys = [p.key for p in params]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise InputError(f"--param: {', '.join(twice)} given twice")
    unknown_faults = [f for f in faults if f in config.scenarios.unknown]
    for key in keys:
        if any(_under(key, p) for p in READ_KEYS):
            continue
        if any(_under(key, f"scenarios.unknown.{f}") for f in unknown_faults):
            continue   # the change of an unknown fault the sweep runs
        need = next((VARIANT_KEYS[p] for p in sorted(VARIANT_KEYS, key=len, reverse=True) if _under(key, p)), None)
        if need is not None and any(v in variants for v in need if v):
            continue
        why = next((UNREAD[p] for p in sorted(UNREAD, key=len, reverse=True) if _under(key, p)),
                   "it is not a key of the config")
        raise InputError(f"--param {key}: a sweep point never reads this key ({why}), so every point would give "
                         "the same numbers")


def method_alphas(config: Config) -> list[float]:
    """MM (α_p = 1), each configured SVM-MM, and the SVM alone (α_p = 0)."""
    return [1.0, *(a for a in config.diagnosis.alpha_p if a not in (0.0, 1.0)), 0.0]


def point_count(params: Sequence[Param]) -> int:
    """Points of the grid: the product of the parameters' numbers of values."""
    return math.prod(len(p.values) for p in params)


def grid(base: Config, params: Sequence[Param]) -> list[tuple[dict[str, Any], Config]]:
    """Every combination of the parameters' values (the first varies slowest), each as
    (values by key, validated config). A value the config refuses is an error naming it."""
    keys = [p.key for p in params]
    if len(set(keys)) < len(keys):
        raise InputError(f"--param: {', '.join(sorted({k for k in keys if keys.count(k) > 1}))} given twice")
    points = []
    base_data = base.model_dump(mode="json")
    for combo in itertools.product(*(p.values for p in params)):
        values = dict(zip(keys, combo))
        data = apply_overrides(json.loads(json.dumps(base_data)), [f"{k}={json.dumps(v)}" for k, v in values.items()])
        try:
            config = validate(data, "--param " + ", ".join(f"{k}={v}" for k, v in values.items()))
        except ConfigError as exc:
            raise InputError(str(exc)) from None
        points.append((values, config))
    return points
