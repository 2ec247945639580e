"""Every method of ``compare`` on diagnosed runs (``diagnose --method``), and the detectors'
thresholds from a healthy recording (``calibrate``). Pure: arrays and config in, arrays out.

Beside the MM, the SVM and SVM-MM of :func:`pipeline.diagnose`:

* **IMM** (the Markov prior with ``compare.switch_probability`` and ``compare.imm_floor``)
  and **log-linear** fusion at each α_p are probability recursions
  (:func:`detectors.run_recursions`) on the same log-likelihoods and SVM posterior; Eq. 13
  with ``diagnosis.threshold`` turns them into states like the MM's;
* the **detectors** (χ², CUSUM, GLR-mean, GLR-ramp) alarm from a statistic of the normal
  filter's innovations (scaled by :func:`detectors.innovation_scale`, as in ``compare``) at
  ``diagnosis.detectors.<name>.threshold``, and take the MM's isolation: their output is the
  MM's probabilities gated by the alarm (:func:`detectors.gated_probabilities`), so the one
  verdict code (held states, episodes, summary.json, alarms.csv, the line) serves them all.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pumpdiag_cli.config import DEFAULT_METHODS, DETECTOR_METHODS, Config
from pumpdiag_cli.diagnosis import detector_thresholds as dt
from pumpdiag_cli.diagnosis import detectors as det
from pumpdiag_cli.experiments.pipeline import Diagnosis


class Innovations(NamedTuple):
    """The detectors' inputs, (seeds, steps, 5), scaled to unit variance under the model;
    0 where a channel is missing (no information)."""

    white: np.ndarray        # whitened innovations z
    normalised: np.ndarray   # each channel's residual e_c / √S_cc


def scale(config: Config) -> float:
    """σ_R / σ_data of the config (the filters' R over the noise it assumes the data carry)."""
    return det.innovation_scale(config.filter.measurement_noise_relative, config.noise.relative_sigma)


def innovations(config: Config, white: np.ndarray, residual: np.ndarray, sd: np.ndarray) -> Innovations:
    s = scale(config)
    with np.errstate(invalid="ignore", divide="ignore"):
        normalised = residual / sd
    return Innovations(np.nan_to_num(s * white), np.nan_to_num(s * normalised))


def needs_innovations(config: Config) -> bool:
    """Whether a method shown needs the normal filter's innovations (a detector)."""
    return any(m in DETECTOR_METHODS for m in config.diagnosis.methods)


def threshold(config: Config, method: str) -> float:
    """A detector's threshold: ``diagnosis.detectors.<name>.threshold``, else its nominal
    value for ``diagnosis.target_arl0`` (:func:`detector_thresholds.nominal`)."""
    d = config.diagnosis
    section = d.detectors.of(method)
    if section.threshold is not None:
        return float(section.threshold)
    return dt.nominal(method, d.target_arl0, **_shape(config, method))


def _shape(config: Config, method: str) -> dict:
    section = config.diagnosis.detectors.of(method)
    if method == "chi2":
        return {"window": section.window}
    if method == "CUSUM":
        return {"drift": section.drift}
    return {"lags": len(det.glr_lags(section.window))}


def statistics(config: Config, methods: list[str] | tuple[str, ...], z: Innovations) -> dict[str, np.ndarray]:
    """The χ² and GLR statistics (seeds, steps) of ``methods`` (CUSUM's charts are tested as
    they run: see :func:`alarms`)."""
    dets = config.diagnosis.detectors
    out: dict[str, np.ndarray] = {}
    if "chi2" in methods:
        out["chi2"], _ = det.window_sum(det.nis(z.white), dets.chi2.window)
    for method, kind in (("GLR-mean", "mean"), ("GLR-ramp", "ramp")):
        if method in methods:
            stats, _ = det.glr(z.white, det.glr_lags(dets.of(method).window), (kind,))
            out[method] = stats[kind]
    return out


def alarms(config: Config, method: str, z: Innovations, stats: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """Where detector ``method`` alarms at its threshold: (seeds, steps) bool."""
    h = threshold(config, method)
    if method == "CUSUM":
        charts = det.two_sided_charts(z.normalised)
        hit, _ = det.cusum(charts, config.diagnosis.detectors.cusum.drift, np.array([h]))
        return hit[:, 0]
    stat = (stats or statistics(config, [method], z))[method]
    return stat > h


def recursion_rows(config: Config, recursions: list[tuple[str, float]]) -> det.RecursionRows:
    """The rows of the IMM and log-linear recursions ``recursions`` ((method, α_p) pairs), as
    ``diagnose --method`` and ``monitor --method`` run them: the IMM with ``compare``'s switch
    probability and floor, log-linear with the diagnosis floor and no switching."""
    c, d = config.compare, config.diagnosis
    return det.RecursionRows(
        alpha=np.array([a for _, a in recursions]),
        switch=np.array([c.switch_probability if m == "IMM" else 0.0 for m, _ in recursions]),
        floor=np.array([c.imm_floor if m == "IMM" else d.floor for m, _ in recursions]),
        log_linear=np.array([m == "log-linear" for m, _ in recursions]), feedback=d.feedback)


def with_methods(config: Config, d: Diagnosis) -> Diagnosis:
    """``d`` showing ``diagnosis.methods``: the other methods' probabilities added
    (``others``) and the shown (method, α_p) in order. The default set returns ``d`` as it is."""
    dc = config.diagnosis
    if tuple(dc.methods) == DEFAULT_METHODS:
        return d
    others: list[tuple[str, float, np.ndarray]] = []
    recursions = [(m, a) for m, a in dc.labels() if m in ("IMM", "log-linear")]
    if recursions:
        p, _ = det.run_recursions(d.loglik, d.p_svm, recursion_rows(config, recursions))
        others += [(m, a, p[i]) for i, (m, a) in enumerate(recursions)]
    detectors = [m for m in dc.methods if m in DETECTOR_METHODS]
    if detectors:
        if d.white is None:
            raise ValueError("the detectors need the diagnosis' innovations (diagnose(..., innovations=True))")
        z = innovations(config, d.white, d.residual, d.sd)
        stats = statistics(config, detectors, z)
        for m in detectors:
            others.append((m, 1.0, det.gated_probabilities(d.p_mm, alarms(config, m, z, stats), dc.threshold)))
    return d._replace(others=tuple(others), shown=tuple(dc.labels()))


def healthy_thresholds(config: Config, y: np.ndarray, settle: int = 20) -> dict[str, dt.ThresholdFit]:
    """Every detector's threshold for ``diagnosis.target_arl0`` from a healthy recording
    ``y`` (steps, 5; NaN = missing), with ``config`` the filters diagnose with (the calibrated
    config); the first ``settle`` steps (the filter settling) and steps with a missing
    channel are left out of the statistics."""
    from pumpdiag_cli.filters.bank import filter_tuning
    from pumpdiag_cli.filters.fastbank import run_fast_bank
    from pumpdiag_cli.pump.model import measurement_model

    run = run_fast_bank(np.asarray(y, dtype=float)[None], measurement_model(np.zeros((1, 4)), config.pump),
                        filter_tuning(config), innovations=True)
    z = innovations(config, run.white_normal, run.residual_normal, run.sd_normal)
    keep = ~np.isnan(y).any(axis=1)
    keep[:settle] = False
    target = config.diagnosis.target_arl0
    stats = statistics(config, ("GLR-mean", "GLR-ramp"), z)
    dets = config.diagnosis.detectors
    fits = {"chi2": dt.chi2_fit(z.white[0, keep], dets.chi2.window, target),
            "CUSUM": dt.cusum_fit(z.normalised[0, keep], dets.cusum.drift, target)}
    for m in ("GLR-mean", "GLR-ramp"):
        fits[m] = dt.tail_fit(stats[m][0, keep], target)
    return fits


def configured(config: Config, names) -> Config:
    """``config`` showing the methods ``names`` (``--method``; None or empty: as it is).
    InputError for a name that is not a method, listing the valid ones; a
    ``diagnosis.verdict_method`` that is not among them falls back to the default."""
    from pumpdiag_cli.config import method_names, validate
    from pumpdiag_cli.errors import InputError

    if not names:
        return config
    try:
        chosen = method_names(list(names))
    except ValueError as exc:
        raise InputError(str(exc)) from None
    data = config.model_dump(mode="json")
    data["diagnosis"]["methods"] = chosen
    labels = config.diagnosis.model_copy(update={"methods": chosen, "verdict_method": None}).labels()
    from pumpdiag_cli.config import method_label

    if data["diagnosis"]["verdict_method"] not in [method_label(m, a) for m, a in labels]:
        data["diagnosis"]["verdict_method"] = None
    return validate(data, "the config with --method")
