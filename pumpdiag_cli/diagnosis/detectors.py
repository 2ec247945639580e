"""Standard change detectors and alternative probability recursions, for `pumpdiag compare`.

Everything here is a pure function of arrays, vectorised over seeds × thresholds, and
streams: each statistic takes the carry of the previous time block and returns its own, so
a healthy run of any length is processed block by block with the same result as one pass.

Detectors (they detect only; `compare` pairs each with the isolation of the MM, or of the
SVM-MM at ``compare.isolation_alpha``):

* **χ² / NIS test** (Basseville & Nikiforov 1993, §7.2): the normal filter's whitened
  innovations z_k (N(0, I₅) under H0), windowed NIS  Σ_{j<w} ‖z_{k−j}‖² against the
  χ²_{5w} quantile of a nominal per-step false-alarm level.
* **CUSUM** (Page 1954): one-sided charts g ← max(0, g + x − ν) on +r_c and −r_c of every
  channel's normalised residual r_c = e_c/√S_cc (10 charts); an alarm when any chart passes
  h, after which every chart restarts from 0.
* **GLR** (windowed) for a change in the innovations' mean that starts n steps ago, either a
  step (mean change ‖Σ z‖²/n) or a ramp (‖Σ j z‖²/Σ j²), maximised over a grid of n up to
  the window; each term is χ²₅ under H0.

Calibration: the default filters assume R = 5 % while the data carry 1 %, so their whitened
innovations have a covariance ≈ (1/5)² I, not I. The detectors therefore work on the
innovations multiplied by :func:`innovation_scale` (σ_R / σ_data, ≈ 5), which makes the NIS
≈ χ²₅ (measured: mean 4.95, variance 9.85 over 2,000 × 200 healthy steps). The thresholds
on the grids are then comparable with their nominal values, but `compare` never relies on
that: every operating point's ARL₀ is measured on the healthy runs.

Probability recursions beside :mod:`probability`'s (whose public functions they call):

* the paper's MM with the floor and SVM-MM (Eq. 5, 12), re-run here so that a long run can
  be carried from block to block;
* an **IMM-style Markov prior** (Blom & Bar-Shalom 1988): the prior of step k is Πᵀ p_{k−1}
  with Π = (1 − s) I + s/(m − 1) (1 − I), instead of the floor (only the model-probability
  part of the IMM: the filters are not mixed);
* **log-linear fusion** p ∝ p_MM^α p_SVM^(1−α) beside Eq. 12's linear one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from pumpdiag_cli.diagnosis.probability import apply_floor, bayes_update, initial_prior

#: Siegmund's correction of the CUSUM threshold for Gaussian increments: 2 × 0.583.
SIEGMUND_RHO = 1.166


# ---------------------------------------------------------------- calibration

def innovation_scale(filter_r: Sequence[float], data_sigma: float | Sequence[float]) -> float:
    """σ_R / σ_data: the factor that gives the filters' whitened innovations unit covariance
    when the filters assume a noise σ_R (relative) and the data carry σ_data.

    One number for all channels (the root of the mean ratio of variances), since the whitened
    components mix channels.
    """
    r = np.asarray(filter_r, dtype=float)
    s = np.broadcast_to(np.asarray(data_sigma, dtype=float), r.shape)
    return float(np.sqrt(np.mean((r / s) ** 2)))


def chi2_threshold(level: float | np.ndarray, dof: int) -> np.ndarray:
    """The χ²_dof quantile exceeded with probability ``level``."""
    from scipy.stats import chi2

    return chi2.isf(level, dof)


def siegmund_arl(drift: float, sd: float, threshold: float) -> float:
    """Siegmund's approximation of a CUSUM's mean run length for Gaussian increments
    N(drift, sd²): (e^{−2μb} + 2μb − 1)/(2μ²) with μ = drift/sd, b = h/sd + 1.166
    (Basseville & Nikiforov 1993, Eq. 5.2.44)."""
    mu = drift / sd
    b = threshold / sd + SIEGMUND_RHO
    if mu == 0:
        return b * b
    return float((np.exp(-2 * mu * b) + 2 * mu * b - 1) / (2 * mu * mu))


# ---------------------------------------------------------------- windowed sums

def window_sum(x: np.ndarray, window: int, tail: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Σ of the last ``window`` values of x (..., steps) at every step, with the previous
    block's last ``window − 1`` values as ``tail`` (zeros at the start). Returns (sums, tail)."""
    lead = x.shape[:-1]
    if tail is None:
        tail = np.zeros((*lead, window - 1))
    full = np.concatenate([tail, x], axis=-1)
    c = np.concatenate([np.zeros((*lead, 1)), np.cumsum(full, axis=-1)], axis=-1)
    steps = x.shape[-1]
    sums = c[..., window:window + steps] - c[..., :steps]
    return sums, full[..., full.shape[-1] - (window - 1):]


