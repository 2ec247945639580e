"""A verdict a user can act on: the held state of each step, alarm episodes and one summary
per run and method. Pure: arrays in, arrays out, vectorised over any leading axes (runs,
methods); only the alarm logic's hysteresis walks the steps, for all rows at once.

States are indices into the model set (0 = normal) and −1 = "unknown" (no state above the
threshold, Eq. 13). The *assessed* state is Eq. 13's; the *held* state is what the alarm
logic reports. With the logic off (the paper) the held state is the assessed one.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pumpdiag_cli.diagnosis.metrics import first_step, single_fault_metrics

NORMAL = 0
UNKNOWN = -1


def held_states(assessed: np.ndarray, confirm: int = 1, window: int | None = None, clear: int = 1) -> np.ndarray:
    """The held state of each step under k-of-n confirmation with hysteresis.

    ``assessed`` (..., steps) int, Eq. 13's state (−1 unknown). The held state starts normal.
    - From normal, an alarm is raised once a non-normal state was assessed on at least
      ``confirm`` (k) of the last ``window`` (n, default k) steps; it holds the state assessed
      now if that state itself was seen k times in the window, else "unknown".
    - While an alarm is held, a change to another fault or to "unknown" needs that state on k
      of the last n steps (a one-step dip to "unknown" is not a change); the alarm clears back
      to normal only after ``clear`` (m) normal steps in a row.
    k = n = m = 1 gives the assessed state unchanged (the paper).
    """
    assessed = np.asarray(assessed)
    window = confirm if window is None else window
    if confirm == window == clear == 1:
        return assessed.copy()
    steps = assessed.shape[-1]
    k = np.arange(steps)

    def in_window(mask: np.ndarray) -> np.ndarray:
        """How many of the last ``window`` steps (this one included) satisfy ``mask``."""
        c = np.cumsum(mask, axis=-1)
        lagged = np.concatenate([np.zeros_like(c[..., :window]), c[..., :-window]], axis=-1)[..., :steps]
        return c - lagged

    own = np.zeros(assessed.shape, dtype=int)           # times the assessed state was seen in the window
    for state in np.unique(assessed):
        is_state = assessed == state
        own = np.where(is_state, in_window(is_state), own)
    abnormal = in_window(assessed != NORMAL)
    last_abnormal = np.maximum.accumulate(np.where(assessed != NORMAL, k, -1), axis=-1)
    normal_run = k - last_abnormal                        # normal steps in a row up to k

    confirmed = (assessed != NORMAL) & (own >= confirm)
    can_raise = (assessed != NORMAL) & (abnormal >= confirm)   # from normal: an alarm is due
    can_clear = normal_run >= clear                            # while alarmed: back to normal
    # Alarmed, the held state is the last confirmed one; from normal, an alarm starts at the
    # next step that can raise one and lasts until the next step after it that can clear it.
    # So only the alarms' starts and ends are sequential: walk them, for every row at once.
    lead = assessed.shape[:-1]
    rows = int(np.prod(lead, dtype=int))
    width = steps + 1
    raises = np.flatnonzero(can_raise.reshape(rows, steps))
    raises = raises // steps * width + raises % steps          # as row·(steps+1) + step
    clears = np.flatnonzero(can_clear.reshape(rows, steps))
    clears = clears // steps * width + clears % steps
    row = np.arange(rows)
    pos = np.zeros(rows, dtype=np.int64)                       # where each row looks next
    marks = np.zeros(rows * width + 1, dtype=np.int64)
    while len(row):
        start = _next_event(raises, row * width + pos, (row + 1) * width)
        found = start >= 0
        row, pos, start = row[found], pos[found], start[found]
        if not len(row):
            break
        stop = _next_event(clears, start + 1, (row + 1) * width)
        stop = np.where(stop >= 0, stop, (row + 1) * width - 1)  # never cleared: alarmed to the end
        np.add.at(marks, start, 1)
        np.add.at(marks, stop, -1)
        pos = stop + 1 - row * width
        keep = pos < steps
        row, pos = row[keep], pos[keep]
    alarmed = np.cumsum(marks[:-1]).reshape(rows, width)[:, :steps] > 0
    started = (marks[:-1].reshape(rows, width)[:, :steps] > 0)
    a = assessed.reshape(rows, steps)
    value = np.where(started & ~confirmed.reshape(rows, steps), UNKNOWN, a)
    valid = started | confirmed.reshape(rows, steps)
    last = np.maximum.accumulate(np.where(valid, k, 0), axis=-1)
    held = np.where(alarmed, np.take_along_axis(value, last, axis=-1), NORMAL)
    return held.reshape(assessed.shape).astype(assessed.dtype)


def _next_event(events: np.ndarray, start: np.ndarray, stop: np.ndarray) -> np.ndarray:
    """The first of the sorted ``events`` in [start, stop) of each row, −1 if none."""
    i = np.searchsorted(events, start)
    hit = np.where(i < len(events), events[np.minimum(i, len(events) - 1)], -1) if len(events) else \
        np.full(len(start), -1)
    return np.where((hit >= start) & (hit < stop), hit, -1)


def decision_p(state: np.ndarray, n_states: int) -> np.ndarray:
    """Probabilities that say exactly ``state`` (..., steps): 1 for the held state, 0 for the
    others, all 0 for "unknown". Eq. 13 applied to them gives ``state`` back, so the metric
    code of :mod:`metrics` measures a held-state sequence as it measures probabilities."""
    return (np.asarray(state)[..., None] == np.arange(n_states)).astype(float)


def held_p(p: np.ndarray, state: np.ndarray) -> np.ndarray:
    """The probability of the held state at each step (..., steps); for "unknown", the
    largest probability of any state (how close the best one came to the threshold)."""
    index = np.maximum(state, 0)[..., None]
    own = np.take_along_axis(p, index, axis=-1)[..., 0]
    return np.where(state == UNKNOWN, p.max(axis=-1), own)


class Episodes(NamedTuple):
    """Alarm episodes: maximal stretches of one non-normal held state, in row then step order."""

    row: np.ndarray     # (E,) index into the flattened leading axes
    alarm: np.ndarray   # (E,) 1-based number of the alarm (a stretch away from normal) within its row
    start: np.ndarray   # (E,) first step
    end: np.ndarray     # (E,) last step (inclusive)
    state: np.ndarray   # (E,) the state held (−1 unknown)
    peak_p: np.ndarray  # (E,) the largest probability of that state over the episode


def episodes(held: np.ndarray, p: np.ndarray) -> Episodes:
    """The alarm episodes of ``held`` (..., steps), leading axes flattened row-major.
    ``p`` (..., steps, m) gives each episode's peak probability (see :func:`held_p`)."""
    steps = held.shape[-1]
    h = held.reshape(-1, steps)
    q = held_p(p, held).reshape(-1, steps)
    before = np.concatenate([np.full((len(h), 1), NORMAL, dtype=h.dtype), h[:, :-1]], axis=1)
    after = np.concatenate([h[:, 1:], np.full((len(h), 1), NORMAL, dtype=h.dtype)], axis=1)
    alarm_on = h != NORMAL
    row, start = np.nonzero(alarm_on & (h != before))
    _, end = np.nonzero(alarm_on & (h != after))
    alarm_number = np.cumsum(alarm_on & (before == NORMAL), axis=1)
    flat = np.append(q.reshape(-1), 0.0)
    bounds = np.empty(2 * len(row), dtype=np.int64)
    bounds[0::2] = row * steps + start
    bounds[1::2] = row * steps + end + 1
    peak = np.maximum.reduceat(flat, bounds)[0::2] if len(row) else np.zeros(0)
    return Episodes(row, alarm_number[row, start], start, end, h[row, start], peak)


