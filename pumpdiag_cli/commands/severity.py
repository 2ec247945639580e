"""Severity, rate and remaining useful life after isolation (beyond the paper): severity.csv,
prognosis.csv / prognosis.md (tabled by :mod:`pumpdiag_cli.report.prognosis_table`) and one figure
per fault, for every scenario and measurement file `diagnose` runs (off with ``--set
prognosis.write=false``), and the REPORT section."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.candidates import Candidates, candidates, detection_metrics, windows, with_candidates
from pumpdiag_cli.commands.candidates import subset as subset_candidates
from pumpdiag_cli.commands.common import Log, quiet
from pumpdiag_cli.commands.severity_figures import _true_rul, severity_figure  # noqa: F401  (re-exported)
from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis.metrics import isolation_step
from pumpdiag_cli.diagnosis.probability import assess
from pumpdiag_cli.experiments.pipeline import Diagnosis, diagnose, methods, single_model_set
from pumpdiag_cli.experiments.simulate import Scenario, scenario_by_name, simulate
from pumpdiag_cli.io import figurefiles, runfolder, tablefiles
from pumpdiag_cli.prognosis.degradation import estimator, mixture_forecast
from pumpdiag_cli.prognosis.rul import (
    RUL_FRACTIONS,
    Forecast,
    current_fault,
    forecast,
    limit_severity,
    prognosis_metrics,
)
from pumpdiag_cli.prognosis.rul import true_rul_rows as _true_rul_rows
from pumpdiag_cli.prognosis.severity import (
    Reported,
    SeverityRun,
    reported,
    rows_for_faults,
    single_fault_rows,
)
from pumpdiag_cli.pump.faults import combined_theta
from pumpdiag_cli.report import tables
from pumpdiag_cli.report.held_severity import held_estimates
from pumpdiag_cli.report.prognosis_table import KNOWN, METRICS, estimator_text, prognosis_markdown, summarise


class Stage(NamedTuple):
    """One model set's severity reports for a batch of runs."""

    model_set: str                 # "S0", or the first fault F of a pair
    faults: tuple[str, ...]        # the fault of each reported index
    labels: list[tuple[str, float]]
    rep: Reported
    fc: Forecast
    candidates: Candidates | None = None   # prognosis.from_detection: the forecast before isolation


