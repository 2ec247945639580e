"""Thresholds of the detectors for a target false-alarm rate: nominal (under the filters'
own noise model) or from a healthy recording. Pure: arrays in, numbers out.

A false alarm is a healthy step on which the detector alarms (as ``compare`` counts them),
so the target rate is 1/ARL₀ alarmed steps per step. A healthy recording of a few thousand
steps holds only a few alarms at ARL₀ = 1,000, and a plant's slow load wander makes the
detectors' inputs serially correlated and their tails heavier than the filters assume, so
each threshold comes from a model of what the recording holds:

* **CUSUM** and **χ²** (windowed NIS): a synthetic healthy series like the recording's
  (:func:`healthy_model`, :func:`synthetic`): each channel of the detector's input (the
  normalised residuals for the CUSUM, the whitened innovations for χ²) an autoregression
  fitted by Yule–Walker (Levinson–Durbin, order ≤ :data:`MAX_ORDER` by AIC), driven by the
  recording's own residual vectors resampled whole (so the channels' correlation and the
  tails stay the recording's). :data:`SIM_MULTIPLE` × ARL₀ synthetic steps, in replicates
  of :data:`SIM_STEPS` after a burn-in, from a generator keyed by the recording's content
  (the same recording, the same threshold). χ²'s h is the statistic's 1 − 1/ARL₀ quantile
  on them; the CUSUM (restarting after each alarm, as it runs) is run on them at a coarse
  then a fine grid of h, and h is where its alarmed steps per step cross 1/ARL₀
  (log-linear between grid points). Measured on four plants unlike the model
  (``benchmarks/bench_detectors_field.py``) this follows the serial correlation a run-length
  extrapolation from the recording's few alarms misses.
* **GLR** (mean, ramp): an exponential tail above the healthy statistic's 95 % quantile u
  (peaks over a threshold, mean excess β): h = u + β log(0.05 ARL₀). (The synthetic series
  did not make these better: their windows see correlations beyond the fitted orders.)
* Too short or flat a recording for the fit: the CUSUM falls back to Siegmund's
  approximation with each chart's own mean and standard deviation, the 10 charts' rates
  added; χ² to a scaled χ² c·χ²_k fitted by the statistic's mean and variance.
"""

from __future__ import annotations

import hashlib
import math
from typing import NamedTuple

import numpy as np

from pumpdiag_cli.diagnosis import detectors as det

#: Highest autoregressive order of a channel's model (chosen by AIC up to it).
MAX_ORDER = 40
#: Synthetic healthy steps per unit of ARL₀, their replicates' length, burn-in and chunk.
SIM_MULTIPLE = 250
SIM_STEPS = 2000
SIM_BURN = 500
SIM_CHUNK = 128
#: Cap on the synthetic steps (a very large ARL₀ gets fewer alarms at its target).
SIM_MAX_STEPS = 2_000_000
#: Fewest steps a channel's autoregression is fitted on; fewer: the closed-form fallbacks.
MIN_FIT_STEPS = 200
#: The CUSUM's coarse grid of h, and the fine grid's span around the coarse crossing.
CUSUM_COARSE = np.geomspace(0.5, 1000.0, 30)
CUSUM_FINE = np.geomspace(0.8, 1.25, 9)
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


class HealthyModel(NamedTuple):
    """Each channel of a detector's healthy input as an autoregression driven by the
    recording's residuals: x_k,c = mean_c + Σ_i coef_c,i (x_{k−i},c − mean_c) + e_k,c."""

    mean: np.ndarray                 # (channels,)
    coefs: tuple[np.ndarray, ...]    # per channel, its AR coefficients (order,)
    residuals: np.ndarray            # (steps − max order, channels): resampled whole rows

    def orders(self) -> str:
        return "/".join(str(len(a)) for a in self.coefs)