class Verdict(NamedTuple):
    """One verdict per row of the leading axes (no truth needed)."""

    first_alarm: np.ndarray     # first step with an alarm held (−1 never)
    isolated: np.ndarray        # the last fault held (≥ 1), −1 if no fault was ever held
    isolated_step: np.ndarray   # the first step that fault was held (−1 never)
    final_state: np.ndarray     # the state held at the last step
    final_p: np.ndarray         # its probability there (see :func:`held_p`)
    episodes: np.ndarray        # number of alarm episodes
    alarms: np.ndarray          # number of alarms (stretches away from normal)


def verdict(held: np.ndarray, p: np.ndarray, eps: Episodes | None = None) -> Verdict:
    """The verdict of each row of ``held`` (..., steps) with probabilities ``p`` (..., steps, m)."""
    lead, steps = held.shape[:-1], held.shape[-1]
    eps = episodes(held, p) if eps is None else eps
    h = held.reshape(-1, steps)
    fault = h >= 1
    ever = fault.any(axis=1)
    last = steps - 1 - np.argmax(fault[:, ::-1], axis=1)
    isolated = np.where(ever, h[np.arange(len(h)), last], UNKNOWN)
    isolated_step = np.where(ever, first_step(h == isolated[:, None]), -1)
    rows = len(h)
    n_eps = np.bincount(eps.row, minlength=rows)
    n_alarms = np.zeros(rows, dtype=int)
    np.maximum.at(n_alarms, eps.row, eps.alarm)
    return Verdict(
        first_alarm=first_step(held != NORMAL),
        isolated=isolated.reshape(lead),
        isolated_step=isolated_step.reshape(lead),
        final_state=held[..., -1],
        final_p=held_p(p[..., -1:, :], held[..., -1:])[..., 0],
        episodes=n_eps.reshape(lead),
        alarms=n_alarms.reshape(lead),
    )