def _stage(config: Config, run, shape, current, faults, base: tuple[str, ...], labels, model_set,
           rows: np.ndarray | None = None) -> Stage:
    """The reports and RUL forecasts of a model set. The forecast is elementwise in the
    filter's outputs, so it is worked out once per filter row (``run``'s rows: each
    seed·fault, or the ``rows`` filtered) and picked like the estimates."""
    limits = np.array([limit_severity(config, combined_theta(config, base), combined_theta(config, (f,)))
                       for f in faults])
    level = config.prognosis.interval
    n_rows = int(np.prod(shape))
    fault_of_row = np.tile(np.arange(len(faults)), n_rows // len(faults))
    limit_of = limits[fault_of_row] if rows is None else limits[fault_of_row[rows >= 0]]
    weights = {}
    if run.models is None:
        fc = forecast(run.s, run.rate, run.cov, limit_of[:, None], level)
    else:   # the degradation models' mixture, and each model's weight (prognosis.models)
        fc = mixture_forecast(run.models, limit_of[:, None], level, config.schedule.ramp_steps)
        weights = {f"w_{name}": run.models.weights[..., j] for j, name in enumerate(run.models.names)}
    rep = reported(run, shape, current, limits, level, rows,
                   {"_median": fc.median, "_lo": fc.lo, "_hi": fc.hi, **weights})
    fc = Forecast(rep.est.pop("_median"), rep.est.pop("_lo"), rep.est.pop("_hi"))
    return Stage(model_set, tuple(faults), list(labels), rep, fc)


class Filtered(NamedTuple):
    """A block's single-fault filters and what each method reports (before the picking)."""

    faults: tuple[str, ...]
    labels: list[tuple[str, float]]
    current: np.ndarray       # (seeds, methods, steps) the reported fault's index, −1 none
    run: SeverityRun          # the filters of the rows filtered
    rows: np.ndarray          # (seeds·faults,) each row's index in ``run``, −1 not filtered
    windows: tuple | None = None   # prognosis.from_detection: (window, alarmed, weight, isolated) of candidates.windows


def filter_single(config: Config, y: np.ndarray, d: Diagnosis, known: str | None = None,
                  dt: np.ndarray | None = None) -> Filtered:
    """What each method reports on the single-fault set, and the filters of the faults
    some method reports on a seed (on a file of healthy or single-fault runs, mostly one of
    four); with ``known``, one more row that is told the true fault from onset. ``dt``
    (seeds, steps): each step's Δt in nominal steps (:func:`filters.timestep.relative_dt`), None = steps."""
    faults = d.states[1:]
    labels = [(m, a) for m, a, _ in methods(d)]
    current = np.stack([current_fault(assess(p, config.diagnosis.threshold)) - 1 for _, _, p in methods(d)], axis=1)
    current = np.where(current >= 0, current, -1)
    if known is not None:
        k = np.arange(y.shape[1])
        oracle = np.where(k >= config.schedule.normal_steps, faults.index(known), -1)
        current = np.concatenate([current, np.broadcast_to(oracle, (len(y), 1, len(k)))], axis=1)
        labels.append((KNOWN, np.nan))
    needed = np.zeros((len(y), len(faults)), dtype=bool)
    for f in range(len(faults)):
        needed[:, f] = (current == f).any(axis=(1, 2))
    wins = None
    if config.prognosis.from_detection:   # every fault of a run is a candidate after its first alarm
        wins = windows(config, [p for _, _, p in methods(d)], current)
        if known is not None:   # the oracle row has no window
            wins = tuple(np.concatenate([a, np.full_like(a[:, :1], -1 if a.dtype.kind == "i" else 0)], axis=1)
                         for a in wins)
        needed |= (wins[0] | (wins[3] >= 0)).any(axis=(1, 2))[:, None]
    run, rows = single_fault_rows(config, y, faults, needed, estimator(config), dt)
    return Filtered(faults, labels, current, run, rows, wins)


def filtered_stage(config: Config, f: Filtered) -> Stage:
    """The reports and forecasts of :func:`filter_single`'s filters (and the candidates')."""
    stage = _stage(config, f.run, (len(f.current), 1, len(f.faults)), f.current, f.faults, (), f.labels, "S0",
                   f.rows)
    if f.windows is None:
        return stage
    limits = np.array([limit_severity(config, np.zeros(4), combined_theta(config, (g,))) for g in f.faults])
    return stage._replace(candidates=candidates(config, f.run, f.rows, len(f.faults), limits, *f.windows))


def single_stage(config: Config, y: np.ndarray, d: Diagnosis, known: str | None = None) -> Stage:
    """Every method's report on the single-fault set; with ``known``, one more row that is
    told the true fault from onset (evaluation only)."""
    return filtered_stage(config, filter_single(config, y, d, known))


def block_diagnosis(d: Diagnosis, rows: np.ndarray | slice) -> Diagnosis:
    """Runs ``rows`` of a diagnosis (the probabilities :func:`single_stage` reads)."""
    return d._replace(p_mm=d.p_mm[rows], p_svm=d.p_svm[rows], p_fused=d.p_fused[rows])


def stage_frame(stage: Stage, run_names: Sequence[str], seeds: Sequence, time: np.ndarray | None = None,
                dt: float | np.ndarray | None = None, true_severity: np.ndarray | None = None,
                true_fault: str | Sequence | None = None, onset: int | np.ndarray = 0) -> pd.DataFrame:
    """severity.csv rows: one per run × method × step on which the method reports a fault.

    ``true_severity`` is (steps,) for every run or (runs, steps) per run; ``true_fault``,
    ``onset`` and ``dt`` (the time unit per step) are one value or one per run (a run
    without truth has fault None). All runs are tabled at once.
    """
    frames = [part for _, part in stage_parts(stage, run_names, seeds, time, dt, true_severity, true_fault, onset)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def stage_parts(stage: Stage, run_names: Sequence[str], seeds: Sequence, time: np.ndarray | None = None,
                dt: float | np.ndarray | None = None, true_severity: np.ndarray | None = None,
                true_fault: str | Sequence | None = None,
                onset: int | np.ndarray = 0) -> list[tuple[int, pd.DataFrame]]:
    """:func:`stage_frame`'s rows method by method: (method index, its rows), methods
    without rows left out."""
    rep, fc = stage.rep, stage.fc
    n_runs = rep.fault.shape[0]
    dt_row = np.broadcast_to(np.asarray(1.0 if dt is None else dt, dtype=float), (n_runs,))
    onset_row = np.broadcast_to(np.asarray(onset, dtype=int), (n_runs,))
    truth_row = None
    if true_severity is not None:
        sev = np.asarray(true_severity, dtype=float)
        sev = np.broadcast_to(sev, (n_runs, sev.shape[-1]))
        truth_row = np.empty(n_runs, dtype=object)
        truth_row[:] = true_fault if isinstance(true_fault, str) or true_fault is None else list(true_fault)
    true_rul_of: dict[float, np.ndarray] = {}     # per fault's limit: a few
    frames = []
    cand = stage.candidates
    for mi, (method, alpha) in enumerate(stage.labels):
        if method == KNOWN:
            continue
        r, k = np.nonzero(rep.fault[:, mi] >= 0)
        if not len(r) and (cand is None or not cand.window[:, mi].any()):
            continue
        fault = np.asarray(stage.faults, dtype=object)[rep.fault[r, mi, k]]
        held = rep.fault[r, mi, k] == _last_reported(rep.fault[:, mi])[r]
        t = (time[r, k] if time is not None else k.astype(float))
        step_dt = dt_row[r]
        part = pd.DataFrame({
            "run": np.asarray(run_names, dtype=object)[r], "seed": np.asarray(seeds)[r], "step": k, "time": t,
            "method": method, "alpha_p": alpha, "model_set": stage.model_set, "fault": fault, "held": held,
            "s_hat": rep.est["s"][r, mi, k], "s_lo": rep.est["s_lo"][r, mi, k], "s_hi": rep.est["s_hi"][r, mi, k],
            "s_rate": rep.est["rate"][r, mi, k], "s_rate_lo": rep.est["rate_lo"][r, mi, k],
            "s_rate_hi": rep.est["rate_hi"][r, mi, k],
            "rul_steps": fc.median[r, mi, k], "rul_lo": fc.lo[r, mi, k], "rul_hi": fc.hi[r, mi, k],
            "rul_time": fc.median[r, mi, k] * step_dt, "rul_time_lo": fc.lo[r, mi, k] * step_dt,
            "rul_time_hi": fc.hi[r, mi, k] * step_dt,
        })
        for key in (key for key in rep.est if key.startswith("w_")):   # prognosis.models' weights
            part[key] = rep.est[key][r, mi, k]
        if truth_row is not None:
            right = fault == truth_row[r]
            part["true_severity"] = np.where(right, sev[r, k], np.nan)
            limit = rep.limit[r, mi, k]
            true_rul = np.full(len(r), np.nan)
            for lim in np.unique(limit[np.isfinite(limit)]):
                if lim not in true_rul_of:
                    true_rul_of[lim] = _true_rul_rows(sev, lim, onset_row)
                pick = limit == lim
                true_rul[pick] = true_rul_of[lim][r[pick], k[pick]]
            part["true_rul"] = np.where(right, true_rul, np.nan)
        if cand is not None:   # prognosis.from_detection: the candidates' rows beside the isolated ones
            part = with_candidates(part, cand, stage.faults, mi, {
                "run": np.asarray(run_names, dtype=object), "seed": np.asarray(seeds), "time": time,
                "method": method, "alpha_p": alpha, "model_set": stage.model_set}, dt_row,
                None if truth_row is None else (sev, truth_row, onset_row))
        frames.append((mi, part))
    return frames


def _last_reported(fault: np.ndarray) -> np.ndarray:
    """The fault each run (row of ``fault`` (runs, steps), −1 = none) reports last: the one
    its verdict holds at the end (severity.csv's ``held``); −2 where it reports none."""
    has = fault >= 0
    last = fault.shape[1] - 1 - np.argmax(has[:, ::-1], axis=1)
    return np.where(has.any(axis=1), fault[np.arange(len(fault)), last], -2)


def stage_metrics(config: Config, stage: Stage, probs: dict[str, np.ndarray], fault: str, true_severity: np.ndarray,
                  onset: int, scenario: str, seeds: Sequence[int], order: int = 1,
                  since: np.ndarray | None = None) -> pd.DataFrame:
    """Per seed × method metrics of the true fault; ``probs`` maps a method label to the
    probability of the true fault's state (seeds, steps) that defines its isolation step
    (``since`` overrides it per seed × method, e.g. the pair's model-set switch)."""
    rep, fc = stage.rep, stage.fc
    col = stage.faults.index(fault)
    steps = rep.fault.shape[-1]
    k = np.arange(steps)
    limit = limit_severity(config, combined_theta(config, (stage.model_set,) if stage.model_set != "S0" else ()),
                           combined_theta(config, (fault,)))
    rows = []
    for mi, (method, alpha) in enumerate(stage.labels):
        if method == KNOWN:
            iso = np.full(len(seeds), onset)
        elif since is not None:
            iso = since[:, mi]
        else:
            iso = isolation_step(probs[tables.method_label(method, alpha)], onset, config.diagnosis.threshold)
        valid = (rep.fault[:, mi] == col) & (k[None, :] >= iso[:, None]) & (iso[:, None] >= 0)
        est = {key: v[:, mi] for key, v in rep.est.items()}
        fcm = Forecast(fc.median[:, mi], fc.lo[:, mi], fc.hi[:, mi])
        m = prognosis_metrics(config, est, fcm, rep.cov[:, mi], valid, true_severity, onset,
                              config.schedule.ramp_steps, limit)
        part = pd.DataFrame({"scenario": scenario, "fault": fault, "order": order, "seed": np.asarray(seeds),
                             "method": method, "alpha_p": alpha, "isolation_step": iso})
        for key in ("valid_steps", "covered_steps", *METRICS):
            part[key] = m[key]
        if stage.candidates is not None and method != KNOWN:   # scored from detection on, too
            truth = np.broadcast_to(np.asarray(true_severity, dtype=float), (len(seeds), steps))
            true_rul = _true_rul_rows(truth, limit, np.full(len(seeds), onset))
            for key, value in detection_metrics(config, stage.candidates, mi, rep.fault[:, mi], fc.median[:, mi],
                                                true_rul, onset).items():
                part[key] = value
        for key in (key for key in est if key.startswith("w_")):   # each model's weight at the forecast points
            for f in RUL_FRACTIONS:
                kf = onset + int(round(f * config.schedule.ramp_steps)) - 1
                part[f"weight_{key[2:]}_{int(f * 100)}"] = (np.where(valid[:, kf], est[key][:, kf], np.nan)
                                                           if kf < steps else np.nan)
        rows.append(part)
    return pd.concat(rows, ignore_index=True)


class SeverityOutputs(NamedTuple):
    frames: list[pd.DataFrame]
    metrics: list[pd.DataFrame]


def scenario_outputs(config: Config, scenario: Scenario, y: np.ndarray, d: Diagnosis, out: Path | None,
                     seeds: Sequence[int], figure: bool = True) -> SeverityOutputs:
    """severity.csv rows, metrics and the figure of one single-fault scenario."""
    fault = scenario.faults[0]
    stage = single_stage(config, y, d, known=fault)
    onset = scenario.onsets[0]
    probs = {tables.method_label(m, a): p[..., d.states.index(fault)] for m, a, p in methods(d)}
    truth = scenario.ramps(seeds)         # (steps,), or (seeds, steps) on a random walk
    frame = stage_frame(stage, [scenario.name] * len(seeds), seeds, true_severity=truth, true_fault=fault,
                        onset=onset)
    metrics = stage_metrics(config, stage, probs, fault, truth, onset, scenario.name, seeds)
    if figure and out is not None:
        title = f"Severity and RUL ({scenario.name}), seed {seeds[0]}"
        first = truth if truth.ndim == 1 else truth[0]
        figurefiles.draw_figures(out, [(lambda: severity_figure(config, stage, 0, first, fault, title, onset),
                                        f"severity_{scenario.name}")], children=1)
    return SeverityOutputs([frame], [metrics])


def pair_outputs(config: Config, first: str, second: str, models: dict[str, Any], seeds: int,
                 out: Path | None) -> SeverityOutputs:
    """Both faults of a pair: the first on the single set until each method's switch, the
    second on the updated set {F, F+j} (θ = Δθ_F + s Δθ_G) from the switch on."""
    from pumpdiag_cli.experiments.pipeline import diagnose_two_faults

    scenario = scenario_by_name(config, f"{first}+{second}")
    y = simulate(config, scenario, range(seeds))
    d = diagnose_two_faults(config, y, first, models, config.diagnosis.alpha_p)
    threshold = config.diagnosis.threshold
    steps = y.shape[1]
    k = np.arange(steps)
    r1, r2 = scenario.severities(range(seeds))   # (steps,) each, or (seeds, steps) on a random walk
    n_set1 = d.first_set.size
    # stage 1: the single set until the switch
    faults = d.first_set.states[1:]
    run1 = estimator(config)(config, *rows_for_faults(config, y, faults))
    p1 = d.p[..., :n_set1]
    before = (k[None, None, :] <= d.switch[..., None]) | (d.switch[..., None] < 0)
    cur1 = np.where(before, current_fault(assess(np.nan_to_num(p1), threshold)) - 1, -1)
    cur1 = np.where(cur1 >= 0, cur1, -1)
    stage1 = _stage(config, run1, (seeds, 1, len(faults)), cur1, faults, (), d.labels, "S0")
    # stage 2: the updated set from the switch on, one filter per other fault, seed and method
    others = d.second_set.states[1:]
    second_faults = tuple(s.split("+", 1)[1] for s in others)
    n_methods = len(d.labels)
    yy = np.repeat(y, n_methods * len(others), axis=0)
    base = np.tile(combined_theta(config, (first,)), (len(yy), 1))
    delta = np.tile(np.stack([combined_theta(config, (g,)) for g in second_faults]), (seeds * n_methods, 1))
    start = np.repeat(np.where(d.switch >= 0, d.switch + 1, steps).reshape(-1), len(others))
    run2 = estimator(config)(config, yy, base, delta, start)
    cols2 = [d.states.index(s) for s in d.second_set.states]
    p2 = np.nan_to_num(d.p[..., cols2])
    cur2 = np.where(before, -1, current_fault(assess(p2, threshold)) - 1)
    cur2 = np.where(cur2 >= 0, cur2, -1)
    stage2 = _stage(config, run2, (seeds, n_methods, len(others)), cur2, second_faults, (first,), d.labels, first)
    names = [scenario.name] * seeds
    frames = [stage_frame(stage1, names, range(seeds), true_severity=r1, true_fault=first, onset=scenario.onsets[0]),
              stage_frame(stage2, names, range(seeds), true_severity=r2, true_fault=second, onset=scenario.onsets[1])]
    # the first fault's metrics are those of the single-fault run: here it is reported only
    # until its isolation switches the model set, so only the second fault is measured
    p_fg = np.nan_to_num(d.p[..., d.states.index(f"{first}+{second}")])
    iso2 = isolation_step(p_fg, scenario.onsets[1], threshold)
    mets = [stage_metrics(config, stage2, {}, second, r2, scenario.onsets[1], scenario.name, range(seeds), 2, iso2)]
    if out is not None:
        title = f"Severity and RUL of the second fault ({scenario.name}), seed 0"
        r2_first = r2 if r2.ndim == 1 else r2[0]
        figurefiles.draw_figures(out, [(lambda: severity_figure(config, stage2, 0, r2_first, second, title,
                                                                scenario.onsets[1]), f"severity_{scenario.name}")],
                                 children=1)
    return SeverityOutputs(frames, mets)


def subset_stage(stage: Stage, rows: np.ndarray) -> Stage:
    """The runs ``rows`` of a stage."""
    rep = stage.rep
    return Stage(stage.model_set, stage.faults, stage.labels,
                 Reported(rep.fault[rows], {k: v[rows] for k, v in rep.est.items()}, rep.cov[rows], rep.limit[rows]),
                 Forecast(*(a[rows] for a in stage.fc)),
                 None if stage.candidates is None else subset_candidates(stage.candidates, rows))


def run_truth(run, faults: Sequence[str]) -> tuple[str | None, int]:
    """The catalogued fault and onset a measured run's ``true_state`` gives (with a ``ramp``
    column, the true severity); (None, 0) without them."""
    if run.true_state is None or run.ramp is None:
        return None, 0
    abnormal = np.flatnonzero(run.true_state != "S0")
    if not len(abnormal) or str(run.true_state[abnormal[0]]) not in faults:
        return None, 0
    return str(run.true_state[abnormal[0]]), int(abnormal[0])


class SeverityResult(NamedTuple):
    """What :func:`run_severity` wrote: the prognosis table (None without true severities)
    and, per run, the final estimates of :func:`severity_summary` (for a per-run verdict)."""

    prognosis: pd.DataFrame | None
    per_run: dict[str, dict[str, Any]]
    #: per (run, seed, method label, fault): :func:`held_severity.held_estimates`, for the verdicts
    held: dict | None = None


def write_outputs(config: Config, out: Path, result: SeverityOutputs, fmt: str = "csv") -> SeverityResult:
    """severity.csv (or .parquet with ``fmt``), and prognosis.csv / prognosis.md where
    there are true severities."""
    frames = [f for f in result.frames if len(f)]
    frame = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if frames:
        tablefiles.write_table(out, "severity", frame, fmt)
    return write_prognosis(config, out, result.metrics, severity_summary(frame), held_estimates(config, frame))


def write_prognosis(config: Config, out: Path, metrics: list[pd.DataFrame],
                    per_run: dict[str, dict[str, Any]], held: dict | None = None,
                    unit: str = "seeds") -> SeverityResult:
    """prognosis.csv / prognosis.md from the per-seed metrics, if there are any (``unit``
    "runs" for a measurement file's runs)."""
    if not metrics:
        return SeverityResult(None, per_run, held)
    summary = summarise(pd.concat(metrics, ignore_index=True), unit)
    tablefiles.write_csv(out / "prognosis.csv", summary)
    runfolder.write_text(out / "prognosis.md", "# Severity and remaining useful life\n\n" + prognosis_markdown(config, summary))
    return SeverityResult(summary, per_run, held)


def run_severity(config: Config, models: dict[str, Any], out: Path, log: Log = quiet, *, scenario: str = "single",
                 diagnoses: Sequence[tuple[Scenario, Diagnosis]] | None = None,
                 figures: bool = True, fmt: str = "csv") -> SeverityResult | None:
    """What ``diagnose`` of simulations calls once at its end: severity outputs for what it ran
    (the single-fault ``diagnoses`` it collected, the configured pairs); a measurement file's
    runs go to :func:`severity_files.file_severity`. Returns the prognosis table and the
    per-run final estimates; None when turned off."""
    if not config.prognosis.write:
        return None
    result = SeverityOutputs([], [])
    seeds = config.monte_carlo.seeds
    with figurefiles.batched(children=2):   # every scenario's severity figure, in two processes
        if scenario in ("single", "all"):
            for sc, d in diagnoses or []:
                if sc.faults[0] not in config.faults:
                    continue
                log(f"estimating severity and RUL of {sc.name}")
                y = simulate(config, sc, range(seeds))
                part = scenario_outputs(config, sc, y, d, out, range(seeds), figure=figures)
                result.frames.extend(part.frames)
                result.metrics.extend(part.metrics)
        if scenario in ("two-fault", "all"):
            for first, second in config.scenarios.pairs:
                if first not in models:
                    continue
                log(f"estimating severity and RUL of {first}+{second}")
                part = pair_outputs(config, first, second, models, seeds, out if figures else None)
                result.frames.extend(part.frames)
                result.metrics.extend(part.metrics)
    return write_outputs(config, out, result, fmt)


def severity_summary(frame: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """Per run (``run/seed``) and method label: the last reported fault, its step, ŝ, ṡ and
    the RUL (steps and time unit) with their intervals — what a per-run verdict shows at the
    end of the run. ``frame`` has severity.csv's columns."""
    out: dict[str, dict[str, Any]] = {}
    if frame is None or not len(frame):
        return out
    last = frame.sort_values("step", kind="stable").groupby(["run", "seed", "method", "alpha_p"], sort=False).tail(1)
    fields = ("fault", "step", "s_hat", "s_lo", "s_hi", "s_rate", "s_rate_lo", "s_rate_hi",
              "rul_steps", "rul_lo", "rul_hi", "rul_time", "rul_time_lo", "rul_time_hi")
    for r in last.itertuples(index=False):
        key = f"{r.run}/{r.seed}"
        label = tables.method_label(r.method, r.alpha_p)
        out.setdefault(key, {})[label] = {f: (v.item() if hasattr(v, "item") else v)
                                          for f in fields for v in [getattr(r, f)]}
    return out


def report_section(config: Config, models: dict[str, Any], out: Path, log: Log = quiet,
                   diagnoses: Sequence[tuple[Scenario, Diagnosis]] | None = None) -> tuple[str, str]:
    """REPORT.md's severity section: the single-fault prognosis table (config seeds) with the
    figures, and prognosis.csv / prognosis.md beside it (severity.csv is left out). Reuses
    the single-fault ``diagnoses`` of the report when given."""
    seeds = config.monte_carlo.seeds
    model_set = single_model_set(config)
    result = SeverityOutputs([], [])
    done = {sc.name: d for sc, d in diagnoses or []}
    with figurefiles.batched(children=2):   # the scenarios' severity figures, in two processes
        for name in config.scenarios.single:
            scenario = scenario_by_name(config, name)
            y = simulate(config, scenario, range(seeds))
            d = done.get(name) or diagnose(config, y, model_set, models[model_set.key], config.diagnosis.alpha_p)
            part = scenario_outputs(config, scenario, y, d, out, range(seeds))
            result.metrics.extend(part.metrics)
    log("estimated severity and RUL of the single faults")
    summary = write_outputs(config, out, SeverityOutputs([], result.metrics)).prognosis
    known = summary[summary["method"] == KNOWN].set_index("fault")
    lines = [prognosis_markdown(config, summary), ""]
    worst = known["severity_rmse_median"].max()
    cov = known["coverage_pooled"]
    rul = known["rul_error_50_median"]
    lines.append(
        f"Beyond the paper. Once a method isolates a fault, an interacting multiple model of unscented Kalman "
        f"filters on (N, M, p_i, s, ṡ) ({estimator_text(config)}) estimates its severity s (θ = s·Δθ, s = 1 the catalogued change) with R equal to the data's noise. "
        f"Given the true fault at onset the median severity RMSE is at most {worst:.3f}, the 90 % interval covers "
        f"the truth on {cov.min():.2f}–{cov.max():.2f} of the steps, and the RUL forecast at half the ramp is off by "
        f"a median {rul.min():.2f}–{rul.max():.2f} of the true remaining time. The diagnosing methods report the "
        "same filter from their own isolation step on, so most of them have no forecast yet at 25 % and 50 % of "
        "the ramp (\"n/a\"): isolation, not estimation, limits how early a prognosis is available. Other severity "
        "profiles (`schedule.profile`): see the README, \"Severity and remaining useful life\".")
    figures = "\n".join(f"![Severity and RUL, {s}](severity_{s}.png)" for s in config.scenarios.single)
    return ("Severity and remaining useful life (beyond the paper)", "\n".join(lines) + "\n\n" + figures)