def _yule_walker(x: np.ndarray, max_order: int) -> np.ndarray:
    """AR coefficients of the demeaned series x (steps,) by Levinson–Durbin on its sample
    autocovariance, the order ≤ ``max_order`` with the least AIC, n log σ²_p + 2p."""
    n = len(x)
    xc = x - x.mean()
    spec = np.fft.rfft(xc, 2 * n)
    acov = np.fft.irfft(spec * np.conj(spec))[:max_order + 1] / n
    if acov[0] <= 0:
        return np.zeros(0)
    a, err = np.zeros(0), acov[0]
    best, best_ic = a, n * math.log(err)
    for p in range(1, max_order + 1):
        k = (acov[p] - a @ acov[p - 1:0:-1]) / err
        if not abs(k) < 1:
            break
        a, err = np.append(a - k * a[::-1], k), err * (1 - k * k)
        ic = n * math.log(err) + 2 * p
        if ic < best_ic:
            best, best_ic = a, ic
    return best


def healthy_model(x: np.ndarray, max_order: int = MAX_ORDER) -> HealthyModel:
    """The model of a detector's healthy input x (steps, channels); see :class:`HealthyModel`."""
    from scipy.signal import lfilter

    x = np.asarray(x, dtype=float)
    mean = x.mean(axis=0)
    coefs = tuple(_yule_walker(x[:, c], max_order) for c in range(x.shape[1]))
    p = max(len(a) for a in coefs)
    res = np.stack([lfilter(np.r_[1.0, -a], [1.0], x[:, c] - mean[c]) for c, a in enumerate(coefs)], axis=-1)
    return HealthyModel(mean, coefs, res[p:])


def synthetic(model: HealthyModel, rng: np.random.Generator, reps: int, steps: int, burn: int = SIM_BURN
              ) -> np.ndarray:
    """``reps`` healthy series of ``steps`` steps like the recording's (reps, steps, channels):
    resampled residual rows through each channel's autoregression, after ``burn`` steps."""
    from scipy.signal import lfilter

    e = model.residuals[rng.integers(0, len(model.residuals), (reps, steps + burn))]
    x = np.stack([lfilter([1.0], np.r_[1.0, -a], e[..., c], axis=1) for c, a in enumerate(model.coefs)], axis=-1)
    return x[:, burn:] + model.mean


def content_key(x: np.ndarray, *key: object) -> np.random.SeedSequence:
    """A SeedSequence keyed by the content of x and ``key`` (the same recording, the same draws)."""
    digest = hashlib.sha256(np.ascontiguousarray(x, dtype=float).tobytes())
    digest.update(repr(key).encode())
    return np.random.SeedSequence(int.from_bytes(digest.digest()[:16], "little"))


def _replicates(target_arl0: float) -> int:
    return max(1, math.ceil(min(SIM_MULTIPLE * target_arl0, SIM_MAX_STEPS) / SIM_STEPS))


def _simulated(x: np.ndarray, target_arl0: float, *key: object):
    """(model, its draws' key, replicates) for the synthetic healthy series of input x, or
    None when x is too short to fit."""
    if len(x) < MIN_FIT_STEPS:
        return None
    return healthy_model(x), content_key(x, target_arl0, *key), _replicates(target_arl0)


def chi2_fit(white: np.ndarray, window: int, target_arl0: float) -> ThresholdFit:
    """The whitened innovations on healthy steps (steps, 5) → the windowed NIS's threshold:
    the 1 − 1/ARL₀ quantile of the statistic on synthetic healthy series (module docstring)."""
    white = np.asarray(white, dtype=float)
    stat, _ = det.window_sum(det.nis(white[None]), window)
    stat = stat[0, window - 1:]
    sim = _simulated(white, target_arl0, "chi2", window)
    if sim is None:
        return _scaled_chi2(stat, target_arl0)
    model, key, reps = sim
    synth = np.concatenate([det.window_sum(det.nis(x), window)[0][:, window - 1:].ravel()
                            for x in _sim_chunks(model, key, reps)])
    h = float(np.quantile(synth, 1 - 1 / target_arl0))
    return ThresholdFit(h, f"1 − 1/ARL₀ quantile of the windowed NIS on {reps * SIM_STEPS:,} synthetic healthy steps "
                           f"(each channel AR({model.orders()}) by Yule–Walker, the recording's residuals resampled)",
                        float(np.mean(stat > h)))