def changes_after(held: np.ndarray, start: np.ndarray | int) -> np.ndarray:
    """Flicker: how often the held state changes after step ``start`` (...); 0 where start < 0."""
    start = np.asarray(start)
    k = np.arange(1, held.shape[-1])
    changed = (held[..., 1:] != held[..., :-1]) & (k > start[..., None])
    return np.where(start >= 0, changed.sum(axis=-1), 0)


def truth_metrics(p: np.ndarray, held: np.ndarray | None, true_index: np.ndarray, onset: np.ndarray,
                  ramp_steps: np.ndarray, threshold: float) -> dict[str, np.ndarray]:
    """ε_d, ε_i, false-alarm, wrong-isolation and unknown steps of each row (runs, methods),
    with each run's own truth, plus the detection/isolation steps and the flicker after
    isolation.

    ``p`` (runs, methods, steps, m); ``held`` (runs, methods, steps) the alarm logic's held
    state, or None for the paper (metrics on ``p``). With ``held`` the same metric code runs
    on :func:`decision_p` of it. ``true_index`` (runs,) is −2 for runs without a fault to
    measure (all NaN), −1 for a fault outside the model set. Runs sharing a truth are one
    call of :func:`metrics.single_fault_metrics`.
    """
    runs, n_methods, _, m = p.shape
    source = p if held is None else decision_p(held, m)
    state = held if held is not None else _assess(p, threshold)
    keys = ("eps_d", "eps_i", "false_alarm_steps", "wrong_isolation_steps", "unknown_steps",
            "detection_step", "isolation_step", "flicker")
    out = {key: np.full((runs, n_methods), np.nan) for key in keys}
    truth = np.stack([true_index, onset, ramp_steps], axis=1)
    for ti, k0, T in np.unique(truth[true_index >= -1], axis=0):
        rows = np.flatnonzero((truth == (ti, k0, T)).all(axis=1))
        sub = source[rows]
        true = None if ti < 0 else int(ti)
        for key, value in single_fault_metrics(sub, true, int(k0), int(T), threshold).items():
            out[key][rows] = value
        det = np.where(np.isnan(out["eps_d"][rows]), -1, np.rint(out["eps_d"][rows] * T + k0)).astype(int)
        iso = np.where(np.isnan(out["eps_i"][rows]), -1, np.rint(out["eps_i"][rows] * T + k0)).astype(int)
        out["detection_step"][rows] = np.where(det >= 0, det, np.nan)
        out["isolation_step"][rows] = np.where(iso >= 0, iso, np.nan)
        out["flicker"][rows] = np.where(iso >= 0, changes_after(state[rows], iso), np.nan)
    return out


