"""The streaming diagnosis, pure: the fleet's state and the records that arrived in, the new
state and the events out (:func:`advance`).

Each sample goes through the numerical steps of ``diagnose``: the fast bank continued from
the pump's :class:`fastbank.BankState` (on the shared path the steady-state covariance index
is the pump's step count, so the same covariance rows are used), the SVM posterior of the
normal model's residual (with ``svm.residual_window``'s mean carried across batches), the
recursion continued from its last prior, Eq. 13 and the alarm logic (:mod:`.alarm`). The
samples that arrived together are one batch per set of pumps at the same place in their
covariance recursion (a fleet in step is one set): every pump of a set goes through one
call of each stage, vectorised over pumps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pumpdiag_cli.config import Config, method_label
from pumpdiag_cli.diagnosis.probability import assess, initial_prior, mm_recursion
from pumpdiag_cli.diagnosis.svm import posterior, posterior_model
from pumpdiag_cli.errors import NumericalError
from pumpdiag_cli.experiments.pipeline import single_model_set, without_missing
from pumpdiag_cli.filters import bank_kernels
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.fastbank import BankState, covariances, run_fast_bank
from pumpdiag_cli.filters.ukf import LOG_2PI
from pumpdiag_cli.monitor import events as ev
from pumpdiag_cli.monitor import fastpath, fit
from pumpdiag_cli.monitor import methods as mth
from pumpdiag_cli.monitor import prognosis as prog
from pumpdiag_cli.monitor import severity as sev
from pumpdiag_cli.monitor.alarm import AlarmState, initial_alarm, run_held
from pumpdiag_cli.monitor.parse import Record
from pumpdiag_cli.pump.model import affine_form, measurement_model, nominal_measurement

#: Samples of a new pump held back for the unit check before its first step (as files need).
UNIT_CHECK_SAMPLES = 30
PENDING, ACTIVE, REFUSED = 0, 1, 2


class Core:
    """What the config and the SVM fix for every pump: models, tuning, covariance rows,
    methods. Holds no pump's state."""

    def __init__(self, config: Config, svm_model: Any, methods: list[int] | None = None,
                 extra: list[str] | None = None):
        self.config = config
        model_set = single_model_set(config)
        self.states = model_set.states
        self.m = model_set.size
        self.models = measurement_model(model_set.thetas, config.pump)
        self.tuning = filter_tuning(config)
        self.cov = covariances(self.models, self.tuning)
        self.H, self.b = (np.ascontiguousarray(a) for a in affine_form(self.models))
        self.svm = posterior_model(svm_model)
        d = config.diagnosis
        self.floor, self.feedback, self.threshold = d.floor, d.feedback, d.threshold
        self.rec_alphas = np.array([1.0, *d.alpha_p])
        #: IMM, log-linear and the detectors (:mod:`.methods`): ``extra``, default diagnosis.methods'
        self.extra = mth.methods_core(config, mth.extra_names(config) if extra is None else list(extra))
        self.labels = [("MM", 1.0), ("SVM", 0.0), *(("SVM-MM", float(a)) for a in d.alpha_p), *self.extra.labels]
        #: the methods whose alarms are events (indices into ``labels``): SVM-MM at the first α_p
        self.event_methods = list(methods) if methods is not None else [2]
        self.alarm = (d.alarm.confirm_steps, d.alarm.window, d.alarm.clear_steps)
        self.window = config.svm.residual_window
        self.nominal = nominal_measurement(config.pump)
        self.names = {"S0": "normal", **{k: f.name for k, f in config.faults.items()}}
        self.expected_nis = _expected_nis(self)
        self.monitor = config.monitor
        #: log|P_yy| of the normal model at each row of the covariance recursion (to its steady state)
        self.logdet0 = np.ascontiguousarray(self.cov.rows(0, 1)[1]["logdet"][:, 0])
        self.nis_bound = config.monitor.nis_ratio * self.expected_nis
        #: the shared path's compiled calls (:mod:`.fastpath`), made on first use
        self.fast: fastpath.SharedPath | None = None
        #: the severity filters' constants (None: prognosis.write off), :mod:`.severity`
        self.severity = sev.severity_core(config, self.states)
        #: the degradation models and the candidates (None: neither), :mod:`.prognosis`
        self.prognosis = prog.prognosis_core(config, self.severity)
        #: the verdict method's index, whose alarms the model-fit check leaves out (:mod:`.fit`)
        self.fit_method = fit.verdict_index(self)

    def label(self, j: int) -> str:
        return method_label(*self.labels[j])


