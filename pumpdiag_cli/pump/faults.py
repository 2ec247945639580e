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


def single_fault_ramp(schedule: ScheduleConfig) -> np.ndarray:
    """The fault severity r(k) of the single-fault schedule, shape (steps,), for a profile
    that is the same for every seed (a random walk draws one per seed:
    :class:`pumpdiag_cli.experiments.simulate.Walks`).

    0 over the normal steps, then the profile over the ramp (linear: the first step already
    carries 1/T of the fault and the last all of it), then the ramp's last value over the
    fault steps.
    """
    return held_ramp(schedule, profile_values(schedule.profile, schedule.ramp_steps))


def held_ramp(schedule: ScheduleConfig, values: np.ndarray, before: int | None = None) -> np.ndarray:
    """Profile ``values`` (..., T) of one ramp placed in a schedule: 0 over ``before`` steps
    (default the normal steps), the values, then their last value over the fault steps;
    shape (..., before + T + fault_steps)."""
    before = schedule.normal_steps if before is None else before
    lead = values.shape[:-1]
    return np.concatenate([np.zeros((*lead, before)), values,
                           np.broadcast_to(values[..., -1:], (*lead, schedule.fault_steps))], axis=-1)


def two_fault_ramps(schedule: ScheduleConfig) -> tuple[np.ndarray, np.ndarray]:
    """Severities (r₁(k), r₂(k)) of the two-fault schedule normal/ramp/hold/ramp/both (SPEC §2),
    for a profile that is the same for every seed (as :func:`single_fault_ramp`).

    With the paper's 100/200/100 this is 100/200/100/200/100 = 700 steps; the second ramp
    starts where the single-fault schedule would have ended. Both ramps follow the profile.
    """
    ramp = profile_values(schedule.profile, schedule.ramp_steps)
    return two_fault_schedule(schedule, ramp, ramp)


def two_fault_schedule(schedule: ScheduleConfig, first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`two_fault_ramps` of given profile values (..., T) of each ramp."""
    t = schedule.ramp_steps
    r1 = held_ramp(schedule, first)
    r1 = np.concatenate([r1, np.broadcast_to(r1[..., -1:], (*r1.shape[:-1], t + schedule.fault_steps))], axis=-1)
    r2 = held_ramp(schedule, second, schedule.normal_steps + t + schedule.fault_steps)
    return r1, r2
