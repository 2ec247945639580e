"""The degradation models (``prognosis.models``) and the candidates' forecast
(``prognosis.from_detection``) on a stream, as ``diagnose --measurements`` writes them in
severity.csv (issue 25, items 1 and 2).

With ``prognosis.models`` beyond ``[linear]`` each pump × fault carries every model's filter
(the linear and random-walk IMMs' means, covariances and log model probabilities, the
exponential filter's mean and covariance: ``deg_x``, ``deg_P``, ``deg_mu``, padded to the
IMM's models) and the models' log weights (``deg_logw``) in the fleet's arrays, so a
checkpoint holds them and a restart continues them. A batch runs
:func:`~pumpdiag_cli.prognosis.degradation.estimate_models` (numpy: one batch of rows =
pumps × faults per model, the loop over the batch's samples only) from those states; the
``severity`` event's estimate is the weighted mixture's, its RUL the mixture's
(:func:`~pumpdiag_cli.prognosis.degradation.mixture_forecast`), and it has each model's
weight as severity.csv's ``w_<model>``. With ``prognosis.from_detection`` (and the linear
model alone) the linear IMM runs through :func:`estimate_severity` (compiled where numba is,
as diagnose), for each step's likelihood, which weighs the candidates
(:mod:`.candidates`). Without either, :func:`.severity.advance` (one compiled call).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pumpdiag_cli.config import Config
from pumpdiag_cli.monitor import candidates as cand
from pumpdiag_cli.monitor import severity as sev
from pumpdiag_cli.prognosis.degradation import (
    DegradationRuns,
    estimate_models,
    mixture_forecast,
    model_priors,
    uses_models,
)
from pumpdiag_cli.prognosis.rul import forecast
from pumpdiag_cli.prognosis.severity import estimate_severity
from pumpdiag_cli.prognosis.severity_state import N_AUG, SeverityRun

#: The fleet's arrays this module keeps (checkpointed with the rest).
ARRAYS = ("deg_x", "deg_P", "deg_mu", "deg_logw", *cand.ARRAYS)


class ProgCore(NamedTuple):
    """What the config fixes for the models and the candidates."""

    names: tuple[str, ...]     # prognosis.models; () = the linear IMM alone (sev_x, sev_P, sev_mu)
    width: int                 # the IMMs' models (the state arrays' padding)
    candidates: bool           # prognosis.from_detection


def prognosis_core(config: Config, severity) -> ProgCore | None:
    """None when the stream needs neither (the compiled severity call does it all)."""
    p = config.prognosis
    if severity is None or not (uses_models(config) or p.from_detection):
        return None
    return ProgCore(tuple(p.models) if uses_models(config) else (), len(severity.tuning.Q), bool(p.from_detection))


def initial(core, k: int) -> dict[str, np.ndarray]:
    """The models' arrays of ``k`` new pumps (each model at its prior, uniform weights;
    empty axes when not streamed) and the candidates' (:func:`.candidates.initial`)."""
    pc: ProgCore | None = core.prognosis
    F = len(core.states) - 1
    names = pc.names if pc is not None else ()
    D, W = len(names), pc.width if names else 0
    x, P = np.zeros((k * F, D, W, N_AUG)), np.zeros((k * F, D, W, N_AUG, N_AUG))
    mu, log_w = np.zeros((k * F, D, W)), np.zeros((k * F, D))
    if names:
        states, log_w = model_priors(core.config, k * F)
        x, P, mu = _pack(names, states, x, P, mu)
    out = {"deg_x": x.reshape(k, F, D, W, N_AUG), "deg_P": P.reshape(k, F, D, W, N_AUG, N_AUG),
           "deg_mu": mu.reshape(k, F, D, W), "deg_logw": np.asarray(log_w).reshape(k, F, D)}
    return {**out, **cand.initial(core, k, pc is not None and pc.candidates)}


def _pack(names, states, x, P, mu):
    """Each model's filter state (as :func:`estimate_models` takes them) into the padded rows."""
    for j, (name, st) in enumerate(zip(names, states)):
        if name == "exponential":
            x[:, j, 0], P[:, j, 0] = st
        else:
            x[:, j], P[:, j], mu[:, j] = st
    return x, P, mu


def _unpack(names, x, P, mu) -> tuple:
    return tuple((x[:, j, 0], P[:, j, 0]) if name == "exponential" else (x[:, j], P[:, j], mu[:, j])
                 for j, name in enumerate(names))


