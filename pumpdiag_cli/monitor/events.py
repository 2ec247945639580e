"""The events of a stream, as plain dicts (one JSON line each on stdout, one row each in the
history): every event has ``event``, ``pump``, ``seq`` (the number of the record it came
from, counted over the whole stream), ``step`` (the pump's step, from 0; None for a sample
that made no step) and ``time`` (the sample's time as the stream wrote it, None without one).
"""

from __future__ import annotations

import math

import numpy as np

from pumpdiag_cli.io.plausibility import REFUSE_FACTOR, WARN_RELATIVE, unit_hint  # as a file is checked
from pumpdiag_cli.units import CHANNELS, INTERNAL_UNITS

#: Events ``-q`` prints (the alarms).
ALARM_EVENTS = ("alarm_raised", "held_changed", "alarm_cleared")


def event(kind: str, pump: str | None, seq: int, step: int | None, time, **fields) -> dict:
    return {"event": kind, "pump": pump, "seq": int(seq), "step": None if step is None else int(step),
            "time": _plain(time), **fields}


def dropped(pump: str | None, seq: int, time, reason: str, step: int | None = None, channels: bool = False) -> dict:
    """A sample (or, with ``channels``, some of its channels) dropped, with the reason."""
    return event("sample_dropped", pump, seq, step, time, reason=reason,
                 what="channels" if channels else "sample")


def _plain(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _state_key(core, index: int) -> str:
    return "unknown" if index < 0 else core.states[index]


def _held_p(p_row: np.ndarray, state: int) -> float:
    return float(p_row.max() if state < 0 else p_row[state])


def method_fields(core, j: int) -> dict:
    method, alpha = core.labels[j]
    return {"method": method, "alpha_p": alpha}


def transitions(core, pumps, before, held, p, seqs, labels, k0, events: list) -> None:
    """alarm_raised / held_changed / alarm_cleared wherever an event method's held state
    changes; ``held`` (G, methods, n), ``before`` (G, methods) the held state before."""
    methods = core.event_methods
    full = np.concatenate([before[:, methods, None], held[:, methods]], axis=-1)
    changed = full[..., 1:] != full[..., :-1]
    for g, jm, i in zip(*np.nonzero(changed)):
        j = methods[jm]
        old, new = int(full[g, jm, i]), int(full[g, jm, i + 1])
        kind = "alarm_raised" if old == 0 else "alarm_cleared" if new == 0 else "held_changed"
        key = _state_key(core, new)
        events.append(event(kind, pumps[g], int(seqs[g, i]), int(k0[g] + i), labels[g][i], **method_fields(core, j),
                            state=key, state_name=core.names.get(key, key), previous=_state_key(core, old),
                            p=_held_p(p[g, j, i], new)))


def status(core, fleet, slots, held, p, seqs, labels, k0, every: int, events: list) -> None:
    """Every ``monitor.report_every`` steps of a pump: its held state and probability per
    event method, and the samples dropped so far."""
    n = held.shape[-1]
    step = k0[:, None] + np.arange(n)[None]                   # (G, n)
    for g, i in zip(*np.nonzero((step + 1) % every == 0)):
        per = {}
        for j in core.event_methods:
            h = int(held[g, j, i])
            per[core.label(j)] = {"state": _state_key(core, h), "p": _held_p(p[g, j, i], h)}
        events.append(event("status", fleet.ids[slots[g]], int(seqs[g, i]), int(step[g, i]), labels[g][i],
                            held=per, samples_dropped=int(fleet.dropped[slots[g]])))


def probability_rows(core, pumps, p, assessed, held, labels, k0, rows: list) -> None:
    """(pump, step, time, method, α_p, state, held, p of every state) of every sample."""
    G, n_methods, n, _ = p.shape
    for g in range(G):
        for j in range(n_methods):
            method, alpha = core.labels[j]
            for i in range(n):
                rows.append((pumps[g], int(k0[g] + i), _text(labels[g][i]), method, alpha,
                             int(assessed[g, j, i]), int(held[g, j, i]), *map(float, p[g, j, i])))


def _text(value):
    return None if value is None else str(value)


def unit_check(core, y: np.ndarray) -> tuple[bool, str | None]:
    """A new pump's first samples against the configured operating point, as files are
    checked: (refused, message); a message without refusal is a warning."""
    with np.errstate(all="ignore"):
        medians = np.nanmedian(y, axis=0)
        ratio = medians / core.nominal
    far = (ratio > REFUSE_FACTOR) | (ratio < 1.0 / REFUSE_FACTOR)
    if far.any():
        c = int(np.argmax(far))
        name = CHANNELS[c]
        return True, (f"{name}: median {medians[c]:.4g} is {ratio[c]:.3g}× the configured {core.nominal[c]:.4g} "
                      f"{INTERNAL_UNITS[name]}{unit_hint(name, medians[c], INTERNAL_UNITS[name], core.nominal[c])}; the pump's samples "
                      "are dropped")
    off = np.abs(ratio - 1.0)
    if np.isfinite(off).any() and np.nanmax(off) > WARN_RELATIVE:
        c = int(np.nanargmax(off))
        name = CHANNELS[c]
        return False, (f"{name}: median {medians[c]:.4g} {INTERNAL_UNITS[name]} is {100 * (ratio[c] - 1):+.0f} % off "
                       f"the configured {core.nominal[c]:.4g}: the pump may not match the model; consider "
                       "`pumpdiag calibrate` on a healthy recording")
    return False, None

