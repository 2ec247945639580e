"""The methods of ``diagnose --method`` beyond MM, SVM and SVM-MM, sample by sample:
IMM and log-linear fusion (probability recursions continued from each pump's last prior)
and the detectors χ², CUSUM, GLR-mean and GLR-ramp (their statistics continued from each
pump's carry, gated into the MM's probabilities as diagnose does).

The numbers are :func:`experiments.methods.with_methods`': the same recursion rows
(:func:`detectors.run_recursions` with ``compare.switch_probability`` / ``compare.imm_floor``),
the same innovations (scaled by :func:`experiments.methods.scale`), statistics and
thresholds (``diagnosis.detectors``, as ``calibrate`` sets them), and the gate of
:func:`detectors.gated_probabilities`, whose state between batches is one bit per pump and
detector: "an alarm since the MM last assessed normal" (``det_gate``). Each detector's
carry (``chi2``: the window's last NIS values; CUSUM: its ten charts; a GLR: its window's
last whitened innovations) is in the fleet's arrays, so the checkpoint holds it.

Every function is vectorised over the pumps of a batch; nothing here loops over pumps.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pumpdiag_cli.config import ALPHA_METHODS, COMPARE_METHODS, DEFAULT_METHODS, DETECTOR_METHODS, Config
from pumpdiag_cli.diagnosis import detectors as det
from pumpdiag_cli.experiments import methods as exm

#: The fleet's arrays this module keeps (checkpointed with the rest).
ARRAYS = ("ext_prior", "det_gate", "det_chi2", "det_cusum", "det_glr_mean", "det_glr_ramp")
#: The methods a stream diagnoses beside the MM, SVM and SVM-MM (which it always runs).
EXTRA = tuple(m for m in COMPARE_METHODS if m not in DEFAULT_METHODS)


class Methods(NamedTuple):
    """What the config fixes for the extra methods of a stream."""

    labels: tuple[tuple[str, float], ...]      # (method, α_p) of each, in the stream's order
    rows: det.RecursionRows | None             # IMM / log-linear rows (None: neither)
    detectors: tuple[str, ...]                 # the detectors, in COMPARE_METHODS order
    thresholds: dict[str, float]
    lags: dict[str, np.ndarray]                # each GLR's grid of change ages
    chi2_window: int
    cusum_drift: float

    @property
    def size(self) -> int:
        return len(self.labels)


def extra_names(config: Config, wanted: list[str] | None = None) -> list[str]:
    """The extra methods a stream runs: ``diagnosis.methods``' and those ``--method`` names
    (``log-linear(0.95)`` names log-linear), in :data:`COMPARE_METHODS` order. ValueError
    for a name that is no method."""
    from pumpdiag_cli.config import method_names

    named = set(config.diagnosis.methods)
    for w in wanted or ():
        w = str(w).strip()
        if w == "all":
            continue
        base = w.split("(", 1)[0] if w.endswith(")") else w
        named.update(method_names([base]))
    return [m for m in EXTRA if m in named]


def methods_core(config: Config, names: list[str]) -> Methods:
    """The constants of the extra methods ``names`` (each in :data:`EXTRA`)."""
    d = config.diagnosis
    labels: list[tuple[str, float]] = []
    for m in names:
        labels += [(m, float(a)) for a in d.alpha_p] if m in ALPHA_METHODS else [(m, 1.0)]
    recursions = [(m, a) for m, a in labels if m in ("IMM", "log-linear")]
    rows = None
    if recursions:
        rows = exm.recursion_rows(config, recursions)
    detectors = tuple(m for m in DETECTOR_METHODS if m in names)
    dets = d.detectors
    return Methods(tuple(labels), rows, detectors, {m: exm.threshold(config, m) for m in detectors},
                   {m: det.glr_lags(dets.of(m).window) for m in ("GLR-mean", "GLR-ramp") if m in detectors},
                   dets.chi2.window, float(dets.cusum.drift))


def initial(core, k: int) -> dict[str, np.ndarray]:
    """The extra methods' arrays of ``k`` new pumps (empty axes for methods not run)."""
    mc: Methods = core.extra
    m = core.m
    R = 0 if mc.rows is None else len(mc.rows.alpha)
    prior = (np.moveaxis(det.initial_rows(mc.rows, (k,), m), 0, 1) if R else np.zeros((k, 0, m)))
    on = set(mc.detectors)
    width = {g: int(np.max(mc.lags[g])) if g in on else 0 for g in ("GLR-mean", "GLR-ramp")}
    return {"ext_prior": np.ascontiguousarray(prior),
            "det_gate": np.zeros((k, len(mc.detectors)), bool),
            "det_chi2": np.zeros((k, mc.chi2_window - 1 if "chi2" in on else 0)),
            "det_cusum": np.zeros((k, 1, 10 if "CUSUM" in on else 0)),
            "det_glr_mean": np.zeros((k, width["GLR-mean"], 5)),
            "det_glr_ramp": np.zeros((k, width["GLR-ramp"], 5))}


