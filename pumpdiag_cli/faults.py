"""The fault catalogue (SPEC §2, Table 2) and the ramp schedules θ(k)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .pump import THETA_FIELDS

if TYPE_CHECKING:
    from .config import Config, FaultChange, ScheduleConfig

NORMAL = "S0"


def theta_of(change: FaultChange) -> np.ndarray:
    """The θ vector (Δγ [rad], Δp_o [MPa], Δz, ΔS) of one parameter change, shape (4,)."""
    return np.array([
        math.radians(change.d_swash_angle_deg),
        change.d_outlet_pressure_mpa,
        change.d_plungers,
        change.d_stroke,
    ])


def combined_theta(config: Config, names: tuple[str, ...]) -> np.ndarray:
    """θ of a state that applies several catalogued changes at once (SPEC §8), shape (4,).

    Every component of θ is additive in Eq. 21, so a combined state is the sum of its parts.
    ``names`` are catalogue keys; the normal state "S0" contributes nothing.
    """
    theta = np.zeros(len(THETA_FIELDS))
    for name in names:
        if name != NORMAL:
            theta = theta + theta_of(config.faults[name].change)
    return theta


def single_fault_ramp(schedule: ScheduleConfig) -> np.ndarray:
    """The fault severity r(k) in [0, 1] of the single-fault schedule, shape (steps,).

    0 over the normal steps, then a linear ramp whose first step already carries 1/T of the
    fault and whose last step carries all of it, then 1 over the fault steps.
    """
    t = schedule.ramp_steps
    ramp = np.arange(1, t + 1) / t
    return np.concatenate([np.zeros(schedule.normal_steps), ramp, np.ones(schedule.fault_steps)])


def two_fault_ramps(schedule: ScheduleConfig) -> tuple[np.ndarray, np.ndarray]:
    """Severities (r₁(k), r₂(k)) of the two-fault schedule normal/ramp/hold/ramp/both (SPEC §2).

    With the paper's 100/200/100 this is 100/200/100/200/100 = 700 steps; the second ramp
    starts where the single-fault schedule would have ended.
    """
    first = single_fault_ramp(schedule)
    t = schedule.ramp_steps
    first = np.concatenate([first, np.ones(t + schedule.fault_steps)])
    second = np.concatenate([
        np.zeros(schedule.normal_steps + t + schedule.fault_steps),
        np.arange(1, t + 1) / t,
        np.ones(schedule.fault_steps),
    ])
    return first, second