def nis(z: np.ndarray) -> np.ndarray:
    """Normalised innovation squared ‖z‖² of whitened innovations (..., steps, d)."""
    return np.einsum("...d,...d->...", z, z)


# ---------------------------------------------------------------- CUSUM

def cusum(x: np.ndarray, drift: float, thresholds: np.ndarray, g: np.ndarray | None = None
          ) -> tuple[np.ndarray, np.ndarray]:
    """Page's CUSUM on every chart of x (seeds, steps, charts), one run per threshold.

    g ← max(0, g + x − ν) per chart; an alarm at step k when any chart exceeds h, and then
    every chart of that run restarts from 0 (so each alarm is a separate event). ``g``
    (seeds, T, charts) carries the charts from the previous block. Returns the alarms
    (seeds, T, steps) and the charts after the last step.
    """
    n_seeds, steps, charts = x.shape
    h = np.asarray(thresholds, dtype=float)
    # Internally (charts, T, seeds): the "any chart" test reduces over contiguous slices.
    G = np.zeros((charts, len(h), n_seeds)) if g is None else np.ascontiguousarray(np.transpose(g, (2, 1, 0)))
    alarms = np.empty((steps, len(h), n_seeds), dtype=bool)
    inc = np.ascontiguousarray(np.transpose(x - drift, (1, 2, 0)))[:, :, None, :]   # (steps, charts, 1, seeds)
    limit = h[:, None]
    top = np.empty((len(h), n_seeds))
    for k in range(steps):
        G += inc[k]
        np.maximum(G, 0.0, out=G)
        G.max(axis=0, out=top)
        hit = np.greater(top, limit, out=alarms[k])
        if hit.any():
            G *= ~hit
    return np.transpose(alarms, (2, 1, 0)), np.transpose(G, (2, 1, 0))


def two_sided_charts(r: np.ndarray) -> np.ndarray:
    """Charts +r_c and −r_c of each channel: (seeds, steps, c) → (seeds, steps, 2c)."""
    return np.concatenate([r, -r], axis=-1)


# ---------------------------------------------------------------- GLR

def glr_lags(window: int, count: int = 12) -> np.ndarray:
    """A geometric grid of change ages n = 1 … window (the windowed GLR maximises over it)."""
    return np.unique(np.round(np.geomspace(1, window, count)).astype(int))


