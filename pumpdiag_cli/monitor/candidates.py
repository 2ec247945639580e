"""The candidates' forecast on a stream (``prognosis.from_detection``): from an event
method's first alarm until it isolates a fault (and, after an isolation the candidates' own
filters contradict, until ``prognosis.confirm_weight`` confirms it), a ``candidates`` event
with each candidate fault's severity, weight and RUL, the mixture's RUL and the earliest
any candidate reaches its limit: severity.csv's candidate rows and its ``any`` row of
that step (:mod:`pumpdiag_cli.commands.candidates`; the mixture is the same function,
:func:`~pumpdiag_cli.prognosis.candidate_mix.candidate_mixture`).

State carried per pump (checkpointed): ``cand_after`` (P, methods) an alarm has been
raised, ``cand_open`` (P, methods) the window was open at the last step, ``cand_logw``
(P, faults) the candidates' own log weights (their filters' likelihoods, the Markov-switching
recursion of :func:`~pumpdiag_cli.prognosis.degradation.weights_from` from the first step).
The event is due on the step a window opens (``reason: detection``) and on every
``monitor.report_every``-th step within it (``report``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pumpdiag_cli.monitor.events import event, method_fields
from pumpdiag_cli.monitor.severity import _finite, mean_dt
from pumpdiag_cli.prognosis.candidate_mix import candidate_mixture, combined_weights, unconfirmed
from pumpdiag_cli.prognosis.degradation import weights_from
from pumpdiag_cli.prognosis.rul import forecast
from pumpdiag_cli.prognosis.severity import severity_interval

#: The fleet's arrays this module keeps (checkpointed with the rest).
ARRAYS = ("cand_after", "cand_open", "cand_logw")


class Windows(NamedTuple):
    """Each event method's window on the batch's steps, (G, Me, n)."""

    window: np.ndarray     # after the first alarm, nothing isolated (confirmation not yet applied)
    isolated: np.ndarray   # the reported fault after the first alarm, −1 elsewhere
    after: np.ndarray      # an alarm has been raised by then


def initial(core, k: int, on: bool) -> dict[str, np.ndarray]:
    """The candidates' arrays of ``k`` new pumps (empty axes when ``on`` is false)."""
    J, F = (len(core.labels), len(core.states) - 1) if on else (0, 0)
    return {"cand_after": np.zeros((k, J), bool), "cand_open": np.zeros((k, J), bool),
            "cand_logw": np.full((k, F), -np.log(F) if F else 0.0)}


def windows(core, fleet, sel, assessed: np.ndarray, reported: np.ndarray) -> Windows:
    """The windows of ``reported`` (G, Me, n) (:func:`.severity.reports`) from the Eq. 13
    states ``assessed`` (G, methods, n) (an alarm: not normal), ``cand_after`` carried on."""
    alarmed = assessed != 0
    joined = np.concatenate([fleet.cand_after[sel][..., None], alarmed], axis=-1)
    after = np.logical_or.accumulate(joined, axis=-1)[..., 1:]
    fleet.cand_after[sel] = after[..., -1]
    after = after[:, core.event_methods]
    return Windows(after & (reported < 0), np.where(after, reported, -1), after)


