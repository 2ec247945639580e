"""A recording's time column as the filters' Δt, in nominal steps (issue 25, Deliver 3).

The state models are random walks per nominal step (SPEC §3), so a step of Δt nominal
steps adds Δt · Q to the prediction covariance. One home for the diagnosis bank
(:mod:`pumpdiag_cli.filters.fastbank`) and the severity filter
(:mod:`pumpdiag_cli.prognosis.severity`): both take :func:`relative_dt`'s Δt and treat a
run whose every Δt is 1 to within :data:`REGULAR_DT` as regular (today's step filters).
"""

from __future__ import annotations

import numpy as np

#: |Δt − 1| up to this is regular sampling: ISO-8601 times as float seconds since 1970
#: carry ~2e-7 s of rounding, so a 1 s logger's steps differ from 1 by up to ~5e-7.
REGULAR_DT = 1e-6

#: The diagnosis bank's tolerance: a run whose every |Δt − 1| is at most this runs the
#: step bank (the shared path), as a logger's jitter of a few per cent should. Q is tiny
#: against R (0.1 % against 5 % of the nominal values by default), so Δt · Q moves the
#: probabilities by ~2e-5 at 1 % jitter and ~3e-4 at 10 % (``tests/test_bank_dt.py``),
#: while the per-row general path costs ~2.4 ms a step whatever the number of runs.
BANK_JITTER = 0.05


def relative_dt(time: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A recording's time column (runs, steps) as the filters' Δt: each step's Δt over the
    run's median Δt (the nominal step; the first step's is 1), and that median (runs,),
    the time unit per nominal step."""
    time = np.asarray(time, dtype=float)
    if time.shape[1] < 2:
        return np.ones_like(time), np.ones(len(time))
    diff = np.diff(time, axis=1)
    nominal = np.median(diff, axis=1)
    return np.concatenate([np.ones((len(time), 1)), diff / nominal[:, None]], axis=1), nominal


def irregular_rows(dt: np.ndarray | None, tolerance: float = REGULAR_DT) -> np.ndarray | None:
    """Which rows of ``dt`` (rows, steps) have a step whose Δt is not 1 (beyond
    ``tolerance``); None for ``dt`` None (steps: every row regular)."""
    if dt is None:
        return None
    return (np.abs(np.asarray(dt, dtype=float) - 1.0) > tolerance).any(axis=-1)


def bank_takes_dt(dt: np.ndarray | None) -> bool:
    """Whether the diagnosis bank runs ``dt`` for any row (a step beyond :data:`BANK_JITTER`)."""
    irregular = irregular_rows(dt, BANK_JITTER)
    return irregular is not None and bool(irregular.any())