def advance(core, fleet, slots, sel, y: np.ndarray, samples: list[list], assessed: np.ndarray,
            p: np.ndarray | None, seqs: np.ndarray, labels: list[list], k0: np.ndarray, events: list) -> None:
    """The batch through the severity filters (:func:`.severity.advance`'s arguments, and
    ``p`` (G, methods, n, states) the methods' probabilities, for the candidates' weights)."""
    pc: ProgCore | None = core.prognosis
    if pc is None:
        sev.advance(core, fleet, slots, sel, y, samples, assessed, seqs, labels, k0, events)
        return
    sc = core.severity
    G = y.shape[0]
    F = len(sc.faults)
    reported, times, t0 = sev.reports(core, fleet, sel, assessed, samples, k0)
    win = cand.windows(core, fleet, sel, assessed, reported) if pc.candidates else None
    start, run_rows, index = sev.running(core, fleet, sel, reported,
                                         None if win is None else win.window.any(axis=1))
    if not run_rows.any():
        return
    run = _filters(core, fleet, sel, y, start, run_rows, G, F)
    if (reported >= 0).any():
        found = sev.due(core, fleet, sel, reported, run.s, index, k0)
        if found is not None:
            row, at = found.row, found.at
            picked = SeverityRun(run.s[row, at], run.rate[row, at], run.cov[row, at], None, None, 0)
            extra = None
            if pc.names:   # the weighted models' RUL and each one's weight (severity.csv's w_<model>)
                r = run.models
                part = DegradationRuns(r.names, r.s[:, row, at], r.rate[:, row, at], r.cov[:, row, at],
                                       r.growth[row, at], r.growth_cov[row, at], r.offset, r.weights[row, at],
                                       r.walk_q, r.walk_cv)
                fc = mixture_forecast(part, sc.limits[found.f], sc.level, core.config.schedule.ramp_steps)
                extra = [{f"w_{name}": sev._finite(w) for name, w in zip(r.names, ws)}
                         for ws in part.weights.tolist()]
            else:
                fc = forecast(picked.s, picked.rate, picked.cov, sc.limits[found.f], sc.level)
            sev.emit_severity(core, fleet, slots, seqs, labels, times, t0, found, picked, fc, events, extra)
    if win is not None:
        cand.advance(core, fleet, slots, sel, run, index, win, p, times, t0, seqs, labels, k0, events)


def _filters(core, fleet, sel, y, start, run_rows, G: int, F: int) -> SeverityRun:
    """The rows run (of pumps × faults) through the models from their carried states, the
    states put back: :func:`estimate_models` (numpy), or the linear IMM alone."""
    sc = core.severity
    pc: ProgCore = core.prognosis
    pick = np.flatnonzero(run_rows)
    rows_y, delta, first = y[pick // F], sc.delta[pick % F], start.reshape(-1)[pick]
    base = np.zeros((len(pick), 4))
    if not pc.names:
        M = len(sc.tuning.Q)
        state = (fleet.sev_x[sel].reshape(G * F, M, N_AUG)[pick], fleet.sev_P[sel].reshape(G * F, M, N_AUG, N_AUG)[pick],
                 fleet.sev_mu[sel].reshape(G * F, M)[pick])
        run = estimate_severity(core.config, rows_y, base, delta, first, tuning=sc.tuning, initial=state)
        sev.put_rows(fleet, sel, ("sev_x", "sev_P", "sev_mu"), run.final, pick)
        return run
    D, W = len(pc.names), pc.width
    x = fleet.deg_x[sel].reshape(G * F, D, W, N_AUG)[pick]
    P = fleet.deg_P[sel].reshape(G * F, D, W, N_AUG, N_AUG)[pick]
    mu = fleet.deg_mu[sel].reshape(G * F, D, W)[pick]
    log_w = fleet.deg_logw[sel].reshape(G * F, D)[pick]
    run = estimate_models(core.config, rows_y, base, delta, first, initial=(_unpack(pc.names, x, P, mu), log_w))
    states, log_w = run.final
    x, P, mu = _pack(pc.names, states, x.copy(), P.copy(), mu.copy())
    sev.put_rows(fleet, sel, ("deg_x", "deg_P", "deg_mu", "deg_logw"), (x, P, mu, log_w), pick)
    return run