def _scaled_chi2(stat: np.ndarray, target_arl0: float) -> ThresholdFit:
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


def cusum_fit(r: np.ndarray, drift: float, target_arl0: float) -> ThresholdFit:
    """Each channel's normalised residual on healthy steps (steps, channels) → the threshold
    of the two-sided CUSUM (charts ±r_c) for ARL₀, from synthetic healthy series."""
    r = np.asarray(r, dtype=float)
    charts = det.two_sided_charts(r[None])[0]
    sim = _simulated(r, target_arl0, "CUSUM", drift)
    if sim is None:
        return _siegmund_fit(charts, drift, target_arl0)
    model, key, reps = sim
    quarter = max(1, reps // 4)
    grid = CUSUM_COARSE
    coarse = _crossing(grid, _sim_rates(model, key, quarter, drift, grid), quarter * SIM_STEPS, target_arl0)
    grid = coarse * CUSUM_FINE
    h = _crossing(grid, _sim_rates(model, key, reps, drift, grid), reps * SIM_STEPS, target_arl0)
    return ThresholdFit(h, f"alarm rate of the CUSUM on {reps * SIM_STEPS:,} synthetic healthy steps (each channel "
                           f"AR({model.orders()}) by Yule–Walker, the recording's residuals resampled) equal to "
                           "1/ARL₀", _rate_at(charts, drift, h))


def _sim_chunks(model: HealthyModel, key: np.random.SeedSequence, reps: int):
    """The synthetic series of ``reps`` replicates, :data:`SIM_CHUNK` at a time (the same
    draws for the same ``key``)."""
    rng = np.random.default_rng(key)
    for i in range(0, reps, SIM_CHUNK):
        yield synthetic(model, rng, min(SIM_CHUNK, reps - i), SIM_STEPS)


def _sim_rates(model: HealthyModel, key: np.random.SeedSequence, reps: int, drift: float, grid: np.ndarray
               ) -> np.ndarray:
    """Alarmed steps per step of the two-sided CUSUM at each h of ``grid`` on ``reps``
    synthetic replicates."""
    alarms = sum(det.cusum(det.two_sided_charts(x), drift, grid)[0].sum(axis=(0, 2))
                 for x in _sim_chunks(model, key, reps))
    return np.asarray(alarms, dtype=float) / (reps * SIM_STEPS)


def _crossing(grid: np.ndarray, rate: np.ndarray, steps: int, target_arl0: float) -> float:
    """h where the alarm rate (falling with h) crosses 1/ARL₀, log-linear between the grid's
    points; a rate of 0 counts as half an alarm in ``steps``."""
    log_rate = np.log(np.maximum(rate, 0.5 / steps))
    goal = -math.log(target_arl0)
    i = int(np.argmax(log_rate <= goal)) if (log_rate <= goal).any() else len(grid) - 1
    i = min(max(i, 1), len(grid) - 1)
    (h0, h1), (y0, y1) = grid[i - 1:i + 1], log_rate[i - 1:i + 1]
    if y1 >= y0:
        return float(h1)
    return float(h0 + (goal - y0) * (h1 - h0) / (y1 - y0))


def _siegmund_fit(charts: np.ndarray, drift: float, target_arl0: float) -> ThresholdFit:
    x = charts - drift
    t = _siegmund_threshold(x.mean(axis=0), x.std(axis=0), target_arl0)
    return ThresholdFit(t, "Siegmund's ARL with each chart's healthy mean and standard deviation (too short a "
                           "recording for its synthetic series)", _rate_at(charts, drift, t))


def _rate_at(charts: np.ndarray, drift: float, h: float) -> float:
    alarms, _ = det.cusum(charts[None], drift, np.array([h]))
    return float(alarms.mean())
