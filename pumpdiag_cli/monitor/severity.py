"""Severity and RUL on a stream: the severity filters of ``diagnose`` continued sample by
sample, and the ``severity`` events.

As ``diagnose --measurements`` does (:func:`commands.severity.filter_single`), every pump
runs one severity IMM per catalogued fault from its first step on (a filter started only
once a fault is held would give other numbers than the file's: it would not have seen the
healthy steps), carried across batches in the fleet's state (``sev_x``, ``sev_P``,
``sev_mu``: each fault × IMM model's mean, covariance and log probability), so a checkpoint
and restart continue them. What a method reports is diagnose's too: the fault of its last
definite Eq. 13 state, held while the state is unknown, ended by normal
(:func:`prognosis.rul.current_fault`, its last state carried in ``sev_last``). Its estimate,
interval, rate and RUL are those of severity.csv's row of that step (the RUL's time is the
steps × the pump's mean Δt so far; a file's is × its median Δt: the same for regular
sampling). ``limit_reached_step`` is the first step the method's ŝ of that fault reached
the limit (``sev_reached``), as summary.json has it.

With ``monitor.severity_from: reported`` a fault's filter starts only at the step an event
method first reports it (``sev_on``): less work per sample, and other numbers than the file's.

All pumps of a batch and all their faults are one compiled call
(:func:`pumpdiag_cli.prognosis.severity_kernel._stream_rows`: the filters stepped in place in
the fleet's arrays, the reported faults, the limit and the events due, their interval and
RUL, into buffers made once per batch shape); a Python dict is built only for an event that
is due. Without numba, :func:`advance_numpy` (the reference: numpy's batch of the filter, one
call for rows = pumps × faults) runs, with the same numbers (a test holds them equal).

``prognosis.models`` beyond ``[linear]`` and ``prognosis.from_detection``'s candidates go
through :mod:`.prognosis` (numpy batches of the models' filters, built from this module's
steps: :func:`reports`, :func:`running`, :func:`due`, :func:`emit_severity`). Not streamed:
the Δt-aware filter of an irregular time column (the stream's filters count samples; the
command says so on stderr).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pumpdiag_cli import compiled
from pumpdiag_cli.config import Config
from pumpdiag_cli.monitor.events import event, method_fields
from pumpdiag_cli.prognosis.rul import current_fault, forecast, limit_severity
from pumpdiag_cli.prognosis.severity import estimate_severity, severity_interval, severity_tuning, z_of
from pumpdiag_cli.prognosis.severity_kernel import kernel, prior_state, pump_constants
from pumpdiag_cli.prognosis.severity_state import N_AUG, SeverityRun
from pumpdiag_cli.pump.faults import combined_theta

#: The fleet's arrays this module keeps (checkpointed with the rest).
ARRAYS = ("sev_x", "sev_P", "sev_mu", "sev_on", "sev_last", "sev_reached", "sev_t0")


class SeverityCore(NamedTuple):
    """What the config fixes for every pump's severity filters."""

    faults: tuple[str, ...]
    tuning: object
    delta: np.ndarray       # (F, 4) each fault's catalogued change
    limits: np.ndarray      # (F,) the severity at which each reaches prognosis.limit
    level: float            # prognosis.interval
    every: int              # monitor.report_every
    from_reported: bool     # monitor.severity_from: reported (else start)
    #: the compiled call's constants and buffers, made on first use (:func:`_buffers`)
    cache: dict


def severity_core(config: Config, states: tuple[str, ...]) -> SeverityCore | None:
    """None when ``prognosis.write`` is off: no severity filters, no events."""
    if not config.prognosis.write:
        return None
    faults = tuple(states[1:])
    delta = np.stack([combined_theta(config, (f,)) for f in faults])
    limits = np.array([limit_severity(config, np.zeros(4), d) for d in delta])
    return SeverityCore(faults, severity_tuning(config), delta, limits, config.prognosis.interval,
                        config.monitor.report_every, config.monitor.severity_from == "reported", {})


def initial(core, k: int) -> dict[str, np.ndarray]:
    """The severity arrays of ``k`` new pumps: every fault's filter at its prior."""
    n_faults, n_methods = len(core.states) - 1, len(core.labels)
    tuning = core.severity.tuning if core.severity is not None else severity_tuning(core.config)
    x, P, mu = prior_state(tuning, k * n_faults)
    models = len(tuning.Q)
    return {"sev_x": np.array(x).reshape(k, n_faults, models, N_AUG),
            "sev_P": np.array(P).reshape(k, n_faults, models, N_AUG, N_AUG),
            "sev_mu": mu.reshape(k, n_faults, models),
            "sev_on": np.zeros((k, n_faults), bool),
            "sev_last": np.full((k, n_methods), -1, np.int64),
            "sev_reached": np.full((k, n_methods, n_faults), -1, np.int64),
            "sev_t0": np.full(k, np.nan)}