def needs_innovations(core) -> bool:
    """Whether the batch's normal-filter innovations (w, σ) are needed (a detector runs)."""
    return bool(core.extra.detectors)


def probabilities(core, fleet, sel, loglik: np.ndarray, p_svm: np.ndarray, p_mm: np.ndarray,
                  white: np.ndarray | None, sd: np.ndarray | None, residual: np.ndarray) -> np.ndarray:
    """The extra methods' probabilities (G, E, n, m) of the batch of pumps ``sel``, from the
    bank's ``loglik`` (G, n, M), the SVM posterior ``p_svm`` and the MM's ``p_mm`` (G, n, m),
    and (for the detectors) the normal filter's whitened innovations ``white``, σ ``sd``
    and ``residual`` (G, n, 5); the pumps' carries in ``fleet`` are updated."""
    mc: Methods = core.extra
    G, n, m = p_svm.shape
    out = np.empty((G, mc.size, n, m))
    j = 0
    if mc.rows is not None:
        current = np.moveaxis(fleet.ext_prior[sel], 1, 0)                   # (R, G, m)
        p, last = det.run_recursions(loglik, p_svm, mc.rows, current=np.ascontiguousarray(current))
        R = len(mc.rows.alpha)
        out[:, :R] = np.moveaxis(p, 0, 1)
        fleet.ext_prior[sel] = np.moveaxis(last, 0, 1)
        j = R
    if mc.detectors:
        z = exm.innovations(core.config, white, residual, sd)
        gate = fleet.det_gate[sel].copy()
        for d_i, name in enumerate(mc.detectors):
            alarm = _alarms(core, fleet, sel, name, z)
            out[:, j + d_i], gate[:, d_i] = gated(p_mm, alarm, gate[:, d_i], core.threshold)
        fleet.det_gate[sel] = gate
    return out


def _alarms(core, fleet, sel, name: str, z: exm.Innovations) -> np.ndarray:
    """Detector ``name``'s alarms (G, n) on this batch, its carry in ``fleet`` updated."""
    mc: Methods = core.extra
    h = mc.thresholds[name]
    if name == "CUSUM":
        hit, g = det.cusum(det.two_sided_charts(z.normalised), mc.cusum_drift, np.array([h]), fleet.det_cusum[sel])
        fleet.det_cusum[sel] = g
        return hit[:, 0]
    if name == "chi2":
        stat, tail = det.window_sum(det.nis(z.white), mc.chi2_window, fleet.det_chi2[sel])
        fleet.det_chi2[sel] = tail
        return stat > h
    kind, carry = ("mean", "det_glr_mean") if name == "GLR-mean" else ("ramp", "det_glr_ramp")
    stats, tail = det.glr(z.white, mc.lags[name], (kind,), getattr(fleet, carry)[sel])
    getattr(fleet, carry)[sel] = tail
    return stats[kind] > h


def gated(p_mm: np.ndarray, alarm: np.ndarray, gate: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`detectors.gated_probabilities` of a batch (G, n, m) continued from the gate's
    state before it (``gate`` (G,) bool: on after the last step); returns the gated
    probabilities and the gate after the batch's last step.

    The gate of step k is on iff the detector alarms there, or it was on at k − 1 and the
    MM does not assess normal at k; so a state carried in is one step before the batch
    with that alarm and a non-normal MM, which gated_probabilities itself runs on."""
    G, n, m = p_mm.shape
    before = np.zeros((G, 1, m))                                   # Eq. 13: not normal (p_S0 = 0)
    p = det.gated_probabilities(np.concatenate([before, p_mm], axis=1),
                                np.concatenate([gate[:, None], alarm], axis=1), threshold)[:, 1:]
    return p, p[:, -1, 0] == 0.0