def _expected_nis(core: Core) -> float:
    """E[wᵀw] of the normal filter in its steady state when the data's noise is the
    configured sensor noise: tr(S⁻¹ (S − R + R_data)), with S the filter's P_yy."""
    core.cov.extend(10_000)
    whiten = core.cov.rows(0, 1)[1]["whiten"][-1, 0]         # C⁻¹, S = C Cᵀ
    S_inv = whiten.T @ whiten
    sigma = np.broadcast_to(np.asarray(core.config.noise.relative_sigma, dtype=float), (5,))
    R_data = np.diag((sigma * core.nominal) ** 2)
    S = np.linalg.inv(S_inv)
    S = 0.5 * (S + S.T)
    return float(np.trace(S_inv @ (S - core.tuning.R + R_data)))


@dataclass
class Fleet:
    """Every pump's state (row i of each array is pump ``ids[i]``); consumed by :func:`advance`."""

    ids: list[str] = field(default_factory=list)
    status: np.ndarray = None          # (P,) PENDING, ACTIVE or REFUSED
    steps: np.ndarray = None           # (P,) steps filtered
    general: np.ndarray = None         # (P,) bool: own covariances (after a missing channel)
    x: np.ndarray = None               # (P, M, 3) the filters' posterior means
    P: np.ndarray = None               # (P, M, 3, 3) their covariances where ``general``
    prior: np.ndarray = None           # (P, A, m) the recursion's next prior, A = 1 + len(α_p)
    tail: np.ndarray = None            # (P, L − 1, 5) the normal filter's last residuals
    recent: np.ndarray = None          # (P, methods, n) alarm logic, see :class:`AlarmState`
    normal_run: np.ndarray = None
    alarmed: np.ndarray = None
    value: np.ndarray = None
    held: np.ndarray = None            # (P, methods) the held state of the last step
    held_p: np.ndarray = None          # (P, methods) its probability there
    alarms: np.ndarray = None          # (P,) alarms raised by the event methods
    last_time: np.ndarray = None       # (P,) the last accepted time (NaN: none yet)
    dropped: np.ndarray = None         # (P,) samples dropped
    nis: np.ndarray = None             # (P,) running mean NIS of the best model
    misfit: np.ndarray = None          # (P,) bool: model_misfit reported, not yet back in band
    sev_x: np.ndarray = None           # (P, faults, models, 5) the severity filters (:mod:`.severity`)
    sev_P: np.ndarray = None           # (P, faults, models, 5, 5)
    sev_mu: np.ndarray = None          # (P, faults, models) their IMM's log model probabilities
    sev_on: np.ndarray = None          # (P, faults) bool: the fault's filter has started
    sev_last: np.ndarray = None        # (P, methods) the last definite Eq. 13 state (−1: none yet)
    sev_reached: np.ndarray = None     # (P, methods, faults) the step ŝ first reached the limit (−1)
    sev_t0: np.ndarray = None          # (P,) the first sample's time (the mean Δt of the RUL's time)
    deg_x: np.ndarray = None           # (P, faults, models, IMM models, 5) prognosis.models' filters (:mod:`.prognosis`)
    deg_P: np.ndarray = None           # (P, faults, models, IMM models, 5, 5)
    deg_mu: np.ndarray = None          # (P, faults, models, IMM models) their IMMs' log model probabilities
    deg_logw: np.ndarray = None        # (P, faults, models) the models' log weights
    cand_after: np.ndarray = None      # (P, methods) bool: an alarm raised (:mod:`.candidates`)
    cand_open: np.ndarray = None       # (P, methods) bool: the candidates' window open at the last step
    cand_logw: np.ndarray = None       # (P, faults) the candidates' own log weights
    pending: list = field(default_factory=list)   # per pump: [(seq, time, label, y, gap)] before the unit check
    seq: int = 0                       # records read so far (each record's number)
    unassigned_dropped: int = 0        # dropped lines that named no pump

    @classmethod
    def empty(cls, core: Core) -> Fleet:
        f = cls()
        n_methods, a = len(core.labels), len(core.rec_alphas)
        f.status, f.steps, f.general = np.zeros(0, np.int8), np.zeros(0, np.int64), np.zeros(0, bool)
        f.x, f.P = np.zeros((0, core.m, 3)), np.zeros((0, core.m, 3, 3))
        f.prior, f.tail = np.zeros((0, a, core.m)), np.zeros((0, core.window - 1, 5))
        alarm = initial_alarm((0, n_methods), core.alarm[1])
        f.recent, f.normal_run, f.alarmed, f.value = alarm
        f.held, f.held_p, f.alarms = np.zeros((0, n_methods), np.int64), np.zeros((0, n_methods)), np.zeros(0, np.int64)
        f.last_time, f.dropped = np.zeros(0), np.zeros(0, np.int64)
        f.nis, f.misfit = np.zeros(0), np.zeros(0, bool)
        for name, rows in {**sev.initial(core, 0), **prog.initial(core, 0), **mth.initial(core, 0),
                           **fit.initial(core, 0)}.items():
            setattr(f, name, rows)
        return f

    def index(self) -> dict[str, int]:
        return {p: i for i, p in enumerate(self.ids)}

    def join(self, core: Core, new: list[str]) -> None:
        """Add pumps, each starting from the tuning's x₀, P₀ and the initial prior."""
        k = len(new)
        if not k:
            return
        n_methods = len(core.labels)
        self.ids += new
        self.pending += [[] for _ in new]
        grow = {
            "status": np.full(k, PENDING, np.int8), "steps": np.zeros(k, np.int64), "general": np.zeros(k, bool),
            "x": np.broadcast_to(core.tuning.x0, (k, core.m, 3)), "P": np.broadcast_to(core.tuning.P0, (k, core.m, 3, 3)),
            "prior": np.broadcast_to(initial_prior(core.m, core.floor), (k, len(core.rec_alphas), core.m)),
            "tail": np.zeros((k, core.window - 1, 5)), "held": np.zeros((k, n_methods), np.int64),
            "held_p": np.zeros((k, n_methods)), "alarms": np.zeros(k, np.int64),
            "last_time": np.full(k, np.nan), "dropped": np.zeros(k, np.int64),
            "nis": np.full(k, core.expected_nis), "misfit": np.zeros(k, bool),
        }
        grow.update(initial_alarm((k, n_methods), core.alarm[1])._asdict())
        grow.update(sev.initial(core, k))
        grow.update(prog.initial(core, k))
        grow.update(mth.initial(core, k))
        grow.update(fit.initial(core, k))
        for name, rows in grow.items():
            setattr(self, name, np.concatenate([getattr(self, name), rows]))