def advance(core, fleet, slots, sel, y: np.ndarray, samples: list[list], assessed: np.ndarray, seqs: np.ndarray,
            labels: list[list], k0: np.ndarray, events: list) -> None:
    """The batch's samples ``y`` (G, n, 5) of the pumps ``slots`` through their severity
    filters; ``assessed`` (G, methods, n) the Eq. 13 states. Appends the severity events.
    One compiled call (numba), or :func:`advance_numpy`."""
    if not compiled.enabled():
        advance_numpy(core, fleet, slots, sel, y, samples, assessed, seqs, labels, k0, events)
        return
    sc = core.severity
    G, n, _ = y.shape
    c, methods = _buffers(core, G, n)
    times = np.array([[np.nan if s[1] is None else s[1] for s in pump] for pump in samples], dtype=float)
    if assessed.shape[1] != fleet.sev_last.shape[1] or (len(methods) and methods.max() >= assessed.shape[1]):
        raise ValueError("severity: the Eq. 13 states' methods do not match the fleet's")   # the loop indexes unchecked
    count, _ = kernel("stream")(
        y, np.ascontiguousarray(assessed, dtype=np.int64), slots, k0, times, methods, sc.from_reported, sc.every,
        fleet.sev_x, fleet.sev_P, fleet.sev_mu, fleet.sev_on, fleet.sev_last, fleet.sev_reached, fleet.sev_t0,
        *c["constants"], c["s", n], c["cov", n], c["reported", n], c["index"], c["value"])
    if not count:
        return
    ids, names = fleet.ids, core.names
    for (g, jm, i, f, first, reached), (s, lo, hi, rate, median, r_lo, r_hi, r_time) in zip(
            c["index"][:count].tolist(), c["value"][:count].tolist()):
        step = int(k0[g]) + i
        key = sc.faults[f]
        events.append(event("severity", ids[slots[g]], int(seqs[g, i]), step, labels[g][i],
                            **method_fields(core, int(methods[jm])), reason="limit_reached" if first else "report",
                            state=key, state_name=names.get(key, key), estimate=s, lo=lo, hi=hi, rate=rate,
                            rul={"steps": _finite(median), "lo": _finite(r_lo), "hi": _finite(r_hi),
                                 "time": _finite(r_time) if step else None, "limit": _finite(sc.limits[f]),
                                 "limit_reached_step": _reached(reached, step)}))


def _buffers(core, G: int, n: int) -> tuple[dict, np.ndarray]:
    """The compiled call's constants and its buffers for a batch of ``G`` pumps × ``n``
    steps, made once per shape (and the event methods as an array)."""
    sc = core.severity
    c = sc.cache
    if "constants" not in c:
        t = sc.tuning
        c["constants"] = (np.zeros(4), np.ascontiguousarray(sc.delta, dtype=float), np.asarray(sc.limits, dtype=float),
                          np.ascontiguousarray(t.Q), np.ascontiguousarray(t.log_switch), np.ascontiguousarray(t.sigma),
                          np.asarray(t.weights.wm, dtype=float), np.asarray(t.weights.wc, dtype=float),
                          float(t.weights.scale), pump_constants(core.config.pump), z_of(0.5 + sc.level / 2.0))
    key = tuple(core.event_methods)
    if c.get("methods_key") != key:
        c["methods_key"], c["methods"] = key, np.asarray(key, dtype=np.int64)
    methods = c["methods"]
    F = len(sc.faults)
    if ("s", n) not in c:
        c["s", n], c["cov", n] = np.empty((F, n, 2)), np.empty((F, n, 3))     # (ŝ, ṡ), the covariance's (0,0), (0,1), (1,1)
    if ("reported", n) not in c or len(c["reported", n]) != len(methods):
        c["reported", n] = np.empty((len(methods), n), np.int64)
    events = G * len(methods) * n
    if len(c.get("index", ())) < events:
        c["index"], c["value"] = np.empty((events, 6), np.int64), np.empty((events, 8))
    return c, methods


