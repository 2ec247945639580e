"""The fault catalogue (SPEC §2, Table 2) and the ramp schedules θ(k)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from pumpdiag_cli.pump.model import THETA_FIELDS

if TYPE_CHECKING:
    from pumpdiag_cli.config import Config, FaultChange, ScheduleConfig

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


def profile_values(profile, ramp_steps: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """Severity s at ramp steps 1…T of a profile (``schedule.profile``), shape (T,).

    Every profile starts from 0 before the ramp; all but the step reach s = 1 at its last
    step. Linear is the paper's ramp, bit for bit: s = k/T. The random walk needs ``rng``.
    """
    t = ramp_steps
    u = np.arange(1, t + 1) / t
    kind = profile.kind
    if kind == "linear":
        return u
    if kind == "exponential":
        return np.expm1(profile.rate * u) / math.expm1(profile.rate)
    if kind == "step":
        return np.where(u >= profile.at - 1e-12, profile.height, 0.0)
    if kind == "random_walk":
        if rng is None:
            raise ValueError("a random-walk profile needs a generator")
        increments = rng.gamma(profile.shape, 1.0, size=t)
        path = np.cumsum(increments)
        return path / path[-1]
    raise ValueError(f"unknown profile {kind!r}")


def single_fault_ramp(schedule: ScheduleConfig, rng: np.random.Generator | None = None) -> np.ndarray:
    """The fault severity r(k) of the single-fault schedule, shape (steps,).

    0 over the normal steps, then the profile over the ramp (linear: the first step already
    carries 1/T of the fault and the last all of it), then the ramp's last value over the
    fault steps.
    """
    ramp = profile_values(schedule.profile, schedule.ramp_steps, rng)
    return np.concatenate([np.zeros(schedule.normal_steps), ramp, np.full(schedule.fault_steps, ramp[-1])])


def two_fault_ramps(schedule: ScheduleConfig, rngs: tuple[np.random.Generator | None, np.random.Generator | None]
                    = (None, None)) -> tuple[np.ndarray, np.ndarray]:
    """Severities (r₁(k), r₂(k)) of the two-fault schedule normal/ramp/hold/ramp/both (SPEC §2).

    With the paper's 100/200/100 this is 100/200/100/200/100 = 700 steps; the second ramp
    starts where the single-fault schedule would have ended. Both ramps follow the profile.
    """
    first = single_fault_ramp(schedule, rngs[0])
    t = schedule.ramp_steps
    first = np.concatenate([first, np.full(t + schedule.fault_steps, first[-1])])
    ramp2 = profile_values(schedule.profile, t, rngs[1])
    second = np.concatenate([
        np.zeros(schedule.normal_steps + t + schedule.fault_steps),
        ramp2,
        np.full(schedule.fault_steps, ramp2[-1]),
    ])
    return first, second