class Output:
    """What one call of :func:`advance` produced: events (ordered by the record they came
    from) and, when asked for, every sample's probabilities for the history."""

    def __init__(self):
        self.events: list[dict] = []
        self.probabilities: list[tuple] = []
        #: the last group's probabilities (G, methods, n, states), for the candidates' weights
        self.p: np.ndarray | None = None


def advance(core: Core, fleet: Fleet, records: list[Record], keep_probabilities: bool = False) -> Output:
    """Take ``records`` (in arrival order) into ``fleet`` (updated in place); the events."""
    out = Output()
    index = fleet.index()
    new = list(dict.fromkeys(r.pump for r in records if r.pump is not None and r.pump not in index))
    fleet.join(core, new)
    index.update({p: len(fleet.ids) - len(new) + i for i, p in enumerate(new)})
    first = {}
    for i, r in enumerate(records):
        if r.pump in index and r.pump not in first and index[r.pump] >= len(fleet.ids) - len(new):
            first[r.pump] = (fleet.seq + i, r.label)
    for p in new:
        out.events.append(ev.event("pump_joined", p, first[p][0], None, first[p][1]))
    accepted: dict[int, list] = {}
    for r in records:
        seq = fleet.seq
        fleet.seq += 1
        slot = index.get(r.pump) if r.pump is not None else None
        if slot is None:
            fleet.unassigned_dropped += 1
            out.events.append(ev.dropped(None, seq, r.label, r.problem or "unreadable"))
            continue
        if r.problem is None and r.time is not None and not math.isnan(fleet.last_time[slot]):
            last = fleet.last_time[slot]
            if r.time == last:
                r = r._replace(problem=f"duplicate time {r.label} (the last sample's)")
            elif r.time < last:
                r = r._replace(problem=f"time {r.label} goes backwards (before the last sample's)")
        if r.problem is not None:
            fleet.dropped[slot] += 1
            out.events.append(ev.dropped(r.pump, seq, r.label, r.problem))
            continue
        if r.time is not None:
            fleet.last_time[slot] = r.time
        if fleet.status[slot] == REFUSED:
            fleet.dropped[slot] += 1
            continue
        if r.channels_dropped:
            out.events.append(ev.dropped(r.pump, seq, r.label, r.channels_dropped, step=None, channels=True))
        accepted.setdefault(slot, []).append((seq, r.time, r.label, r.y, r.channels_dropped is not None))
    ready: dict[int, list] = {}
    for slot, samples in accepted.items():
        if fleet.status[slot] == ACTIVE:
            ready[slot] = samples
            continue
        buffer = fleet.pending[slot]
        buffer += samples
        if len(buffer) < UNIT_CHECK_SAMPLES:
            continue
        fleet.pending[slot] = []
        refused, text = ev.unit_check(core, np.stack([s[3] for s in buffer]))
        if refused:
            fleet.status[slot] = REFUSED
            fleet.dropped[slot] += len(buffer)
            out.events.append(ev.event("wrong_units", fleet.ids[slot], buffer[-1][0], None, buffer[-1][2],
                                       message=text, samples_dropped=len(buffer)))
            continue
        if text:
            out.events.append(ev.event("units_warning", fleet.ids[slot], buffer[0][0], None, buffer[0][2],
                                       message=text))
        fleet.status[slot] = ACTIVE
        ready[slot] = buffer
    # a pump's samples before its first missing channel on the shared path, the rest on its own
    # covariances: where the switch falls does not depend on how the samples were batched
    later: dict[int, list] = {}
    for slot, samples in list(ready.items()):
        if not fleet.general[slot]:
            gap = next((i for i, s in enumerate(samples) if s[4]), None)   # s[4]: a channel is missing
            if gap is not None:
                later[slot] = samples[gap:]
                if gap:
                    ready[slot] = samples[:gap]
                else:
                    del ready[slot]
    for part in (ready, later):
        for slots, rows in _groups(core, fleet, part):
            _diagnose_group(core, fleet, slots, [part[s] for s in slots], rows, out, keep_probabilities)
    out.events.sort(key=lambda e: e["seq"])
    return out