def _assess(p: np.ndarray, threshold: float) -> np.ndarray:
    from pumpdiag_cli.diagnosis.probability import assess

    return assess(p, threshold)


#: Steps of the held stretch the evidence sums over at most (the last W of the final state).
EVIDENCE_STEPS = 50
#: Log-likelihood ratios (nats) from which the evidence is called weak, moderate, strong:
#: Bayes factors of e ≈ 2.7, e³ ≈ 20 and e¹⁰ ≈ 22,000 (Kass & Raftery's "not worth more than
#: a bare mention" below 1 nat, "positive" to 3, "strong" from 3 and "very strong" from 5;
#: the top word is kept for 10 nats, since the filters' likelihoods are not quite the data's).
EVIDENCE_WORDS = ((1.0, "weak"), (3.0, "moderate"), (10.0, "strong"))


def evidence_word(llr: np.ndarray) -> np.ndarray:
    """"none" below 1 nat, then weak / moderate / strong (see :data:`EVIDENCE_WORDS`)."""
    llr = np.asarray(llr, dtype=float)
    words = np.full(llr.shape, "none", dtype=object)
    for bound, word in EVIDENCE_WORDS:
        words = np.where(llr >= bound, word, words)
    return words


class Evidence(NamedTuple):
    """How sure the final state is, per row: the bank's log-likelihood ratio of its model
    against the runner-up, summed over the last steps it was held."""

    llr: np.ndarray       # nats (≥ 0 when the held model is the likelier; NaN: no steps)
    steps: np.ndarray     # steps summed over (the last ≤ EVIDENCE_STEPS of the final stretch)
    model: np.ndarray     # the model it is for: the final state, or for "unknown" the likeliest
    against: np.ndarray   # the runner-up model


def evidence(held: np.ndarray, loglik: np.ndarray, window: int = EVIDENCE_STEPS) -> Evidence:
    """:class:`Evidence` of each row of ``held`` (runs, methods, steps) from the bank's
    per-step log-likelihoods ``loglik`` (runs, steps, m). It grows with the data: each
    step the state is held adds that step's log-likelihood ratio, up to ``window`` steps."""
    runs, n_methods, steps = held.shape
    m = loglik.shape[-1]
    final = held[..., -1]
    changed = held[..., 1:] != held[..., :-1]
    k = np.arange(1, steps)
    start = np.where(changed, k, 0).max(axis=-1)            # the final stretch's first step
    start = np.maximum(start, steps - window)
    c = np.concatenate([np.zeros((runs, 1, m)), np.cumsum(np.nan_to_num(loglik), axis=1)], axis=1)
    run = np.arange(runs)[:, None]
    sums = c[:, -1][:, None, :] - c[run, start]              # (runs, methods, m)
    model = np.where(final >= 0, final, np.argmax(sums, axis=-1))
    own = np.take_along_axis(sums, model[..., None], axis=-1)[..., 0]
    others = np.where(np.arange(m) == model[..., None], -np.inf, sums)
    against = np.argmax(others, axis=-1)
    llr = own - others.max(axis=-1)
    return Evidence(llr, steps - start, model, against)


def held_lists(eps: Episodes, rows: int, confirm: int = 1) -> list[list[tuple[int, int, int]]]:
    """Per flattened row, the faults held (state ≥ 1) for at least ``confirm`` steps, as
    (state, start, end) in order: alarms.csv's fault episodes of that length."""
    keep = (eps.state >= 1) & (eps.end - eps.start + 1 >= confirm)
    out: list[list[tuple[int, int, int]]] = [[] for _ in range(rows)]
    for r, s, a, b in zip(eps.row[keep].tolist(), eps.state[keep].tolist(), eps.start[keep].tolist(),
                          eps.end[keep].tolist()):
        out[r].append((s, a, b))
    return out


def alarm_at(state: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Whether an alarm (a non-normal state) is on at ``step`` (runs,) in each row of
    ``state`` (runs, methods, steps); False where step < 0."""
    at = np.take_along_axis(state, np.maximum(step, 0)[:, None, None].repeat(state.shape[1], 1), axis=-1)[..., 0]
    return (at != NORMAL) & (np.asarray(step)[:, None] >= 0)