def glr(z: np.ndarray, lags: np.ndarray, kinds: Sequence[str] = ("mean", "ramp"), tail: np.ndarray | None = None
        ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Windowed GLR for a change in the mean of whitened innovations z (seeds, steps, d).

    Kind "mean": a step change n steps ago, statistic ‖Σ_{last n} z‖²/n; "ramp": a mean
    growing linearly from n steps ago, ‖Σ_{j=1..n} j z_{k−n+j}‖² / Σ j². Each is χ²_d under
    H0; the statistic is the maximum over ``lags``. ``tail`` holds the previous block's last
    max(lags) innovations (zeros at the start). Returns ({kind: stat (seeds, steps)}, tail).
    """
    n_seeds, steps, d = z.shape
    width = int(np.max(lags))
    if tail is None:
        tail = np.zeros((n_seeds, width, d))
    full = np.concatenate([tail, z], axis=1)                       # (seeds, width + steps, d)
    c = np.zeros((n_seeds, full.shape[1] + 1, d))
    np.cumsum(full, axis=1, out=c[:, 1:])                          # c[i] = Σ_{s<i} z_s
    if "ramp" in kinds:
        cd = np.zeros_like(c)
        np.cumsum(np.arange(full.shape[1], dtype=float)[None, :, None] * full, axis=1, out=cd[:, 1:])
    hi = slice(width + 1, width + 1 + steps)                       # c[t + 1] for this block's t
    stats = {kind: np.zeros((n_seeds, steps)) for kind in kinds}
    offset = np.arange(width, width + steps, dtype=float)[None, :, None]   # t
    s1 = np.empty((n_seeds, steps, d))
    s2 = np.empty_like(s1)
    value = np.empty((n_seeds, steps))
    for n in lags:
        lo = slice(width + 1 - n, width + 1 - n + steps)           # c[t + 1 − n]
        np.subtract(c[:, hi], c[:, lo], out=s1)
        if "mean" in kinds:
            np.einsum("...d,...d->...", s1, s1, out=value)
            value /= n
            np.maximum(stats["mean"], value, out=stats["mean"])
        if "ramp" in kinds:
            # Σ_{s=t−n+1..t} (s − t + n) z_s = (D[t+1] − D[t+1−n]) − (t − n) (C[t+1] − C[t+1−n])
            np.subtract(cd[:, hi], cd[:, lo], out=s2)
            s2 -= (offset - n) * s1
            np.einsum("...d,...d->...", s2, s2, out=value)
            value /= n * (n + 1) * (2 * n + 1) / 6
            np.maximum(stats["ramp"], value, out=stats["ramp"])
    return stats, full[:, full.shape[1] - width:]


# ---------------------------------------------------------------- probability recursions

class RecursionRows(NamedTuple):
    """Parameters of the probability recursions run side by side (one row each)."""

    alpha: np.ndarray        # (R,) weight of the MM in the fusion (1 = the plain MM / IMM)
    switch: np.ndarray       # (R,) Markov switching probability s (0 = none: the paper's MM)
    floor: np.ndarray        # (R,) the floor (0 = none)
    log_linear: np.ndarray   # (R,) bool: p ∝ p_MM^α p_SVM^(1−α) instead of Eq. 12
    feedback: bool = True    # the fused vector is the next step's prior (the paper's choice)


def markov_prior(p: np.ndarray, switch: np.ndarray | float) -> np.ndarray:
    """Πᵀ p for Π = (1 − s) I + s/(m − 1) (1 − I): each state keeps 1 − s and gives s to the
    others equally. Models on the last axis; ``switch`` broadcasts against p's leading axes."""
    m = p.shape[-1]
    s = np.asarray(switch, dtype=float)[..., None]
    return p * (1.0 - s) + (1.0 - p) * s / (m - 1)


def initial_rows(rows: RecursionRows, lead: tuple[int, ...], m: int) -> np.ndarray:
    """Each row's initial prior (normal 1, then its floor), broadcast to (R, *lead, m)."""
    start = np.stack([initial_prior(m, float(f)) for f in rows.floor])
    return np.broadcast_to(start.reshape(len(start), *(1,) * len(lead), m), (len(start), *lead, m)).copy()


def _groups(mask: np.ndarray) -> slice | np.ndarray:
    """The rows where ``mask`` holds, as a slice when they are contiguous (a view, no copy)."""
    idx = np.flatnonzero(mask)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[-1] + 1)):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def run_recursions(loglik: np.ndarray, p_svm: np.ndarray, rows: RecursionRows,
                   current: np.ndarray | None = None, normal_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Every row's recursion over loglik and p_svm (seeds, steps, m), from ``current``
    (R, seeds, m; default the initial priors). Per step:

        prior = Πᵀ p_{k−1};  post = floor(Eq. 5 in log space);
        fused = α post + (1 − α) p_SVM  or  ∝ post^α p_SVM^(1−α);  p_k = fused (feedback) or post.

    With s = 0 this is :func:`probability.mm_recursion`'s MM / SVM-MM; with s > 0 and no
    floor, the IMM-style Markov prior. Eq. 5's normalisation and the floor are
    :func:`probability.bayes_update` and :func:`probability.apply_floor`. Returns the fused
    probabilities (R, seeds, steps, m), or with ``normal_only`` only p_S0 (R, seeds, steps),
    and the prior to carry to the next block.
    """
    n_seeds, steps, m = loglik.shape
    n_rows = len(rows.alpha)
    if current is None:
        current = initial_rows(rows, (n_seeds,), m)
    # Internally models first, (m, R, seeds), contiguous: the per-step normalisations then
    # reduce over m contiguous slices. probability's functions take models last, so they
    # get (and give back) transposed views.
    first = lambda a: np.moveaxis(a, -1, 0)   # noqa: E731  models last → first (a view)
    last = lambda a: np.moveaxis(a, 0, -1)    # noqa: E731
    alpha = np.asarray(rows.alpha, dtype=float)[:, None]
    switch = np.asarray(rows.switch, dtype=float)[:, None]
    floors = np.asarray(rows.floor, dtype=float)
    log_linear = np.asarray(rows.log_linear, dtype=bool)
    linear, geometric = _groups(~log_linear), _groups(log_linear)
    has_linear, has_geometric = (~log_linear).any(), log_linear.any()
    floor_groups = [(float(f), _groups(floors == f)) for f in np.unique(floors) if f > 0]
    markov = bool(np.any(switch))
    ll = np.ascontiguousarray(np.transpose(loglik, (1, 2, 0)))[:, :, None]   # (steps, m, 1, seeds)
    svm = np.ascontiguousarray(np.transpose(p_svm, (1, 2, 0)))[:, :, None]
    out = np.empty((steps, 1 if normal_only else m, n_rows, n_seeds))
    fused = np.empty((m, n_rows, n_seeds))
    a_lin, a_geo = alpha[linear], alpha[geometric]
    cur = np.ascontiguousarray(first(current))
    with np.errstate(divide="ignore", invalid="ignore"):
        log_svm = np.log(svm)
        for k in range(steps):
            prior = markov_prior(last(cur), switch) if markov else last(cur)
            post = np.ascontiguousarray(first(bayes_update(np.log(prior), last(ll[k]))))
            for f, idx in floor_groups:
                post[:, idx] = first(apply_floor(last(post[:, idx]), f))
            if not normal_only:
                fused = out[k]
            elif k:
                fused = np.empty_like(fused)   # the previous one is the prior of this step
            if has_linear:
                fused[:, linear] = a_lin * post[:, linear] + (1.0 - a_lin) * svm[k]
            if has_geometric:
                fused[:, geometric] = first(bayes_update(last(a_geo * np.log(post[:, geometric])),
                                                         last((1.0 - a_geo) * log_svm[k])))
            if normal_only:
                out[k, 0] = fused[0]
            cur = fused if rows.feedback else post
    if normal_only:
        return np.transpose(out[:, 0], (1, 2, 0)), np.ascontiguousarray(last(cur))
    return np.transpose(out, (2, 3, 0, 1)), np.ascontiguousarray(last(cur))


# ---------------------------------------------------------------- alarms and metrics

def alarm_events(alarms: np.ndarray, previous: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Alarm episodes and alarmed steps of alarms (..., steps).

    An episode starts on a step alarmed after one that was not; ``previous`` (...) is the
    last step of the previous block. Returns (episodes, alarmed steps, last step).
    """
    if previous is None:
        previous = np.zeros(alarms.shape[:-1], dtype=bool)
    before = np.concatenate([previous[..., None], alarms[..., :-1]], axis=-1)
    return (alarms & ~before).sum(axis=-1), alarms.sum(axis=-1), alarms[..., -1]


def first_from(condition: np.ndarray, start: np.ndarray | int) -> np.ndarray:
    """First step k ≥ start where condition (..., steps) holds, else −1 (start −1: never)."""
    steps = condition.shape[-1]
    start = np.asarray(start)
    k = np.arange(steps)
    hit = condition & (k >= start[..., None]) & (start[..., None] >= 0)
    return np.where(hit.any(axis=-1), np.argmax(hit, axis=-1), -1)


def isolation(p: np.ndarray, start: np.ndarray, true_index: int, threshold: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Isolation from ``start`` on: p (seeds, steps, m) of the isolating method, start
    (seeds, T) the detection steps (−1: not detected, so not isolated).

    Returns the first step ≥ start with the true fault above the threshold, and whether the
    first fault above it (from start) is a wrong one (NaN where no fault ever passes).
    """
    above = p[..., 1:] > threshold                                   # (seeds, steps, m−1)
    true_step = first_from(above[:, None, :, true_index - 1], start)
    any_step = first_from(above.any(axis=-1)[:, None, :], start)
    n_seeds = p.shape[0]
    first_state = np.argmax(above[np.arange(n_seeds)[:, None], np.maximum(any_step, 0)], axis=-1) + 1
    wrong = np.where(any_step >= 0, (first_state != true_index).astype(float), np.nan)
    return true_step, wrong


# ---------------------------------------------------------------- detectors on recordings

def gated_probabilities(p_mm: np.ndarray, alarm: np.ndarray, threshold: float) -> np.ndarray:
    """A detector's output as probabilities for the verdict code: the MM's, gated by the
    detector's alarm. p_mm (..., steps, m), alarm (..., steps) bool.

    The gate is on at a step where the detector alarms, and stays on while the MM does not
    assess the normal state (Eq. 13) since the last step it did: a detection the MM has
    not yet isolated is "unknown", one it isolates is that fault, and the gate closes once
    the MM is back at normal without a new alarm (as ``compare`` isolates with the MM from
    the detection on). Gate off: p_S0 = 1, the faults 0; gate on: p_S0 = 0 (the detector
    rejected "normal") and the faults keep the MM's probabilities. Vectorised over the
    leading axes; Eq. 13 on the result gives normal, "unknown" or the MM's fault.
    """
    from pumpdiag_cli.diagnosis.probability import assess

    alarm = np.asarray(alarm, dtype=bool)
    steps = alarm.shape[-1]
    mm_normal = assess(p_mm, threshold) == 0
    k = np.arange(steps)
    last_normal = np.maximum.accumulate(np.where(mm_normal, k, -1), axis=-1)   # −1: not yet
    count = np.cumsum(alarm, axis=-1)                                         # alarms in [0, k]
    before = np.take_along_axis(count, np.maximum(last_normal - 1, 0), axis=-1)
    before = np.where(last_normal >= 1, before, 0)                            # alarms before the last normal step
    on = alarm | (~mm_normal & (count - before > 0))
    gated = np.where(on[..., None], p_mm, 0.0)
    gated[..., 0] = np.where(on, 0.0, 1.0)
    return gated