def _groups(core: Core, fleet: Fleet, ready: dict[int, list]):
    """Pumps whose samples can go through one call: the same number of samples, the same
    covariance rows (shared path) or own covariances, and missing channels or not."""
    groups: dict[tuple, list[int]] = {}
    steady = core.cov.steady
    last_row = len(core.cov) - 1
    for slot, samples in ready.items():
        k = int(fleet.steps[slot])
        if fleet.general[slot] or any(s[4] for s in samples):
            key = (True, -1, len(samples))
        else:
            key = (False, min(k, last_row) if steady and k > last_row else k, len(samples))
        groups.setdefault(key, []).append(slot)
    for (general, _, n), slots in groups.items():
        yield np.sort(np.array(slots)), (general, n)


def _diagnose_group(core: Core, fleet: Fleet, slots: np.ndarray, samples: list[list], kind: tuple,
                    out: Output, keep: bool) -> None:
    general, n = kind
    y = np.array([[s[3] for s in pump] for pump in samples])            # (G, n, 5)
    seqs = np.array([[s[0] for s in pump] for pump in samples])
    labels = [[s[2] for s in pump] for pump in samples]
    # the pumps as a slice when they are all of them, in order (a fleet in step, one pump):
    # views instead of copies of every array gathered and scattered below
    sel = slice(None) if len(slots) == len(fleet.ids) and bool((slots == np.arange(len(slots))).all()) else slots
    k0 = fleet.steps[sel].copy()
    if not general:
        if core.fast is None:
            core.fast = fastpath.SharedPath(core)
        if core.fast.usable:
            assessed = fastpath.run(core.fast, core, fleet, slots, sel, y, seqs, labels, k0, n, out, keep, _features)
            if core.severity is not None:
                prog.advance(core, fleet, slots, sel, y, samples, assessed, out.p, seqs, labels, k0, out.events)
            return
    innovations = mth.needs_innovations(core)
    if general:
        P = np.where(fleet.general[sel, None, None, None], fleet.P[sel],
                     np.stack([_shared_P(core, int(k)) for k in k0]))
        state = BankState(fleet.x[sel], P, int(k0[0]))
        bank = run_fast_bank(y, core.models, core.tuning, shared=False, state=state, innovations=innovations)
        fleet.general[sel] = True
        fleet.P[sel] = bank.state.P
        fleet.x[sel] = bank.state.x
        loglik, residual, white, sd = bank.loglik, bank.residual_normal, bank.white_normal, bank.sd_normal
    else:   # the shared path's own kernel (run_fast_bank's), on the pump's rows of the recursion
        row, rec = core.cov.rows(int(k0[0]), n)
        x = np.ascontiguousarray(fleet.x[sel])
        loglik, residual, white, finite = bank_kernels.shared_means(y, core.H, core.b, rec["K"], rec["whiten"],
                                                                    rec["logdet"], row, x, innovations)
        sd = np.broadcast_to(rec["sd"][row, 0][None], y.shape) if innovations else None
        if not finite:
            raise NumericalError("the filter bank produced non-finite log-likelihoods; check the filter tuning "
                                 "(Q, R, initial covariance) and the measurement scale")
        fleet.x[sel] = x
    features = _features(core, fleet, sel, residual, k0)
    p_svm = posterior(core.svm, features, core.m)
    rec = mm_recursion(loglik, core.floor, without_missing(p_svm, y), core.rec_alphas, core.feedback,
                       prior=fleet.prior[sel])   # a sample missing a channel: no SVM evidence, as in diagnose
    fleet.prior[sel] = rec.prior
    p = np.concatenate([rec.p_fused[:, :1], p_svm[:, None], rec.p_fused[:, 1:]], axis=1)   # (G, methods, n, m)
    if core.extra.size:   # IMM, log-linear, the detectors (:mod:`.methods`)
        extra = mth.probabilities(core, fleet, sel, loglik, p_svm, rec.p_fused[:, 0], white, sd, residual)
        p = np.concatenate([p, extra], axis=1)
    assessed = assess(p, core.threshold)
    alarm = AlarmState(fleet.recent[sel], fleet.normal_run[sel], fleet.alarmed[sel], fleet.value[sel])
    alarm, held = run_held(alarm, assessed, *core.alarm)
    fleet.recent[sel], fleet.normal_run[sel], fleet.alarmed[sel], fleet.value[sel] = alarm
    before = fleet.held[sel].copy()
    fleet.held[sel] = held[..., -1]
    last = held[..., -1]
    fleet.held_p[sel] = np.where(last < 0, p[:, :, -1].max(axis=-1),
                                   np.take_along_axis(p[:, :, -1], np.maximum(last, 0)[..., None], axis=-1)[..., 0])
    methods = core.event_methods
    full = np.concatenate([before[:, methods, None], held[:, methods]], axis=-1)
    fleet.alarms[sel] += ((full[..., 1:] != 0) & (full[..., :-1] == 0)).sum(axis=(1, 2))
    ev.transitions(core, [fleet.ids[s] for s in slots], before, held, p, seqs, labels, k0, out.events)
    _model_fit(core, fleet, slots, sel, loglik, y, held, k0, seqs, labels, out.events)
    every = core.monitor.report_every
    if every:
        ev.status(core, fleet, slots, held, p, seqs, labels, k0, every, out.events)
    fit.advance(core, fleet, slots, sel, y, held, k0, seqs, labels, out.events)   # diagnose's model-fit check
    if core.severity is not None:   # after the status events, as on the fast path
        prog.advance(core, fleet, slots, sel, y, samples, assessed, p, seqs, labels, k0, out.events)
    if keep:
        ev.probability_rows(core, [fleet.ids[s] for s in slots], p, assessed, held, labels, k0, out.probabilities)
    fleet.steps[sel] = k0 + n