def advance_numpy(core, fleet, slots, sel, y: np.ndarray, samples: list[list], assessed: np.ndarray,
                  seqs: np.ndarray, labels: list[list], k0: np.ndarray, events: list) -> None:
    """:func:`advance` with numpy: the filters as one batch of rows = pumps × faults
    (:func:`estimate_severity`), the rest in numpy's array operations (the reference)."""
    sc = core.severity
    G, n, _ = y.shape
    F = len(sc.faults)
    models = len(sc.tuning.Q)
    reported, times, t0 = reports(core, fleet, sel, assessed, samples, k0)
    start, run_rows, index = running(core, fleet, sel, reported)
    if run_rows.any():
        pick = np.flatnonzero(run_rows)
        gs = pick // F
        initial_state = (fleet.sev_x[sel].reshape(G * F, models, N_AUG)[pick],
                         fleet.sev_P[sel].reshape(G * F, models, N_AUG, N_AUG)[pick],
                         fleet.sev_mu[sel].reshape(G * F, models)[pick])
        run: SeverityRun = estimate_severity(core.config, y[gs], np.zeros((len(pick), 4)), sc.delta[pick % F],
                                             start.reshape(-1)[pick], tuning=sc.tuning, initial=initial_state)
        put_rows(fleet, sel, ("sev_x", "sev_P", "sev_mu"), run.final, pick)
    if not (reported >= 0).any():
        return
    found = due(core, fleet, sel, reported, run.s, index, k0)
    if found is None:
        return
    # the interval and the RUL of the emitted (pump, fault, step)s only (severity.csv's numbers of them)
    row, at = found.row, found.at
    picked = SeverityRun(run.s[row, at], run.rate[row, at], run.cov[row, at], None, None, 0)
    fc = forecast(picked.s, picked.rate, picked.cov, sc.limits[found.f], sc.level)
    emit_severity(core, fleet, slots, seqs, labels, times, t0, found, picked, fc, events)


class Due(NamedTuple):
    """The severity events due in a batch: each one's pump g, event method m, step i of the
    batch, fault f, whether ŝ first reached the limit there, the step it first did (−1: not
    yet), its row in the batch's filters and step there, and the step of the stream."""

    g: np.ndarray
    m: np.ndarray
    i: np.ndarray
    f: np.ndarray
    first: np.ndarray
    reached: np.ndarray
    row: np.ndarray
    at: np.ndarray
    step: np.ndarray


def reports(core, fleet, sel, assessed: np.ndarray, samples: list[list], k0: np.ndarray):
    """The fault each event method reports at each step of the batch (G, Me, n) (−1: none),
    its last definite Eq. 13 state carried in as :func:`current_fault` over the whole run
    (``sev_last`` updated); the samples' times (G, n) and each pump's first time (``sev_t0``)."""
    n = assessed.shape[-1]
    carried = fleet.sev_last[sel]
    joined = np.concatenate([carried[..., None], assessed], axis=-1)
    current = current_fault(joined)[..., 1:] - 1                                  # (G, methods, n), −1 none
    definite = assessed >= 0
    has = definite.any(axis=-1)
    last_definite = np.take_along_axis(assessed, (n - 1 - np.argmax(definite[..., ::-1], axis=-1))[..., None],
                                       axis=-1)[..., 0]
    fleet.sev_last[sel] = np.where(has, last_definite, carried)
    times = np.array([[np.nan if s[1] is None else s[1] for s in pump] for pump in samples], dtype=float)
    t0 = np.where(np.isnan(fleet.sev_t0[sel]) & (k0 == 0), times[:, 0], fleet.sev_t0[sel])
    fleet.sev_t0[sel] = t0
    return current[:, core.event_methods], times, t0


def running(core, fleet, sel, reported: np.ndarray, also: np.ndarray | None = None):
    """The filters that run: every fault's from the pump's first step (severity_from: start,
    diagnose's numbers), or (reported) each fault's from the step an event method first
    reports it (or, ``also`` (G, n) bool, every fault's from the first step it is true:
    the candidates' window). Returns each row's start (G, F), the rows run (G·F,) and each
    row's index among them (−1: not run); ``sev_on`` updated."""
    sc = core.severity
    G, _, n = reported.shape
    F = len(sc.faults)
    on = fleet.sev_on[sel]                                                        # (G, F)
    start = np.zeros((G, F), np.int64)
    if sc.from_reported:
        seen = (reported[:, :, :, None] == np.arange(F)).any(axis=1)              # (G, n, F)
        if also is not None:
            seen = seen | also[:, :, None]
        new = ~on & seen.any(axis=1)
        start = np.where(new, np.argmax(seen, axis=1), 0)
        run_rows = (on | new).reshape(-1)
        fleet.sev_on[sel] = on | new
    else:
        run_rows = np.ones(G * F, bool)
        fleet.sev_on[sel] = True
    index = np.where(run_rows, np.cumsum(run_rows) - 1, -1)                       # (G·F,) row in the run
    return start, run_rows, index


def put_rows(fleet, sel, names: tuple[str, ...], values: tuple, pick: np.ndarray) -> None:
    """The rows ``pick`` (of pumps × faults) of the fleet's arrays ``names`` set to ``values``."""
    for name, value in zip(names, values):
        whole = getattr(fleet, name)[sel]
        flat = whole.reshape(whole.shape[0] * whole.shape[1], *whole.shape[2:])
        flat[pick] = value
        getattr(fleet, name)[sel] = whole


