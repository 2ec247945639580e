"""Remaining useful life from the severity filter, and the prognostic metrics (beyond the paper).

The forecast extrapolates the severity filter's Gaussian posterior of (s, ṡ) linearly: the
severity t steps ahead is s + ṡ t, Gaussian with mean m_s + m_ṡ t and variance
P_ss + 2t P_sṡ + t² P_ṡṡ. The probability that the limit L is reached by then is

    F(t) = P(s + ṡ t ≥ L) = Φ((m_s + m_ṡ t − L) / √(P_ss + 2t P_sṡ + t² P_ṡṡ)),

and the RUL's p-quantile is the t where F(t) = p, the root of a quadratic (closed form, no
sampling). The uncertainty of ŝ and ṡ and their correlation therefore enter exactly at first
order; future process noise (the rate changing later) is not added, so the interval is that
of the current trend. F(∞) = Φ(m_ṡ/√P_ṡṡ) < p means "not reached at that probability": ∞.

Metrics follow Saxena et al., "Metrics for evaluating performance of prognostic techniques"
(PHM 2008): relative RUL error, prognostic horizon (the time before end of life from which
the median forecast stays within ±α·(EoL − onset) of the truth) and α–λ accuracy (at
t_λ = onset + λ (EoL − onset) the median forecast lies within (1 ± α) of the true RUL; the
probability the forecast puts in that cone is reported beside it).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.special import ndtr

from pumpdiag_cli.config import ChannelLimit, Config
from pumpdiag_cli.prognosis.severity import z_of
from pumpdiag_cli.pump.model import measure, measurement_model, nominal_measurement, operating_state
from pumpdiag_cli.units import CHANNELS

#: Largest severity a physical limit is searched over (×the catalogued change).
MAX_LIMIT_SEVERITY = 20.0


def limit_severity(config: Config, base_theta: np.ndarray, delta_theta: np.ndarray) -> float:
    """The severity s* at which the configured ``prognosis.limit`` is reached for a fault.

    A severity limit is itself. A channel limit is solved at the operating point: the
    smallest s ≥ 0 at which g_c(x₀, θ_base + s Δθ) differs from its nominal (no-fault) value
    by the relative or absolute change asked for; ∞ if the fault never moves the channel so
    far within :data:`MAX_LIMIT_SEVERITY` catalogued changes.
    """
    limit = config.prognosis.limit
    if not isinstance(limit, ChannelLimit):
        return float(limit.severity)
    c = CHANNELS.index(limit.channel)
    nominal = nominal_measurement(config.pump)[c]
    s = np.linspace(0.0, MAX_LIMIT_SEVERITY, 20_001)
    theta = np.asarray(base_theta)[None, :] + s[:, None] * np.asarray(delta_theta)[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        y = measure(operating_state(config.pump), theta, config.pump)
        model = measurement_model(theta, config.pump)
    # search only where the pump model still means something (positive flow and pressure gain)
    sound = np.isfinite(y).all(axis=1) & (model.flow_gain > 0) & (model.pressure_gain > 0)
    end = len(s) if sound.all() else int(np.argmin(sound))
    s, y = s[:end], y[:end]
    value = y[:, c]
    if limit.relative_change is not None:
        change, target = value / nominal - 1.0, limit.relative_change
    else:
        change, target = value - nominal, limit.absolute_change
    past = (change <= target) if target < 0 else (change >= target)
    past &= np.isfinite(change)
    if not len(s) or not past.any():
        return float("inf")
    i = int(np.argmax(past))
    if i == 0:
        return 0.0
    # linear interpolation between the grid points around the crossing
    c0, c1 = change[i - 1], change[i]
    return float(s[i - 1] + (target - c0) / (c1 - c0) * (s[i] - s[i - 1]))


def _quantile(mean_s, rate, cov, limit, z: float) -> np.ndarray:
    """The t ≥ 0 with (m_s + m_ṡ t − L)/σ(t) = z, first crossing; 0 if already past, ∞ if never."""
    b = mean_s - limit
    a = rate
    C, B, A = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        g0 = b / np.sqrt(C)
        g_inf = np.where(A > 0, a / np.sqrt(A), np.sign(a) * np.inf)
        if z == 0.0:
            t = np.where(a > 0, -b / a, np.inf)
        else:
            qa = a * a - z * z * A
            qb = a * b - z * z * B
            qc = b * b - z * z * C
            disc2 = qb * qb - qa * qc
            disc = np.sqrt(np.maximum(disc2, 0.0))
            r1 = (-qb - disc) / qa
            r2 = (-qb + disc) / qa
            lin = -qc / (2.0 * qb)               # qa ≈ 0: the equation is linear
            small = np.abs(qa) < 1e-300
            r1 = np.where(small, lin, r1)
            r2 = np.where(small, lin, r2)
            roots = np.stack([r1, r2], axis=-1)
            valid = (roots >= 0) & np.isfinite(roots) & ((b[..., None] + a[..., None] * roots) * z >= 0)
            valid &= ((disc2 >= 0) | small)[..., None]
            t = np.where(valid, roots, np.inf).min(axis=-1)
    t = np.where(g0 >= z, 0.0, t)
    t = np.where((g0 < z) & (g_inf <= z) & ~np.isfinite(t), np.inf, t)
    return np.where(np.isnan(mean_s), np.nan, t)


def rul_cdf(t: np.ndarray, mean_s, rate, cov, limit) -> np.ndarray:
    """F(t) = P(s + ṡ t ≥ L) under the (s, ṡ) Gaussian; ``t`` broadcasts against the rest."""
    var = cov[..., 0, 0] + 2.0 * t * cov[..., 0, 1] + t * t * cov[..., 1, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return ndtr((mean_s + rate * t - limit) / np.sqrt(np.maximum(var, 1e-300)))


class Forecast(NamedTuple):
    """RUL in steps: median and the central interval; NaN where no estimate; ∞ = never."""

    median: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def forecast(mean_s: np.ndarray, rate: np.ndarray, cov: np.ndarray, limit: float | np.ndarray,
             level: float) -> Forecast:
    """The RUL quantiles of the linear extrapolation (module docstring) for every (row, step)."""
    limit = np.broadcast_to(np.asarray(limit, dtype=float), np.shape(mean_s))
    never = ~np.isfinite(limit)
    lim = np.where(never, 0.0, limit)
    z = z_of(0.5 + level / 2.0)
    out = [_quantile(mean_s, rate, cov, lim, q) for q in (0.0, -z, z)]
    out = [np.where(never & ~np.isnan(mean_s), np.inf, o) for o in out]
    return Forecast(*out)


def cdf_quantiles(cdf, shape: tuple[int, ...], level: float, t_max: float, iterations: int = 60) -> Forecast:
    """RUL median and central ``level`` interval of any distribution given by its CDF
    ``cdf(t)`` (t and the result of ``shape``): the t with F(t) = p by bisection on
    [0, ``t_max``] for every element at once; 0 where F(0) ≥ p (already reached), ∞ where
    F(t_max) < p (not within it). F must be non-decreasing in t (a mixture of
    :func:`rul_cdf`-like terms is, to the accuracy that matters here)."""
    z = z_of(0.5 + level / 2.0)
    f0 = cdf(np.zeros(shape))
    f_end = cdf(np.full(shape, float(t_max)))
    out = []
    for p in (0.5, float(ndtr(-z)), float(ndtr(z))):
        lo, hi = np.zeros(shape), np.full(shape, float(t_max))
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            reached = cdf(mid) >= p
            hi = np.where(reached, mid, hi)
            lo = np.where(reached, lo, mid)
        out.append(np.where(f0 >= p, 0.0, np.where(f_end < p, np.inf, hi)))
    return Forecast(*out)


def true_end_of_life(severity: np.ndarray, limit: float, start: int = 0) -> int:
    """First step ≥ ``start`` at which the true severity reaches the limit, −1 if never."""
    hit = np.flatnonzero(severity[start:] >= limit - 1e-12)
    return int(hit[0]) + start if len(hit) else -1


def true_end_of_life_rows(true_severity: np.ndarray, limit: float, start: int = 0) -> np.ndarray:
    """:func:`true_end_of_life` of every row of ``true_severity`` (rows, steps) at once: (rows,)."""
    hit = true_severity[:, start:] >= limit - 1e-12
    return np.where(hit.any(axis=1), np.argmax(hit, axis=1) + start, -1)


def true_rul_rows(true_severity: np.ndarray, limit: float, onset: np.ndarray) -> np.ndarray:
    """The true RUL (steps to the true end of life, from onset on; NaN elsewhere) of every run at once: ``true_severity`` (runs, steps), ``onset`` (runs,)."""
    k = np.arange(true_severity.shape[1])
    after = k[None, :] >= onset[:, None]
    hit = (true_severity >= limit - 1e-12) & after
    eol = np.where(hit.any(axis=1), np.argmax(hit, axis=1), -1)[:, None]
    return np.where((eol >= 0) & (k[None, :] <= eol) & after, eol - k[None, :], np.nan).astype(float)


#: Fractions of the ramp at which the RUL's relative error is reported.
RUL_FRACTIONS = (0.25, 0.50, 0.75)


def prognosis_metrics(config: Config, est: dict[str, np.ndarray], fc: Forecast, cov: np.ndarray, valid: np.ndarray,
                      true_severity: np.ndarray, onset: int, ramp_steps: int, limit: float) -> dict[str, np.ndarray]:
    """Per-row metrics (rows = seeds of one fault and method).

    ``est`` holds s, s_lo, s_hi (rows, steps); ``valid`` (rows, steps) marks the steps on
    which the method reports this fault (from its isolation on); ``true_severity`` (steps,), or
    (rows, steps) when every row has a severity path of its own (a random walk).
    Returns arrays of shape (rows,), NaN where not available:

    * ``severity_rmse``, ``coverage``: over the valid steps (``covered_steps`` of the
      ``valid_steps`` lie inside the interval: what a pooled coverage sums);
    * ``rul_error_25`` … : |RUL̂ − RUL|/RUL at 25/50/75 % of the ramp (the step where the
      linear ramp has that severity), if the method reports the fault then;
    * ``horizon``: prognostic horizon in steps (EoL − first step from which the median RUL
      stays within ±α (EoL − onset) of the truth, on every step up to EoL);
    * ``alpha_lambda``: 1 if at t_λ the median RUL lies within (1 ± α) RUL (Saxena et al.
      2008's point-prediction test), else 0; ``cone_mass``: the forecast's probability
      within that cone (the probabilistic variant passes when it is ≥ β = 0.5).
    """
    p = config.prognosis
    rows, steps = est["s"].shape
    err = np.where(valid, est["s"] - true_severity, np.nan)
    n_valid = valid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse = np.sqrt(np.nansum(err * err, axis=1) / n_valid)
        inside = (est["s_lo"] <= true_severity) & (true_severity <= est["s_hi"])
        covered = (inside & valid).sum(axis=1)
        coverage = covered / n_valid
    rmse = np.where(n_valid > 0, rmse, np.nan)
    coverage = np.where(n_valid > 0, coverage, np.nan)
    out = {"valid_steps": n_valid.astype(float), "covered_steps": covered.astype(float), "severity_rmse": rmse,
           "coverage": coverage}
    truth = np.broadcast_to(np.asarray(true_severity, dtype=float), (rows, steps))
    eol = true_end_of_life_rows(truth, limit, onset)            # (rows,): a path of its own per row
    k = np.arange(steps)
    true_rul = np.where((eol[:, None] >= 0) & (k[None, :] <= eol[:, None]), eol[:, None] - k[None, :],
                        np.nan).astype(float)
    for f in RUL_FRACTIONS:
        kf = onset + int(round(f * ramp_steps)) - 1
        if kf >= steps:
            out[f"rul_error_{int(f * 100)}"] = np.full(rows, np.nan)
            continue
        with np.errstate(invalid="ignore"):
            rel = np.abs(fc.median[:, kf] - true_rul[:, kf]) / true_rul[:, kf]
        out[f"rul_error_{int(f * 100)}"] = np.where(valid[:, kf] & (eol >= 0) & (kf < eol), rel, np.nan)
    scored = (eol >= 0) & (eol > onset)
    if not scored.any():
        out.update(horizon=np.full(rows, np.nan), alpha_lambda=np.full(rows, np.nan), cone_mass=np.full(rows, np.nan))
        return out
    life = eol - onset
    window = (k[None, :] >= onset) & (k[None, :] < eol[:, None])
    with np.errstate(invalid="ignore"):
        good = valid & (np.abs(fc.median - true_rul) <= p.alpha * life[:, None])
    # first step from which every step up to EoL is good: scan from the end
    bad_after = np.flip(np.logical_or.accumulate(np.flip(window & ~good, axis=1), axis=1), axis=1)
    stays = ~bad_after & window
    first = np.where(stays.any(axis=1), np.argmax(stays, axis=1), -1)
    out["horizon"] = np.where(scored & (first >= 0), eol - first, np.nan).astype(float)
    k_lam = np.where(scored, onset + np.round(p.lam * life).astype(int), onset)
    at = np.arange(rows), k_lam
    r = true_rul[at]
    with np.errstate(invalid="ignore"):
        mass = rul_cdf((1 + p.alpha) * r, est["s"][at], est["rate"][at], cov[at], limit) \
            - rul_cdf((1 - p.alpha) * r, est["s"][at], est["rate"][at], cov[at], limit)
        hit = np.abs(fc.median[at] - r) <= p.alpha * r
    mass = np.maximum(mass, 0.0)
    ok = valid[at] & scored
    out["cone_mass"] = np.where(ok, mass, np.nan)
    out["alpha_lambda"] = np.where(ok, hit.astype(float), np.nan)
    return out


def pooled_coverage(valid_steps: np.ndarray, covered_steps: np.ndarray) -> float:
    """The coverage of an interval: the share of all seeds × steps (those each seed is
    scored on) whose interval holds the truth, NaN if there are none.

    This estimates P(truth inside the interval), the coverage an interval is calibrated
    for. The median of the per-seed shares does not: over a window of a few dozen steps
    the estimation error varies slowly, so a seed's share is near 0 or 1 far more often
    than a binomial one, and its median leans to the side of the mass at 1 (for an
    exactly calibrated 90 % interval on an AR(1) error with lag-1 correlation 0.95 and 70
    steps, the per-seed median is about 0.94; a test shows it).
    """
    total = float(np.sum(valid_steps))
    return float(np.sum(covered_steps)) / total if total > 0 else float("nan")


def current_fault(index: np.ndarray) -> np.ndarray:
    """The fault a method reports at each step from its assessed state (Eq. 13 indices).

    ``index`` (..., steps): −1 = unknown, 0 = the set's normal state, ≥ 1 a fault. A fault
    is reported from the step it is assessed and held while the state is "unknown"; the
    normal state ends it. Returns the fault index or −1 (nothing reported).
    """
    definite = index >= 0
    k = np.arange(index.shape[-1])
    last = np.maximum.accumulate(np.where(definite, k, -1), axis=-1)
    held = np.take_along_axis(index, np.maximum(last, 0), axis=-1)
    return np.where((last >= 0) & (held >= 1), held, -1)