def advance(core, fleet, slots, sel, run, index: np.ndarray, win: Windows, p: np.ndarray, times, t0,
            seqs, labels, k0, events: list) -> None:
    """The candidates events of the batch: ``run`` the severity filters of the rows ``index``
    (pumps × faults → row, −1 not run), ``p`` (G, methods, n, states) the methods'
    probabilities (their weights with ``prognosis.candidate_weights`` diagnosis or both)."""
    config = core.config
    sc = core.severity
    prog = config.prognosis
    G, Me, n = win.window.shape
    F = len(sc.faults)
    idx = index.reshape(G, F)
    ok = idx >= 0
    rows = np.maximum(idx, 0)

    def gather(a: np.ndarray) -> np.ndarray:          # (G, F, n, …)
        out = a[rows]
        return np.where(ok.reshape(G, F, *(1,) * (out.ndim - 2)), out, np.nan)

    window = win.window
    own = None
    if run.loglik is not None:   # each candidate's own evidence, its severity free (as diagnose)
        own, fleet.cand_logw[sel] = weights_from(np.moveaxis(gather(run.loglik), 1, 0), prog.model_switch,
                                                 fleet.cand_logw[sel])
        own = own[:, None]                                                          # (G, 1, n, F)
        if prog.confirm_weight > 0:   # an isolation the candidates' filters contradict: the window goes on
            window = window | unconfirmed(own, win.isolated, prog.confirm_weight)
    methods = core.event_methods
    before = np.concatenate([fleet.cand_open[sel][:, methods, None], window[..., :-1]], axis=-1)
    opened = window & ~before
    full = fleet.cand_open[sel]
    full[:, methods] = window[..., -1]
    fleet.cand_open[sel] = full
    step = k0[:, None, None] + np.arange(n)[None, None]                             # (G, 1, n)
    periodic = (sc.every > 0) & ((step + 1) % max(sc.every, 1) == 0)
    g, m, i = np.nonzero(window & (opened | periodic))
    if not len(g):
        return
    probs = np.nan_to_num(p[g, np.asarray(methods)[m], i, 1:])                     # (E, F)
    with np.errstate(invalid="ignore", divide="ignore"):
        weight = probs / probs.sum(axis=-1, keepdims=True)
    weight = np.where(np.isfinite(weight), weight, np.nan)
    if own is not None:
        weight = combined_weights(weight, own[g, 0, i], prog.candidate_weights)
    est = {k: gather(v)[g, :, i] for k, v in severity_interval(run, sc.level).items()}      # (E, F)
    cov = gather(run.cov)[g, :, i]
    own_fc = forecast(est["s"], est["rate"], cov, np.asarray(sc.limits, dtype=float)[None], sc.level)
    mix = candidate_mixture(est["s"], est["rate"], cov, est["s_lo"], weight, own_fc.median, sc.limits, sc.level,
                            config.schedule.ramp_steps)
    for q in range(len(g)):
        gq, iq, s_q = int(g[q]), int(i[q]), int(k0[g[q]] + i[q])
        dt = mean_dt(times, t0, gq, iq, s_q) if s_q else None

        def rul(median, lo, hi, dt=dt) -> dict:
            return {"steps": _finite(median), "lo": _finite(lo), "hi": _finite(hi),
                    "time": None if dt is None else _finite(median * dt)}

        each = [{"state": key, "state_name": core.names.get(key, key), "weight": _finite(mix.weight[q, f]),
                 "estimate": _finite(est["s"][q, f]), "lo": _finite(est["s_lo"][q, f]),
                 "hi": _finite(est["s_hi"][q, f]), "rate": _finite(est["rate"][q, f]),
                 "rul": {**rul(own_fc.median[q, f], own_fc.lo[q, f], own_fc.hi[q, f]),
                         "limit": _finite(sc.limits[f])}}
                for f, key in enumerate(sc.faults)]
        iso = int(win.isolated[gq, m[q], iq])
        events.append(event("candidates", fleet.ids[slots[gq]], int(seqs[gq, iq]), s_q, labels[gq][iq],
                            **method_fields(core, methods[int(m[q])]),
                            reason="detection" if opened[gq, m[q], iq] else "report",
                            isolated=sc.faults[iso] if iso >= 0 else None, candidates=each,
                            rul={**rul(mix.mix.median[q], mix.mix.lo[q], mix.mix.hi[q]),
                                 "earliest": _finite(mix.earliest[q]),
                                 "earliest_time": None if dt is None else _finite(mix.earliest[q] * dt)}))


def text(e: dict) -> str:
    """A candidates event as ``--format text`` prints it, as the verdict line says it:
    "unisolated: RUL 52 steps [30, 90] (mixture of S1 0.62, S3 0.38; earliest 40)"."""
    rul = e["rul"]
    weights = ", ".join(f"{c['state']} {c['weight']:.2f}" for c in
                        sorted((c for c in e["candidates"] if c["weight"]), key=lambda c: -c["weight"]))
    if rul["steps"] is None:
        steps = "not in sight"
    else:
        hi = "∞" if rul["hi"] is None else f"{rul['hi']:.0f}"
        steps = f"{rul['steps']:.0f} steps [{rul['lo']:.0f}, {hi}]"
    earliest = "none in sight" if rul["earliest"] is None else f"{rul['earliest']:.0f}"
    head = "unisolated" if e["isolated"] is None else f"{e['isolated']} not confirmed"
    return f"{head}: RUL {steps} (mixture of {weights or 'none'}; earliest {earliest})"
