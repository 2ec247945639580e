"""The strict base model of every config section, safe names and grid checks.
"""

from __future__ import annotations

import math
import re
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

# Strict numbers: an int is a number, but YAML 1.1's ``yes``/``no`` (True/False) and a quoted
# string are not, so ``relative_sigma: yes`` is an error rather than 1.0.
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False, strict=True)]
Finite = Annotated[float, Field(allow_inf_nan=False, strict=True)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False, strict=True)]
Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False, strict=True)]
OpenProbability = Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False, strict=True)]

#: Largest config file read (a config is a few kB; /dev/zero or a log file is refused).
MAX_CONFIG_BYTES = 1 << 20
#: Most points an α_p grid may have (a step of 1e-4 over [0, 1]).
MAX_ALPHA_POINTS = 10_001
#: An efficiency, or an effective gain factor of a calibrated pump (SPEC §10).
Efficiency = Annotated[float, Field(gt=0, le=1.5, allow_inf_nan=False, strict=True)]
#: A tuple field read from a YAML list: strict mode would accept only a Python tuple, so the
#: container is lax while every element keeps the model's strictness.
LOOSE = Field(strict=False)
#: One number for every channel, or five: (N, M, p_i, p_o, q).
PerChannel = Positive | Annotated[tuple[Positive, Positive, Positive, Positive, Positive], LOOSE]

#: Names that become file names or table keys: letters, digits, '_', '-', '+' and '.'
#: but no path separators and no leading dot (so never '.' or '..').
SAFE_NAME = re.compile(r"^[A-Za-z0-9_+\-][A-Za-z0-9_+\-.]{0,63}$")


def check_safe_name(value: str, what: str = "name") -> str:
    """Return ``value`` if it is safe as a file-name component, else raise ValueError."""
    if not SAFE_NAME.match(value) or ".." in value:
        raise ValueError(
            f"{what} {value!r} is not allowed: use letters, digits, '_', '-', '+', '.', "
            "no path separators, no leading dot, at most 64 characters")
    return value


class Strict(BaseModel):
    """Every config section: unknown keys refused, frozen, and strict for every field (M3):
    a number is an int or a float, never YAML 1.1's ``yes``/``on`` (a bool) nor a quoted
    ``'300'``; a bool is only ``true``/``false``. A YAML int is still a valid float."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def unique_sorted(values: list[float], field: str) -> list[float]:
    if len(set(values)) != len(values):
        raise ValueError("values must be distinct")
    return sorted(values)


def no_duplicates(values: list, what: str) -> list:
    """``values`` if no entry repeats; a duplicate would run twice and count its seeds twice."""
    seen = set()
    for v in values:
        if v in seen:
            raise ValueError(f"{what} {v!r} is listed twice; each entry runs once per seed, so a duplicate "
                             "would count its seeds twice")
        seen.add(v)
    return values


def grid_problem(start: float, stop: float, step: float) -> str | None:
    """Why ``start:stop:step`` is not a usable α_p grid, or None."""
    if not all(math.isfinite(v) for v in (start, stop, step)):
        return f"start, stop and step must be finite numbers (got {start:g}:{stop:g}:{step:g})"
    if step <= 0:
        return f"the step must be positive (got {step:g})"
    if stop < start:
        return f"stop {stop:g} is below start {start:g}"
    points = (stop - start) / step + 1
    if points > MAX_ALPHA_POINTS:
        return (f"{points:.3g} grid points; at most {MAX_ALPHA_POINTS:,} (use a step of at least "
                f"{(stop - start) / (MAX_ALPHA_POINTS - 1):.3g})")
    return None


