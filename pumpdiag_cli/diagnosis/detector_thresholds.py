"""Thresholds of the detectors for a target false-alarm rate: nominal (under the filters'
own noise model) or from the statistic on a healthy recording. Pure: arrays in, numbers out.

A false alarm is a healthy step on which the detector alarms (as ``compare`` counts them),
so the target rate is 1/ARL₀ alarmed steps per step. A healthy recording of a few thousand
steps holds only a few alarms at ARL₀ = 1,000, so each threshold is an extrapolation from
the statistic's distribution on the healthy steps:

* **χ²** (windowed NIS): a scaled χ² c·χ²_k fitted by its mean and variance on the healthy
  steps (k = 2 mean²/var, c = var/(2 mean); under the model c = 1, k = 5w), and its
  1 − 1/ARL₀ quantile.
* **GLR** (mean, ramp): an exponential tail above the healthy statistic's 95 % quantile u
  (peaks over a threshold, mean excess β): h = u + β log(0.05 ARL₀).
* **CUSUM**: its run lengths. The CUSUM (restarting after each alarm) runs over the healthy
  steps for a grid of h; where it alarms at least :data:`MIN_ALARMS` times with a mean run
  length of at least :data:`MIN_RUN` steps, log ARL(h) is close to linear in h (Siegmund:
  ARL grows as e^{2νh/σ²}), so a weighted line through log(steps/alarms) is extrapolated to
  ARL₀. Too few such points: Siegmund's approximation with each chart's own mean and
  standard deviation on the healthy steps, the 10 charts' rates added.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pumpdiag_cli.diagnosis import detectors as det

#: Fewest alarms, and shortest mean run length, of a grid point the CUSUM's fit uses.
MIN_ALARMS = 5
MIN_RUN = 30.0
#: The CUSUM's grid of h for the run-length fit.
CUSUM_GRID = np.round(np.arange(0.25, 40.0001, 0.25), 2)
#: Share of the healthy GLR statistic above the tail's start u.
TAIL_SHARE = 0.05


class ThresholdFit(NamedTuple):
    """A threshold and how it was found."""

    threshold: float
    how: str             # one line, for calibration.md
    healthy_rate: float  # alarmed steps per step on the healthy steps at this threshold


def nominal(method: str, target_arl0: float, *, window: int = 5, drift: float = 0.5, lags: int = 12,
            channels: int = 5) -> float:
    """The threshold for ARL₀ under the filters' noise model (scaled innovations N(0, I))."""
    from scipy.stats import chi2

    q = 1.0 / target_arl0
    if method == "chi2":
        return float(chi2.isf(q, channels * window))
    if method == "CUSUM":
        return _siegmund_threshold(np.full(2 * channels, -drift), np.ones(2 * channels), target_arl0)
    return float(chi2.isf(q / lags, channels))   # GLR: Bonferroni over the change ages


def _siegmund_threshold(mean: np.ndarray, sd: np.ndarray, target_arl0: float) -> float:
    """h with Σ_c 1/ARL_c(h) = 1/ARL₀, ARL_c by Siegmund for increments N(mean_c, sd_c²)."""
    def rate(h: float) -> float:
        return sum(1.0 / max(det.siegmund_arl(float(m), float(s), h), 1e-12) for m, s in zip(mean, sd))

    lo, hi = 0.0, 1.0
    while rate(hi) > 1.0 / target_arl0 and hi < 1e4:
        hi *= 2
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rate(mid) > 1.0 / target_arl0 else (lo, mid)
    return hi


def chi2_fit(stat: np.ndarray, target_arl0: float) -> ThresholdFit:
    """The windowed NIS on healthy steps (steps,) → threshold (see the module docstring)."""
    from scipy.stats import chi2

    mean, var = float(np.mean(stat)), float(np.var(stat))
    k, c = 2 * mean * mean / var, var / (2 * mean)
    h = c * float(chi2.isf(1.0 / target_arl0, k))
    return ThresholdFit(h, f"scaled χ² fitted to the healthy windowed NIS (mean {mean:.3g}, variance {var:.3g}: "
                           f"{c:.3g} × χ²_{k:.3g}), its 1 − 1/ARL₀ quantile", float(np.mean(stat > h)))


def tail_fit(stat: np.ndarray, target_arl0: float) -> ThresholdFit:
    """A GLR statistic on healthy steps (steps,) → threshold by an exponential tail."""
    u = float(np.quantile(stat, 1 - TAIL_SHARE))
    beta = float(np.mean(stat[stat > u] - u))
    h = u + beta * math.log(TAIL_SHARE * target_arl0)
    return ThresholdFit(h, f"exponential tail above the healthy statistic's 95 % quantile ({u:.3g}, mean excess "
                           f"{beta:.3g}), extrapolated to 1/ARL₀", float(np.mean(stat > h)))


def cusum_fit(charts: np.ndarray, drift: float, target_arl0: float) -> ThresholdFit:
    """The CUSUM's charts on healthy steps (steps, charts) → threshold from its run lengths."""
    n = len(charts)
    alarms, _ = det.cusum(charts[None], drift, CUSUM_GRID)
    count = alarms[0].sum(axis=-1).astype(float)                 # (grid,)
    run = np.where(count > 0, n / np.maximum(count, 1), np.inf)
    use = (count >= MIN_ALARMS) & (run >= MIN_RUN)
    if use.sum() >= 3:
        h, y, w = CUSUM_GRID[use], np.log(run[use]), count[use]
        slope, icept = np.polyfit(h, y, 1, w=np.sqrt(w))
        if slope > 0:
            t = (math.log(target_arl0) - icept) / slope
            rate = _rate_at(charts, drift, t)
            return ThresholdFit(float(t), f"run lengths of the CUSUM on the healthy steps at {int(use.sum())} values of "
                                          f"h ({h[0]:g}–{h[-1]:g}, {int(w.min())}–{int(w.max())} alarms each): "
                                          f"log ARL = {icept:.3g} + {slope:.3g} h, extrapolated to ARL₀", rate)
    x = charts - drift
    t = _siegmund_threshold(x.mean(axis=0), x.std(axis=0), target_arl0)
    return ThresholdFit(t, "Siegmund's ARL with each chart's healthy mean and standard deviation (too few "
                           "healthy alarms for a run-length fit)", _rate_at(charts, drift, t))


def _rate_at(charts: np.ndarray, drift: float, h: float) -> float:
    alarms, _ = det.cusum(charts[None], drift, np.array([h]))
    return float(alarms.mean())