def _shared_P(core: Core, k: int) -> np.ndarray:
    """The shared covariances after ``k`` steps (P₀ before the first)."""
    return core.cov.posterior(k - 1) if k else np.broadcast_to(core.tuning.P0, (core.m, 3, 3))


def _features(core: Core, fleet: Fleet, slots, residual: np.ndarray, k0: np.ndarray) -> np.ndarray:
    """:func:`pipeline.svm_features` of the run so far, for this batch's steps only: the
    mean of the last L residuals (fewer at the run's start), the last L − 1 carried over."""
    L = core.window
    if L == 1:
        return residual
    n = residual.shape[1]
    joined = np.concatenate([fleet.tail[slots], residual], axis=1)     # (G, L − 1 + n, 5)
    c = np.concatenate([np.zeros_like(joined[:, :1]), np.cumsum(joined, axis=1)], axis=1)
    sums = c[:, L:L + n] - c[:, :n]
    count = np.minimum(k0[:, None] + np.arange(1, n + 1)[None], L)[..., None]
    fleet.tail[slots] = joined[:, joined.shape[1] - (L - 1):]
    return sums / count


def _model_fit(core: Core, fleet: Fleet, slots, sel, loglik, y, held, k0, seqs, labels, events) -> None:
    """The running mean NIS of the normal model while the pump is held normal (an exponential
    mean over ``monitor.nis_window`` samples; the held state of the first event method):
    ``model_misfit`` when it exceeds ``monitor.nis_ratio`` × what the filters expect of the
    configured sensor noise, ``model_fits`` when it is back. A pump judged healthy whose
    healthy model's innovations are that large is not the pump the model describes
    (during a fault's ramp no model of the bank fits, so the check waits while an alarm is held).
    wᵀw = −2 log f − log|P_yy| − 5 log 2π with the shared rows' log|P_yy| (after a missing
    channel the steady one: the filters return to it within a window)."""
    window = core.monitor.nis_window
    beta = 2.0 / (window + 1.0)
    n = loglik.shape[1]
    logdet = core.logdet0
    index = np.minimum(k0[:, None] + np.arange(n)[None], len(logdet) - 1)       # (G, n)
    nis = -2.0 * loglik[..., 0] - logdet[index] - 5 * LOG_2PI                  # (G, n)
    use = ~np.isnan(y).any(axis=-1) & (held[:, core.event_methods[0]] == 0)
    bound = core.nis_bound
    running = fleet.nis[sel].copy()
    flagged = fleet.misfit[sel].copy()
    for i in range(n):
        running = np.where(use[:, i], (1.0 - beta) * running + beta * nis[:, i], running)
        settled = k0 + i + 1 >= window
        up = settled & ~flagged & (running > bound)
        down = flagged & (running <= bound)
        for g in np.flatnonzero(up | down):
            kind = "model_misfit" if up[g] else "model_fits"
            events.append(ev.event(kind, fleet.ids[slots[g]], int(seqs[g, i]), int(k0[g] + i), labels[g][i],
                                   nis=float(running[g]), bound=float(bound),
                                   message="model no longer fits: recalibrate" if up[g] else "back within its band"))
        flagged = (flagged | up) & ~down
    fleet.nis[sel] = running
    fleet.misfit[sel] = flagged
