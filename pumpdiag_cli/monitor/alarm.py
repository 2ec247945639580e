"""The alarm logic of :func:`diagnosis.verdict.held_states`, one step at a time.

:func:`held_states` needs a row's whole assessed sequence; a stream has one step of each row
at a time. :class:`AlarmState` carries what the next step depends on (the last n assessed
states, the normal steps in a row, whether an alarm is held and its value), so that
stepping through a sequence gives :func:`held_states` of it exactly (a test holds them
equal). Rows (pumps × methods) are vectorised; only the steps are walked.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

NORMAL = 0
UNKNOWN = -1


class AlarmState(NamedTuple):
    """The alarm logic of rows (...,) after some steps."""

    recent: np.ndarray      # (..., n) the last n assessed states (NORMAL before the first step)
    normal_run: np.ndarray  # (...,) normal steps in a row up to the last step
    alarmed: np.ndarray     # (...,) bool: an alarm is held
    value: np.ndarray       # (...,) the state held while alarmed (a fault, or UNKNOWN)


def initial_alarm(shape: tuple[int, ...], window: int) -> AlarmState:
    return AlarmState(np.zeros((*shape, window), dtype=np.int64), np.zeros(shape, dtype=np.int64),
                      np.zeros(shape, dtype=bool), np.zeros(shape, dtype=np.int64))


def step_held(state: AlarmState, assessed: np.ndarray, confirm: int, clear: int) -> tuple[AlarmState, np.ndarray]:
    """One step of k-of-n confirmation with hysteresis (see :func:`verdict.held_states`):
    the new state and the held state of this step, both of ``assessed``'s shape (...,)."""
    a = np.asarray(assessed, dtype=np.int64)
    recent = np.concatenate([state.recent[..., 1:], a[..., None]], axis=-1)
    own = (recent == a[..., None]).sum(axis=-1)
    abnormal = (recent != NORMAL).sum(axis=-1)
    normal_run = np.where(a == NORMAL, state.normal_run + 1, 0)
    off_normal = a != NORMAL
    confirmed = off_normal & (own >= confirm)
    raised = ~state.alarmed & off_normal & (abnormal >= confirm)
    cleared = state.alarmed & (normal_run >= clear)
    alarmed = (state.alarmed & ~cleared) | raised
    value = np.where(raised, np.where(confirmed, a, UNKNOWN), np.where(state.alarmed & confirmed, a, state.value))
    held = np.where(alarmed, value, NORMAL)
    return AlarmState(recent, normal_run, alarmed, value), held


def run_held(state: AlarmState, assessed: np.ndarray, confirm: int, window: int, clear: int
             ) -> tuple[AlarmState, np.ndarray]:
    """Step through ``assessed`` (..., steps): the state after the last step and the held
    states (..., steps). k = n = m = 1 (the paper) is the assessed state itself."""
    assessed = np.asarray(assessed, dtype=np.int64)
    steps = assessed.shape[-1]
    if confirm == window == clear == 1:
        if steps:
            a = assessed[..., -1]
            state = AlarmState(a[..., None].copy(), np.where(a == NORMAL, _normal_tail(state, assessed), 0),
                               a != NORMAL, np.where(a != NORMAL, a, state.value))
        return state, assessed.copy()
    held = np.empty_like(assessed)
    for k in range(steps):
        state, held[..., k] = step_held(state, assessed[..., k], confirm, clear)
    return state, held


def _normal_tail(state: AlarmState, assessed: np.ndarray) -> np.ndarray:
    """Normal steps in a row at the end of ``assessed``, counting on from ``state``."""
    steps = assessed.shape[-1]
    abnormal = assessed != NORMAL
    last = np.where(abnormal.any(axis=-1), steps - 1 - np.argmax(abnormal[..., ::-1], axis=-1), -1)
    return np.where(last >= 0, steps - 1 - last, state.normal_run + steps)
