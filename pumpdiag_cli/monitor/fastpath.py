"""The stream's shared path in a few compiled calls (numba): what :func:`stream._diagnose_group`
does for pumps on the shared covariance rows, without its many small numpy operations.

A stream takes a few samples at a time (one, for one pump), so the time of a batch is the
overhead of each numpy call, not its arithmetic. Here the bank's mean loop, the SVM's
distances and sums and the α_p recursion are called directly (the same compiled loops as
``diagnose``, with buffers made once), and everything after the recursion — the methods'
probabilities side by side, Eq. 13, the alarm logic (:mod:`.alarm`), the held state's
probability, the alarms raised and the running NIS of :func:`stream._model_fit` — is one
compiled loop, :func:`_post`. The numbers are the numpy path's, operation for operation
(``tests/test_monitor_fastpath.py`` holds the two equal: the same events, states to the
bit, probabilities to 1e-12). Without numba (or ``PUMPDIAG_NUMBA=0``) the numpy path runs.
"""

from __future__ import annotations

import math

import numpy as np

from pumpdiag_cli import compiled
from pumpdiag_cli.diagnosis import svm as svm_module
from pumpdiag_cli.errors import NumericalError
from pumpdiag_cli.filters import bank_kernels
from pumpdiag_cli.filters.ukf import LOG_2PI
from pumpdiag_cli.monitor import methods


def _post(pf, ps, pe, threshold, recent, normal_run, alarmed, value, confirm, clear, held_last, held_p, methods, alarms,
          loglik, y, logdet, k0, window, beta, bound, c5, nis_method, running, flagged,
          p, assessed, held, before, fit_kind, fit_value):
    """After the recursion, for G pumps × n steps, in place: ``p`` (G, J, n, m) the methods'
    probabilities (MM = ``pf``'s first row, SVM = ``ps``, SVM-MM the others, then the extra
    methods' ``pe`` (G, E, n, m) of :mod:`.methods`), ``assessed``
    (Eq. 13), the alarm logic stepped (``recent``, ``normal_run``, ``alarmed``, ``value``)
    with ``held`` of every step, ``before`` the held state before the batch, ``held_last``
    and ``held_p`` after it, ``alarms`` += alarms raised by the event ``methods``; the running
    NIS (``running``, ``flagged``) with ``fit_kind`` 1 (misfit) / 2 (fits again) / 0 per step
    and the running mean there (``fit_value``). Returns (held changes of the event methods,
    model-fit events)."""
    G, A, n, m = pf.shape
    J = A + 1 + pe.shape[1]
    W = recent.shape[2]
    changes = 0
    fits = 0
    for g in range(G):
        for j in range(J):
            for k in range(n):
                for i in range(m):
                    if j == 0:
                        v = pf[g, 0, k, i]
                    elif j == 1:
                        v = ps[g, k, i]
                    elif j <= A:
                        v = pf[g, j - 1, k, i]
                    else:
                        v = pe[g, j - A - 1, k, i]
                    p[g, j, k, i] = v
        for j in range(J):
            before[g, j] = held_last[g, j]
            for k in range(n):
                a = -1
                for i in range(m):
                    if p[g, j, k, i] > threshold:
                        a = i
                        break
                assessed[g, j, k] = a
                for w in range(W - 1):   # the k-of-n window: the last W assessed states
                    recent[g, j, w] = recent[g, j, w + 1]
                recent[g, j, W - 1] = a
                own = 0
                abnormal = 0
                for w in range(W):
                    if recent[g, j, w] == a:
                        own += 1
                    if recent[g, j, w] != 0:
                        abnormal += 1
                normal_run[g, j] = normal_run[g, j] + 1 if a == 0 else 0
                off = a != 0
                confirmed = off and own >= confirm
                raised = (not alarmed[g, j]) and off and abnormal >= confirm
                cleared = alarmed[g, j] and normal_run[g, j] >= clear
                if raised:
                    value[g, j] = a if confirmed else -1
                elif alarmed[g, j] and confirmed:
                    value[g, j] = a
                alarmed[g, j] = (alarmed[g, j] and not cleared) or raised
                held[g, j, k] = value[g, j] if alarmed[g, j] else 0
            last = held[g, j, n - 1]
            held_last[g, j] = last
            if last < 0:
                best = p[g, j, n - 1, 0]
                for i in range(1, m):
                    if p[g, j, n - 1, i] > best:
                        best = p[g, j, n - 1, i]
                held_p[g, j] = best
            else:
                held_p[g, j] = p[g, j, n - 1, last]
        for jm in range(methods.shape[0]):
            j = methods[jm]
            previous = before[g, j]
            for k in range(n):
                now = held[g, j, k]
                if now != previous:
                    changes += 1
                    if previous == 0:
                        alarms[g] += 1
                previous = now
        r = running[g]
        f = flagged[g]
        for k in range(n):
            row = min(k0[g] + k, logdet.shape[0] - 1)
            nis = -2.0 * loglik[g, k, 0] - logdet[row] - c5
            use = held[g, nis_method, k] == 0
            for c in range(y.shape[2]):
                if y[g, k, c] != y[g, k, c]:
                    use = False
            if use:
                r = (1.0 - beta) * r + beta * nis
            settled = k0[g] + k + 1 >= window
            up = settled and (not f) and r > bound
            down = f and r <= bound
            fit_kind[g, k] = 1 if up else 2 if down else 0
            fit_value[g, k] = r
            if up or down:
                fits += 1
            f = (f or up) and not down
        running[g] = r
        flagged[g] = f
    return changes, fits


