"""diagnose's model-fit check (:mod:`pumpdiag_cli.diagnosis.model_fit`) on a stream: each
pump's first :data:`FIT_END` samples and whether the verdict's method (``diagnosis.verdict_method``)
held an alarm at each are kept (``fit_y``, ``fit_alarmed``, in the checkpoint), and at the
pump's step ``FIT_END − 1`` — the end of the check's window — the check runs on them with
the functions ``diagnose`` calls on a file (:func:`model_fit.check_runs`: the normal
model's filter at the data's noise, the healthy-looking steps, the NIS band and the
channel offsets). One ``model_fit`` event per pump, with summary.json's ``model_fit``
numbers for that file; its text, when the model does not fit, the advice to run
``pumpdiag calibrate``. (The stream's running NIS, ``model_misfit``, watches the later drift.)

A recording is diagnosed without a known onset (no ``true_state`` column), so the window is
steps SETTLE_STEPS … FIT_END − 1 as for a file; a pump whose stream ends before FIT_END
samples gets no event (diagnose judges a shorter file on the steps it has).
"""

from __future__ import annotations

import numpy as np

from pumpdiag_cli.diagnosis import model_fit
from pumpdiag_cli.monitor.events import event, method_fields
from pumpdiag_cli.report.verdict_text import CALIBRATE_ADVICE
from pumpdiag_cli.units import CHANNELS

#: The fleet's arrays this module keeps (checkpointed with the rest).
ARRAYS = ("fit_y", "fit_alarmed")
#: The check's window ends at this step (exclusive): SETTLE_STEPS + FIT_STEPS.
FIT_END = model_fit.SETTLE_STEPS + model_fit.FIT_STEPS


def verdict_index(core) -> int | None:
    """The verdict method's index among the stream's methods (None: not streamed, no check)."""
    reported = core.config.diagnosis.reported()
    return core.labels.index(reported) if reported in core.labels else None


def initial(core, k: int) -> dict[str, np.ndarray]:
    return {"fit_y": np.zeros((k, FIT_END, 5)), "fit_alarmed": np.zeros((k, FIT_END), bool)}


def advance(core, fleet, slots, sel, y: np.ndarray, held: np.ndarray, k0: np.ndarray, seqs, labels,
            events: list) -> None:
    """Keep the batch's samples ``y`` (G, n, 5) of the pumps still in the window and their
    verdict method's alarm (``held`` (G, methods, n) not normal); the check and its event for
    the pumps whose step FIT_END − 1 is in this batch."""
    j = core.fit_method
    if j is None or int(k0.min()) >= FIT_END:
        return
    G, n, _ = y.shape
    rows = np.asarray(slots)
    k = k0[:, None] + np.arange(n)[None]                                  # (G, n) each sample's step
    g, i = np.nonzero(k < FIT_END)
    fleet.fit_y[rows[g], k[g, i]] = y[g, i]
    fleet.fit_alarmed[rows[g], k[g, i]] = held[g, j, i] != 0
    done = np.flatnonzero((k0 < FIT_END) & (k0 + n >= FIT_END))
    if not len(done):
        return
    fit = model_fit.check_runs(core.config, fleet.fit_y[rows[done]], fleet.fit_alarmed[rows[done]])
    for r, g in enumerate(done):
        i = FIT_END - 1 - int(k0[g])
        events.append(event("model_fit", fleet.ids[rows[g]], int(seqs[g, i]), FIT_END - 1, labels[g][i],
                            **method_fields(core, j), **fields(fit, r)))


def fields(fit: model_fit.ModelFit, r: int) -> dict:
    """Run ``r`` of ``fit`` as summary.json's ``model_fit`` has it, and a message."""
    c = int(fit.worst_channel[r])
    out = {"ok": bool(fit.ok[r]), "statistic": _float(fit.statistic[r]), "expected": float(fit.expected),
           "limit": float(fit.limit[r]), "steps": int(fit.steps[r]), "worst_channel": CHANNELS[c],
           "offset": _float(fit.offset[r, c]), "offset_sigma": _float(fit.offset_sigma[r, c]),
           "early_alarm": bool(fit.early_alarm[r])}
    out["message"] = "model fits" if out["ok"] else f"model does not fit ({model_fit.summary_text(fit, r)}): " \
                                                    f"{CALIBRATE_ADVICE}"
    return out


def _float(value) -> float | None:
    v = float(value)
    return v if np.isfinite(v) else None
