"""A forecast from detection on, before isolation (issue 25, item 2; opt-in with
``prognosis.from_detection``).

From a method's first alarm until it isolates a fault, several faults are possible. Each
candidate fault's severity filter runs anyway (the single-fault filters of every fault
on that run), so each has its RUL; the forecast of the run is their mixture weighted by
the method's diagnosis probabilities (``prognosis.candidate_weights``: or by each
candidate filter's own likelihood of the data, or both) renormalised over the faults
present, π_f = p_f / Σ_g p_g
over the faults g whose severity filter puts s above zero (the lower end of its interval
> 0; a fault estimated at or below zero is not growing there; all, if none is):

    F(t) = Σ_f π_f F_f(t),   F_f(t) = P(fault f's severity reaches its limit within t)

(:func:`~pumpdiag_cli.prognosis.rul.rul_cdf` of each filter's (s, ṡ); quantiles by
bisection; :func:`~pumpdiag_cli.prognosis.candidate_mix.candidate_mixture`), and
``rul_earliest``, the earliest median RUL of any candidate with π_f ≥ ``MIN_WEIGHT`` —
"the earliest any candidate reaches its limit". severity.csv gets one row per candidate (``candidate`` true, ``weight`` π_f) and one mixture row (fault
``any``) per step of that window; prognosis.csv scores the forecast from detection on
(the mixture before isolation, the reported fault's after) beside today's from isolation.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis.probability import assess
from pumpdiag_cli.prognosis.candidate_mix import candidate_mixture, combined_weights, unconfirmed
from pumpdiag_cli.prognosis.rul import RUL_FRACTIONS, Forecast, forecast, true_rul_rows
from pumpdiag_cli.prognosis.severity import severity_interval
from pumpdiag_cli.report.held_severity import MIXTURE


class Candidates(NamedTuple):
    """Every candidate's forecast and the mixture, on the steps of each method's window."""

    window: np.ndarray     # (seeds, methods, steps) after the first alarm, nothing isolated yet
    alarmed: np.ndarray    # (seeds, methods, steps) the method's assessed state is not normal
    weight: np.ndarray     # (seeds, methods, steps, faults) π_f (NaN outside the window)
    est: dict              # s, s_lo, s_hi, rate, rate_lo, rate_hi: (seeds, faults, steps) each fault's filter
    fc: Forecast           # (seeds, faults, steps) each fault's own RUL
    mix: Forecast          # (seeds, methods, steps) the mixture's RUL (NaN outside the window)
    earliest: np.ndarray   # (seeds, methods, steps)
    limits: np.ndarray     # (faults,) each fault's severity limit
    own: np.ndarray | None = None   # (seeds, steps, faults) each filter's weight (the confirm test's)


def windows(config: Config, probabilities: list[np.ndarray], current: np.ndarray) -> tuple[np.ndarray, ...]:
    """(window, alarmed, weights, isolated) of each method's probabilities (seeds, steps,
    states) stacked on axis 1; ``current`` (seeds, methods, steps) the fault it reports (−1
    none). The weights are given on every step after the first alarm, ``isolated`` is the
    reported fault on those steps (−1 elsewhere): :func:`candidates` keeps the window open
    after an isolation the candidates' own filters do not confirm."""
    threshold = config.diagnosis.threshold
    p = np.stack([np.nan_to_num(q) for q in probabilities], axis=1)          # (seeds, methods, steps, states)
    alarmed = assess(p, threshold) != 0
    after = np.logical_or.accumulate(alarmed, axis=-1)
    reported = current[:, :p.shape[1]]
    window = after & (reported < 0)
    faults = p[..., 1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        weight = faults / faults.sum(axis=-1, keepdims=True)
    weight = np.where(after[..., None] & np.isfinite(weight), weight, np.nan)
    return window, alarmed, weight, np.where(after, reported, -1)


def candidates(config: Config, run, rows: np.ndarray, n_faults: int, limits: np.ndarray,
               window: np.ndarray, alarmed: np.ndarray, weight: np.ndarray,
               isolated: np.ndarray | None = None) -> Candidates:
    """Each fault's forecast and the mixture on the window (``run`` the filters of the rows
    ``rows`` (seeds·faults,) maps to, −1 not filtered: every fault of a seed with a window
    is). With ``isolated`` (:func:`windows`), the window also holds the steps after an
    isolation that is not confirmed: the isolated fault's own filter has a weight below
    ``prognosis.confirm_weight`` among the candidates' (their likelihoods, each severity
    free; module docstring)."""
    level = config.prognosis.interval
    seeds, methods, steps = window.shape
    idx = rows.reshape(seeds, n_faults)
    ok = idx >= 0
    pick = np.maximum(idx, 0)

    def gather(a: np.ndarray) -> np.ndarray:
        out = a[pick]                                                         # (seeds, faults, steps, …)
        return np.where(ok.reshape(seeds, n_faults, *(1,) * (out.ndim - 2)), out, np.nan)

    limit_of_row = np.full(len(run.s), np.nan)
    limit_of_row[idx[ok]] = np.broadcast_to(limits, (seeds, n_faults))[ok]
    fc_rows = forecast(run.s, run.rate, run.cov, limit_of_row[:, None], level)
    est = {k: gather(v) for k, v in severity_interval(run, level).items()}
    fc = Forecast(*(gather(a) for a in fc_rows))
    cov = gather(run.cov)
    how = config.prognosis.candidate_weights
    own = None
    if run.loglik is not None:   # each candidate's own evidence, its severity free
        from pumpdiag_cli.prognosis.degradation import model_weights

        own = model_weights(np.moveaxis(gather(run.loglik), 1, 0), config.prognosis.model_switch)   # (seeds, steps, f)
        own = own[:, None]                                                      # (seeds, 1, steps, faults)
        if isolated is not None and config.prognosis.confirm_weight > 0:
            window = window | unconfirmed(own, isolated, config.prognosis.confirm_weight)
        weight = combined_weights(weight, own, how)
    weight = np.where(window[..., None], weight, np.nan)
    si, mi, k = np.nonzero(window)
    both = candidate_mixture(est["s"][si, :, k], est["rate"][si, :, k], cov[si, :, k], est["s_lo"][si, :, k],
                             weight[si, mi, k], fc.median[si, :, k], limits, level, config.schedule.ramp_steps)
    weight = weight.copy()
    weight[si, mi, k] = both.weight
    mix = Forecast(*(np.full((seeds, methods, steps), np.nan) for _ in range(3)))
    for full, part in zip(mix, both.mix):
        full[si, mi, k] = part
    earliest = np.full((seeds, methods, steps), np.nan)
    earliest[si, mi, k] = both.earliest
    return Candidates(window, alarmed, weight, est, fc, mix, earliest, np.asarray(limits, dtype=float),
                      None if own is None else own[:, 0])


def subset(c: Candidates, rows: np.ndarray) -> Candidates:
    """The runs ``rows`` of the candidates."""
    return Candidates(c.window[rows], c.alarmed[rows], c.weight[rows], {k: v[rows] for k, v in c.est.items()},
                      Forecast(*(a[rows] for a in c.fc)), Forecast(*(a[rows] for a in c.mix)), c.earliest[rows],
                      c.limits, None if c.own is None else c.own[rows])


def with_candidates(part: pd.DataFrame, c: Candidates, faults: tuple[str, ...], mi: int, base: dict,
                    step_dt: np.ndarray, truth: tuple | None) -> pd.DataFrame:
    """Method ``mi``'s severity.csv rows ``part`` (its isolated reports: ``candidate``
    false, weight 1) followed by its window's :func:`candidate_rows`; with ``truth`` =
    (true severity (runs, steps), true fault per run, onset per run), each candidate row of
    the true fault gets its true severity and RUL, each mixture row the true fault's RUL."""
    part = part.assign(candidate=False, weight=1.0, rul_earliest=part["rul_steps"])
    if base["time"] is None:
        base = {**base, "time": np.broadcast_to(np.arange(c.window.shape[-1], dtype=float), c.window[:, mi].shape)}
    extra, rr = candidate_rows(c, faults, mi, base, step_dt)
    if not len(extra):
        return part
    if truth is not None:
        sev, fault_of, onset = truth
        ek = extra["step"].to_numpy()
        ef = extra["fault"].to_numpy(dtype=object)
        true_fault = np.asarray(fault_of, dtype=object)[rr]
        right = ef == true_fault
        extra["true_severity"] = np.where(right, sev[rr, ek], np.nan)
        true_rul = np.full(len(extra), np.nan)
        for f in set(true_fault[right | (ef == MIXTURE)]) & set(faults):
            rul = true_rul_rows(sev, c.limits[faults.index(f)], onset)
            pick = (true_fault == f) & (right | (ef == MIXTURE))
            true_rul[pick] = rul[rr[pick], ek[pick]]
        extra["true_rul"] = true_rul
    return pd.concat([part, extra], ignore_index=True) if len(part) else extra


def candidate_rows(c: Candidates, faults: tuple[str, ...], mi: int, base: dict[str, np.ndarray],
                   step_dt: np.ndarray) -> tuple[pd.DataFrame, np.ndarray]:
    """severity.csv's rows of method ``mi``'s window (and each row's run): each candidate (fault, weight, its
    filter and RUL) and the mixture (fault ``any``); ``base`` holds the id columns per run
    (run, seed, time (runs, steps), method, alpha_p, model_set) and ``step_dt`` (runs,)."""
    r, k = np.nonzero(c.window[:, mi])
    n_f = len(faults)
    if not len(r):
        return pd.DataFrame(), r
    rr, kk = np.repeat(r, n_f + 1), np.repeat(k, n_f + 1)
    f = np.tile(np.arange(n_f + 1), len(r))                  # n_f = the mixture row
    fi = np.minimum(f, n_f - 1)
    is_mix = f == n_f

    def per_fault(a: np.ndarray) -> np.ndarray:
        return np.where(is_mix, np.nan, a[rr, fi, kk])

    med = np.where(is_mix, c.mix.median[rr, mi, kk], per_fault(c.fc.median))
    lo = np.where(is_mix, c.mix.lo[rr, mi, kk], per_fault(c.fc.lo))
    hi = np.where(is_mix, c.mix.hi[rr, mi, kk], per_fault(c.fc.hi))
    dt = step_dt[rr]
    frame = pd.DataFrame({
        "run": base["run"][rr], "seed": base["seed"][rr], "step": kk, "time": base["time"][rr, kk],
        "method": base["method"], "alpha_p": base["alpha_p"], "model_set": base["model_set"],
        "fault": np.where(is_mix, MIXTURE, np.asarray(faults, dtype=object)[fi]), "held": False,
        "s_hat": per_fault(c.est["s"]), "s_lo": per_fault(c.est["s_lo"]), "s_hi": per_fault(c.est["s_hi"]),
        "s_rate": per_fault(c.est["rate"]), "s_rate_lo": per_fault(c.est["rate_lo"]),
        "s_rate_hi": per_fault(c.est["rate_hi"]),
        "rul_steps": med, "rul_lo": lo, "rul_hi": hi, "rul_time": med * dt, "rul_time_lo": lo * dt,
        "rul_time_hi": hi * dt,
    })
    frame["candidate"] = True
    frame["weight"] = np.where(is_mix, 1.0, c.weight[rr, mi, kk, fi])
    frame["rul_earliest"] = np.where(is_mix, c.earliest[rr, mi, kk], med)
    if c.own is not None:   # each candidate's own filter weight: what prognosis.confirm_weight tests
        frame["filter_weight"] = np.where(is_mix, np.nan, c.own[rr, kk, fi])
    return frame, rr


def detection_metrics(config: Config, c: Candidates, mi: int, reported_fault: np.ndarray, reported_rul: np.ndarray,
                      true_rul: np.ndarray, onset: int) -> dict[str, np.ndarray]:
    """Per seed, the forecast from detection on for method ``mi``: ``forecast_share`` (of
    the steps from its first alarm at or after onset to the true end of life, those with a
    forecast: the reported fault's, or the mixture before isolation) and
    ``rul_error_<f>_detection`` (that forecast's relative RUL error at f of the ramp).
    ``reported_fault``/``reported_rul`` (seeds, steps): the method's report after isolation;
    ``true_rul`` (steps,) or (seeds, steps) (a path per seed): NaN where there is no end of life ahead."""
    seeds, _, steps = c.window.shape
    k = np.arange(steps)
    true_rul = np.broadcast_to(true_rul, (seeds, steps))
    rul = np.where(c.window[:, mi], c.mix.median[:, mi], np.where(reported_fault >= 0, reported_rul, np.nan))
    has = (reported_fault >= 0) | c.window[:, mi]
    alarm = c.alarmed[:, mi] & (k[None] >= onset)
    det = np.where(alarm.any(axis=1), np.argmax(alarm, axis=1), steps)
    live = np.isfinite(true_rul) & (true_rul > 0)
    span = (k[None] >= det[:, None]) & live
    with np.errstate(invalid="ignore", divide="ignore"):
        share = (has & span).sum(axis=1) / span.sum(axis=1)
    out = {"forecast_share": np.where(span.any(axis=1), share, np.nan)}
    for f in RUL_FRACTIONS:
        kf = onset + int(round(f * config.schedule.ramp_steps)) - 1
        key = f"rul_error_{int(f * 100)}_detection"
        if kf >= steps or not live[:, kf].any():
            out[key] = np.full(seeds, np.nan)
            continue
        with np.errstate(invalid="ignore"):
            out[key] = np.where(has[:, kf] & live[:, kf], np.abs(rul[:, kf] - true_rul[:, kf]) / true_rul[:, kf],
                                np.nan)
    return out
