"""Units: the one place where pumpdiag converts between the units it reports and SI.

pumpdiag reports and stores speed in r/min, torque in N·m, pressures in MPa and flow in
L/min (SPEC §1). The pump equations are evaluated in SI inside :mod:`pumpdiag_cli.pump.model`
with the factors below; measurement files in other units are converted with
:func:`to_internal`.
"""

from __future__ import annotations

import math

import numpy as np

#: Measurement channels, in the order of the measurement vector y (SPEC §1).
CHANNELS: tuple[str, ...] = ("N", "M", "p_i", "p_o", "q")
#: State channels, the first three of y.
STATES: tuple[str, ...] = ("N", "M", "p_i")
#: The unit each channel is reported in.
INTERNAL_UNITS: dict[str, str] = {"N": "r/min", "M": "N·m", "p_i": "MPa", "p_o": "MPa", "q": "L/min"}

RPM_TO_REV_PER_S = 1.0 / 60.0
MPA_TO_PA = 1.0e6
M3S_TO_LMIN = 60_000.0
MM_TO_M = 1.0e-3

#: Factor that turns a value in the named unit into the internal unit of its quantity.
_PRESSURE = {"MPa": 1.0, "mpa": 1.0, "bar": 0.1, "kPa": 1.0e-3, "kpa": 1.0e-3, "Pa": 1.0e-6,
             "pa": 1.0e-6, "psi": 6.894757293168361e-3}
_FLOW = {"L/min": 1.0, "l/min": 1.0, "lpm": 1.0, "m3/s": M3S_TO_LMIN, "m^3/s": M3S_TO_LMIN,
         "m³/s": M3S_TO_LMIN, "L/s": 60.0, "l/s": 60.0, "gpm": 3.785411784}
_SPEED = {"r/min": 1.0, "rpm": 1.0, "rad/s": 60.0 / (2.0 * math.pi), "Hz": 60.0, "r/s": 60.0}
_TORQUE = {"N·m": 1.0, "N*m": 1.0, "Nm": 1.0, "N.m": 1.0, "kN·m": 1.0e3, "kNm": 1.0e3}
UNIT_FACTORS: dict[str, dict[str, float]] = {
    "N": _SPEED, "M": _TORQUE, "p_i": _PRESSURE, "p_o": _PRESSURE, "q": _FLOW,
}


class UnitError(ValueError):
    """A unit name pumpdiag does not know for that channel."""


def factor(channel: str, unit: str) -> float:
    """The factor that converts ``channel`` given in ``unit`` into its internal unit."""
    try:
        table = UNIT_FACTORS[channel]
    except KeyError:
        raise UnitError(f"unknown channel {channel!r}; channels are {', '.join(CHANNELS)}") from None
    try:
        return table[unit]
    except KeyError:
        known = ", ".join(sorted(set(table)))
        raise UnitError(f"unknown unit {unit!r} for channel {channel}; known: {known}") from None


def to_internal(values: np.ndarray, channel: str, unit: str) -> np.ndarray:
    """Convert ``values`` of ``channel`` from ``unit`` to the unit pumpdiag reports in."""
    return np.asarray(values, dtype=float) * factor(channel, unit)


def from_internal(values: np.ndarray, channel: str, unit: str) -> np.ndarray:
    """Convert ``values`` of ``channel`` from the internal unit to ``unit``."""
    return np.asarray(values, dtype=float) / factor(channel, unit)