class SharedPath:
    """The compiled loops and the buffers of one stream's shared path; ``usable`` is False
    without numba or for an SVM pipeline of another layout (the numpy path runs)."""

    def __init__(self, core):
        model = core.svm
        self.usable = (compiled.enabled() and isinstance(model, svm_module.PosteriorModel)
                       and model.support.shape[1] == 5)
        if not self.usable:
            return
        from pumpdiag_cli.diagnosis import recursion_kernels, svm_kernels

        # the bank's loop for a batch of n pumps (bank_kernels.means_loop: 16 or 64 lanes)
        self.means = lambda n: compiled.jit(bank_kernels.means_loop(n))
        self.recursion = compiled.jit(recursion_kernels._recursion)
        self.post = compiled.jit(_post)
        self.distances, self.proba = svm_kernels.compiled_loops()
        self.layout = svm_module._pair_layout(model)
        self.classes = np.asarray(model.classes)
        self.all_classes = bool(np.array_equal(self.classes, np.arange(core.m)))
        self.counts = [np.full((0, 0), -1, dtype=np.int64) for _ in range(5)]
        self.no_white = np.empty((0, 0, 0))
        self.no_extra = np.empty((0, 0, 0, 0))
        self.methods = np.asarray(core.event_methods, dtype=np.int64)
        self._alphas: dict[int, np.ndarray] = {}
        self.c5 = 5 * LOG_2PI

    def alphas(self, core, G: int) -> np.ndarray:
        a = self._alphas.get(G)
        if a is None:
            a = self._alphas[G] = np.ascontiguousarray(np.broadcast_to(core.rec_alphas, (G, len(core.rec_alphas))))
        return a

    def svm_posterior(self, core, features: np.ndarray) -> np.ndarray:
        """:func:`svm.posterior` of (G, n, 5) residual features, as its compiled path computes it."""
        model = core.svm
        flat = np.ascontiguousarray(features.reshape(-1, 5))
        if len(flat) > svm_module.COMPILED_BLOCK:
            proba = svm_module._predict_proba_compiled(model, flat, svm_module.COMPILED_BLOCK)
        else:
            layout = self.layout
            K = np.empty((len(model.support), len(flat)))
            self.distances(flat, model.mean, model.scale, layout.support_t, model.gamma, K)
            np.exp(K, out=K)
            proba = np.empty((len(flat), len(self.classes)))
            self.proba(K, layout.ptr, layout.sv, layout.coef, layout.first, layout.second, model.intercept,
                       model.slope, model.offset, proba)
        if not self.all_classes:
            out = np.zeros((len(flat), core.m))
            out[:, self.classes] = proba
            proba = out
        return proba.reshape(*features.shape[:-1], core.m)


