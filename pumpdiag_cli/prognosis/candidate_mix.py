"""The forecast of several candidate faults at once (``prognosis.from_detection``): the
mixture of their RULs weighted by their weights, and the earliest any reaches its limit.
Shared by ``diagnose`` (:mod:`pumpdiag_cli.commands.candidates`, severity.csv's candidate and
``any`` rows) and the stream (:mod:`pumpdiag_cli.monitor.candidates`), so both give the same
numbers. Elementwise over the rows: a stream's few rows give what a file's many do.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pumpdiag_cli.prognosis.rul import Forecast, cdf_quantiles, rul_cdf

#: A candidate below this weight does not set the earliest RUL.
MIN_WEIGHT = 0.01
#: Forecasts beyond this many ramp lengths are "never" (∞).
HORIZON_RAMPS = 100.0


class Mixture(NamedTuple):
    weight: np.ndarray     # (E, faults) π_f, renormalised over the candidates present (NaN: no filter)
    mix: Forecast          # (E,) the mixture's RUL
    earliest: np.ndarray   # (E,) the earliest median RUL of a candidate with π_f ≥ MIN_WEIGHT


def candidate_mixture(m_s: np.ndarray, rate: np.ndarray, cov: np.ndarray, s_lo: np.ndarray, weight: np.ndarray,
                      median: np.ndarray, limits: np.ndarray, level: float, ramp_steps: int) -> Mixture:
    """Rows E × faults: each candidate filter's ŝ, ṡ, their covariance (E, faults, 2, 2), the
    lower end of ŝ's interval, its weight before renormalising (NaN: none) and its own median
    RUL. A fault whose severity is not above zero (its interval's lower end ≤ 0) is no
    candidate; the weights are renormalised over the others (over all, if none is); the
    mixture F(t) = Σ_f π_f F_f(t) (:func:`rul_cdf` of each) by bisection."""
    lim = np.asarray(limits, dtype=float)[None]
    finite = np.isfinite(m_s)
    present = finite & (s_lo > 0)
    present = np.where(present.any(axis=1, keepdims=True), present, finite)
    w = np.where(present, np.nan_to_num(weight), 0.0)                        # (E, faults)
    with np.errstate(invalid="ignore"):
        w = np.nan_to_num(w / w.sum(axis=1, keepdims=True))

    def cdf(t: np.ndarray) -> np.ndarray:
        f = rul_cdf(t[:, None], np.where(finite, m_s, 0.0), np.where(finite, rate, 0.0),
                    np.where(finite[..., None, None], cov, 1.0), lim)
        return (w * f).sum(axis=1)

    mix = cdf_quantiles(cdf, (len(m_s),), level, HORIZON_RAMPS * ramp_steps)
    med = np.where((w >= MIN_WEIGHT) & finite, median, np.inf)
    earliest = med.min(axis=1) if len(m_s) else med.reshape(0)
    return Mixture(np.where(finite, w, np.nan), mix, earliest)


def unconfirmed(own: np.ndarray, isolated: np.ndarray, confirm_weight: float) -> np.ndarray:
    """Where an isolation stands that the candidates' own filters contradict: the isolated
    fault's weight in ``own`` (…, faults; broadcast to ``isolated``'s shape) below
    ``confirm_weight`` (``prognosis.confirm_weight``). ``isolated``: the fault, −1 none."""
    iso = np.take_along_axis(np.broadcast_to(own, (*isolated.shape, own.shape[-1])),
                             np.maximum(isolated, 0)[..., None], axis=-1)[..., 0]
    return (isolated >= 0) & (iso < confirm_weight)


def combined_weights(diagnosis: np.ndarray, own: np.ndarray, how: str) -> np.ndarray:
    """The candidates' weights before renormalising, as ``prognosis.candidate_weights`` says
    (``how``): the diagnosis's probabilities (NaN: no candidate), each candidate filter's
    own weight ``own``, or their product."""
    if how == "diagnosis":
        return diagnosis
    return np.where(np.isnan(diagnosis), np.nan, own if how == "severity" else np.nan_to_num(diagnosis) * own)