def due(core, fleet, sel, reported: np.ndarray, s: np.ndarray, index: np.ndarray, k0: np.ndarray) -> Due | None:
    """The severity events due: on every ``monitor.report_every``-th step a method reports a
    fault, and where its ŝ (``s`` (rows run, n)) first reaches the limit (``sev_reached``
    updated); None if there are none."""
    sc = core.severity
    F = len(sc.faults)
    n = reported.shape[-1]
    methods = core.event_methods
    step = k0[:, None] + np.arange(n)[None]                                       # (G, n)
    g_, m_, i_ = np.nonzero(reported >= 0)
    f_ = reported[g_, m_, i_]
    s_now = s[index[g_ * F + f_], i_]
    reached = fleet.sev_reached[sel][:, methods]                                  # (G, Me, F)
    hit = s_now >= sc.limits[f_]
    first = np.zeros(len(g_), bool)
    for e in np.flatnonzero(hit):            # the first step each (pump, method, fault) reaches its limit
        g, m, f = g_[e], m_[e], f_[e]
        if reached[g, m, f] < 0:
            reached[g, m, f] = step[g, i_[e]]
            first[e] = True
    full = fleet.sev_reached[sel]
    full[:, methods] = reached
    fleet.sev_reached[sel] = full
    periodic = (sc.every > 0) & ((step[g_, i_] + 1) % max(sc.every, 1) == 0)
    emit = np.flatnonzero(periodic | first)
    if not len(emit):
        return None
    g, m, i, f = g_[emit], m_[emit], i_[emit], f_[emit]
    return Due(g, m, i, f, first[emit], reached[g, m, f], index[g * F + f], i, step[g, i])


def mean_dt(times: np.ndarray, t0: np.ndarray, g: int, i: int, step: int) -> float:
    """The mean Δt so far at sample ``i`` of pump ``g`` of the batch (its ``step`` > 0): the
    RUL's time unit per step (1 without a time)."""
    t = times[g, i]
    return 1.0 if np.isnan(t) else float((t - t0[g]) / step)


def emit_severity(core, fleet, slots, seqs, labels, times, t0, d: Due, picked: SeverityRun, fc, events: list,
                  extra: list[dict] | None = None) -> None:
    """The severity events ``d`` with their estimates ``picked`` (one element each) and RULs
    ``fc``; ``extra``: more fields of each (the degradation models' weights)."""
    sc = core.severity
    est = severity_interval(picked, sc.level)
    for q in range(len(d.g)):
        g, i, f, step = int(d.g[q]), int(d.i[q]), int(d.f[q]), int(d.step[q])
        key = sc.faults[f]
        median, lo, hi = (float(a[q]) for a in fc)
        events.append(event("severity", fleet.ids[slots[g]], int(seqs[g, i]), step, labels[g][i],
                            **method_fields(core, core.event_methods[int(d.m[q])]),
                            reason="limit_reached" if d.first[q] else "report",
                            state=key, state_name=core.names.get(key, key),
                            estimate=float(est["s"][q]), lo=float(est["s_lo"][q]), hi=float(est["s_hi"][q]),
                            rate=float(est["rate"][q]),
                            rul={"steps": _finite(median), "lo": _finite(lo), "hi": _finite(hi),
                                 "time": _finite(median * mean_dt(times, t0, g, i, step)) if step else None,
                                 "limit": _finite(sc.limits[f]),
                                 "limit_reached_step": _reached(d.reached[q], step)},
                            **(extra[q] if extra else {})))


def text(e: dict) -> str:
    """A severity event as ``--format text`` prints it, e.g. "S2 severity 0.72 [0.65, 0.80],
    rate 0.012/step, RUL 23 steps [12, 61] to s = 1" (the RUL as the verdict line says it)."""
    from pumpdiag_cli.report.held_severity import rul_phrase

    rul = e["rul"]
    out = (f"{e['state']} severity {e['estimate']:.3g} [{e['lo']:.3g}, {e['hi']:.3g}], rate {e['rate']:.3g}/step, "
           + rul_phrase(rul))
    limit = "∞" if rul["limit"] is None else f"{rul['limit']:.3g}"
    weights = [(k.removeprefix("w_"), v) for k, v in e.items() if k.startswith("w_") and v is not None]
    models = ("; weights " + ", ".join(f"{k} {v:.2f}" for k, v in weights)) if weights else ""
    return out + f" to s = {limit}" + models


def _reached(first: int, step: int) -> int | None:
    """The first step ŝ reached the limit, as of ``step`` (a later step of the batch: not yet)."""
    return int(first) if 0 <= first <= step else None


def _finite(value: float) -> float | None:
    """JSON's number, or null for ∞ (not reached at that probability) and NaN."""
    value = float(value)
    return value if math.isfinite(value) else None