def diagnose_shared(path: SharedPath, core, fleet, sel, y: np.ndarray, k0: np.ndarray, n: int, features):
    """The shared path of :func:`stream._diagnose_group` for the pumps ``sel`` (a slice or
    the slots), their samples ``y`` (G, n, 5) from step ``k0``: the fleet's arrays updated;
    returns (loglik, p, assessed, held, before, changes, fit_kind, fit_value, fits)."""
    G = y.shape[0]
    m = core.m
    row, rec = core.cov.rows(int(k0[0]), n)
    x = np.ascontiguousarray(fleet.x[sel])
    loglik = np.empty((G, n, core.H.shape[0]))
    residual = np.empty((G, n, 5))
    innovations = methods.needs_innovations(core)
    white = np.empty((G, n, 5)) if innovations else path.no_white
    total = path.means(len(y))(y, core.H, core.b, rec["K"], rec["whiten"], rec["logdet"], row, x, loglik, residual,
                       white, innovations)
    if not (math.isfinite(total) or bool(np.isfinite(loglik).all())):
        raise NumericalError("the filter bank produced non-finite log-likelihoods; check the filter tuning "
                             "(Q, R, initial covariance) and the measurement scale")
    if not isinstance(sel, slice):
        fleet.x[sel] = x
    p_svm = path.svm_posterior(core, features(core, fleet, sel, residual, k0))
    A = len(core.rec_alphas)
    p_mm, p_fused, last = np.empty((G, A, n, m)), np.empty((G, A, n, m)), np.empty((G, A, m))
    path.recursion(loglik, p_svm, path.alphas(core, G), float(core.floor), bool(core.feedback),
                   np.ascontiguousarray(fleet.prior[sel]), True, p_mm, p_fused, last, False, -1, 0, 0.5, *path.counts)
    fleet.prior[sel] = last
    if core.extra.size:   # IMM, log-linear, the detectors (:mod:`.methods`)
        sd = np.broadcast_to(rec["sd"][row, 0][None], y.shape) if innovations else None
        pe = methods.probabilities(core, fleet, sel, loglik, p_svm, p_fused[:, 0], white if innovations else None,
                                   sd, residual)
    else:
        pe = path.no_extra
    J = A + 1 + core.extra.size
    p = np.empty((G, J, n, m))
    assessed, held = np.empty((G, J, n), np.int64), np.empty((G, J, n), np.int64)
    before = np.empty((G, J), np.int64)
    fit_kind, fit_value = np.empty((G, n), np.int8), np.empty((G, n))
    confirm, window, clear = core.alarm
    state = [np.ascontiguousarray(getattr(fleet, name)[sel]) for name in
             ("recent", "normal_run", "alarmed", "value", "held", "held_p", "alarms", "nis", "misfit")]
    beta = 2.0 / (core.monitor.nis_window + 1.0)
    changes, fits = path.post(p_fused, p_svm, pe, float(core.threshold), *state[:4], int(confirm), int(clear), state[4],
                              state[5], path.methods, state[6], loglik, y, core.logdet0,
                              np.ascontiguousarray(k0, dtype=np.int64), int(core.monitor.nis_window), beta,
                              float(core.nis_bound), path.c5, int(core.event_methods[0]), state[7], state[8],
                              p, assessed, held, before, fit_kind, fit_value)
    if not isinstance(sel, slice):
        for name, value in zip(("recent", "normal_run", "alarmed", "value", "held", "held_p", "alarms", "nis",
                                "misfit"), state):
            getattr(fleet, name)[sel] = value
    return loglik, p, assessed, held, before, changes, fit_kind, fit_value, fits


def run(path: SharedPath, core, fleet, slots, sel, y, seqs, labels, k0, n: int, out, keep: bool,
        features) -> np.ndarray:
    """:func:`stream._diagnose_group` on the shared path: the fleet updated, the events (and,
    with ``keep``, the probability rows) appended to ``out``; returns the Eq. 13 states
    (G, methods, n), for the severity filters."""
    from pumpdiag_cli.monitor import events as ev
    from pumpdiag_cli.monitor import fit

    path.methods = np.asarray(core.event_methods, dtype=np.int64)
    loglik, p, assessed, held, before, changes, fit_kind, fit_value, fits = diagnose_shared(
        path, core, fleet, sel, y, k0, n, features)
    if changes:
        ev.transitions(core, [fleet.ids[s] for s in slots], before, held, p, seqs, labels, k0, out.events)
    if fits:
        bound = float(core.nis_bound)
        for g, i in zip(*np.nonzero(fit_kind)):
            up = fit_kind[g, i] == 1
            out.events.append(ev.event("model_misfit" if up else "model_fits", fleet.ids[slots[g]], int(seqs[g, i]),
                                       int(k0[g] + i), labels[g][i], nis=float(fit_value[g, i]), bound=bound,
                                       message="model no longer fits: recalibrate" if up else "back within its band"))
    every = core.monitor.report_every
    if every:
        ev.status(core, fleet, slots, held, p, seqs, labels, k0, every, out.events)
    fit.advance(core, fleet, slots, sel, y, held, k0, seqs, labels, out.events)   # diagnose's model-fit check
    if keep:
        ev.probability_rows(core, [fleet.ids[s] for s in slots], p, assessed, held, labels, k0, out.probabilities)
    fleet.steps[sel] = k0 + n
    out.p = p   # the methods' probabilities, for the candidates' weights (:mod:`.candidates`)
    return assessed
