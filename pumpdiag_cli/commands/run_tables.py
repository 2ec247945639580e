"""A batch of diagnosed runs and its per-run tables (the shell of `diagnose`).

:class:`Batch` holds runs of one length diagnosed together (a measurement file's runs, or
a simulated scenario's seeds) with what is known about each; from it, each built once for
all its runs: the verdicts (``verdicts.csv``, ``alarms.csv``, ``metrics.csv``), the large
``probabilities`` and ``residuals`` tables in streamed frames, the stdout verdict lines and
``summary.json``. :mod:`pumpdiag_cli.commands.diagnose` runs the diagnosis and writes them;
the text (lines, summary.json) is :mod:`pumpdiag_cli.report.verdict_text`'s.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis import model_fit, verdict
from pumpdiag_cli.diagnosis.probability import assess
from pumpdiag_cli.experiments.pipeline import Diagnosis
from pumpdiag_cli.report import tables
from pumpdiag_cli.report.verdict_text import (  # noqa: F401  (re-exported: the commands' and the API's names)
    fit_warning,
    json_number,
    summary_json,
    verdict_lines,
    verdict_method,
)
from pumpdiag_cli.units import CHANNELS


def fault_names(config: Config) -> dict[str, str]:
    """State key → fault name for legends and verdicts ("S1" → "shaft displacement"; a
    combined state "S1+S2" → "shaft displacement + pipeline leakage")."""
    names = {"S0": "normal", **{k: f.name for k, f in config.faults.items()}}
    names.update({f"{a}+{b}": f"{names[a]} + {names[b]}" for a in config.faults for b in config.faults if a != b})
    return names


class Batch(NamedTuple):
    """Runs of one length, diagnosed together, with what is known about each."""

    ids: dict[str, np.ndarray]   # the id columns of every table: {"run": …} or {"scenario": …, "seed": …}
    run: np.ndarray              # (runs,) run id, as the stdout line and figure names show it
    d: Diagnosis
    time: np.ndarray | None      # (runs, steps) the file's time (ISO-8601: seconds since 1970), None = steps only
    missing: np.ndarray | None   # (runs, steps) a channel was missing
    absent: np.ndarray | None    # (runs, steps, 5) which channels were missing
    fault: np.ndarray            # (runs,) the true fault's key, "" without truth (or normal throughout)
    true_index: np.ndarray       # (runs,) its index in the model set; −1 outside it, −2 no truth
    onset: np.ndarray            # (runs,) k₀
    ramp_steps: np.ndarray       # (runs,) T
    time_labels: np.ndarray | None = None  # (runs, steps) the file's ISO-8601 times as written
    fit: model_fit.ModelFit | None = None  # the model-fit check of each run (see :func:`batch_fit`)
    sensor: tuple[tuple[str, ...], ...] | None = None  # per run: samples marked missing, and why


class Verdicts(NamedTuple):
    """A batch's verdict tables."""

    summary: pd.DataFrame     # one row per run × method
    alarms: pd.DataFrame      # one row per alarm episode
    metrics: pd.DataFrame     # the paper's metrics (on p) per run × method, runs with truth only
    probabilities: pd.DataFrame | None
    residuals: pd.DataFrame | None


def batch_verdicts(config: Config, b: Batch, probabilities: str = "all", residuals: bool = False,
                   has_truth: bool | None = None) -> Verdicts:
    """Every per-run table of a batch, each built once for all its runs; ``has_truth``
    (default: some run has a true fault) adds the truth columns and metrics."""
    alarm, threshold = config.diagnosis.alarm, config.diagnosis.threshold
    labels, p = tables.method_axis(b.d)
    states, names = b.d.states, fault_names(config)
    assessed = assess(p, threshold)
    held = verdict.held_states(assessed, alarm.confirm_steps, alarm.window, alarm.clear_steps)
    eps = verdict.episodes(held, p)
    v = verdict.verdict(held, p, eps)
    if has_truth is None:
        has_truth = bool((b.true_index >= -1).any())
    truth = verdict.truth_metrics(p, held if alarm.enabled else None, b.true_index, b.onset, b.ramp_steps,
                                  threshold) if has_truth else None
    unscored = None
    if has_truth and b.fit is not None:   # where the model does not fit, an alarm on before onset is no detection
        unscored = (~b.fit.ok[:, None] & verdict.alarm_at(held if alarm.enabled else assessed, b.onset - 1)
                    & (b.true_index >= -1)[:, None])
        for key in ("eps_d", "detection_step"):
            truth[key] = np.where(unscored, np.nan, truth[key])
    summary = tables.verdict_frame(b.ids, labels, states, names, v, b.time, truth, b.fault, b.onset, b.time_labels)
    summary = _with_record(config, summary, b, labels, held, eps, unscored)
    alarms = tables.alarms_frame(b.ids, labels, states, names, eps, len(labels), b.time)
    metrics = pd.DataFrame()
    if has_truth:
        paper = truth if not alarm.enabled else verdict.truth_metrics(p, None, b.true_index, b.onset,
                                                                      b.ramp_steps, threshold)
        rows = np.flatnonzero(b.true_index >= -1)
        n_methods = len(labels)
        run = np.repeat(rows, n_methods)
        method = np.tile(np.arange(n_methods), len(rows))
        cols = {name: np.asarray(values)[run] for name, values in b.ids.items()}
        cols["fault"] = b.fault[run]
        cols["method"] = np.array([m for m, _ in labels], dtype=object)[method]
        cols["alpha_p"] = np.array([a for _, a in labels])[method]
        paper = {key: values[rows] for key, values in paper.items()}
        if b.fit is not None:   # the same rule on the metrics of p: an alarm on before onset is no ε_d
            paper_unscored = (~b.fit.ok[:, None] & verdict.alarm_at(assessed, b.onset - 1))[rows]
            paper["eps_d"] = np.where(paper_unscored, np.nan, paper["eps_d"])
        for key in tables.METRIC_COLUMNS:
            cols[key] = paper[key].reshape(-1)
        if b.fit is not None:
            cols["model_fit_ok"] = b.fit.ok[run]
            cols["eps_d_unscored"] = paper_unscored.reshape(-1)
        metrics = pd.DataFrame(cols)
    probs = None
    if probabilities != "none":
        probs = pd.concat(list(probability_frames(config, b, probabilities)), ignore_index=True)
    res = None
    if residuals:
        res = pd.concat(list(residual_frames(b)), ignore_index=True)
    return Verdicts(summary, alarms, metrics, probs, res)


#: Rows of probabilities.csv / residuals.csv built and written at a time: the large tables
#: are streamed to their file, so memory does not grow with the number of runs.
CHUNK_ROWS = 200_000
#: Runs whose verdicts are worked out at a time (every verdict is per run; this bounds the
#: temporaries: the stacked probabilities, assessed and held states of a block).
VERDICT_RUNS = 1_000


def batch_block(b: Batch, rows: np.ndarray) -> Batch:
    """Runs ``rows`` of a batch (every per-run array, the diagnosis' too)."""
    def part(a):
        return None if a is None else a[rows]

    fit = None if b.fit is None else b.fit._replace(
        **{k: getattr(b.fit, k)[rows] for k in b.fit._fields if k != "expected"})
    d = b.d._replace(p_mm=b.d.p_mm[rows], p_svm=b.d.p_svm[rows], p_fused=b.d.p_fused[rows],
                     loglik=part(b.d.loglik), residual=part(b.d.residual), white=part(b.d.white), sd=part(b.d.sd),
                     others=tuple((m, a, p[rows]) for m, a, p in b.d.others))
    return b._replace(ids={k: np.asarray(v)[rows] for k, v in b.ids.items()}, run=b.run[rows], d=d,
                      time=part(b.time), missing=part(b.missing), absent=part(b.absent), fault=b.fault[rows],
                      true_index=b.true_index[rows], onset=b.onset[rows], ramp_steps=b.ramp_steps[rows],
                      time_labels=part(b.time_labels), fit=fit,
                      sensor=None if b.sensor is None else tuple(b.sensor[int(i)] for i in rows))


def blocked_verdicts(config: Config, b: Batch, runs: int = VERDICT_RUNS) -> Verdicts:
    """:func:`batch_verdicts` (without the large tables) worked out ``runs`` runs at a
    time: the same tables, in the same order, with bounded temporaries."""
    if len(b.run) <= runs:
        return batch_verdicts(config, b, "none")
    has_truth = bool((b.true_index >= -1).any())
    parts = [batch_verdicts(config, batch_block(b, np.arange(lo, min(lo + runs, len(b.run)))), "none",
                            has_truth=has_truth) for lo in range(0, len(b.run), runs)]

    def joined(frames: list[pd.DataFrame]) -> pd.DataFrame:
        full = [f for f in frames if len(f)]
        return pd.concat(full, ignore_index=True) if full else frames[0]

    return Verdicts(joined([v.summary for v in parts]), joined([v.alarms for v in parts]),
                    joined([v.metrics for v in parts]), None, None)


def _run_blocks(b: Batch, per_run: int, rows: int | None) -> list[np.ndarray]:
    """The batch's runs in blocks of about ``rows`` table rows (all runs in one: None)."""
    n = len(b.run)
    size = n if rows is None else max(1, rows // max(per_run, 1))
    return [np.arange(lo, min(lo + size, n)) for lo in range(0, n, size)]


def probability_frames(config: Config, b: Batch, probabilities: str = "all",
                       rows: int | None = None) -> Iterator[pd.DataFrame]:
    """probabilities.csv's rows of a batch (method-major: every run of MM, then of SVM, …),
    in frames of about ``rows`` rows (one frame: None); ``probabilities`` all or decisions
    (the steps where a method's assessed or held state changes, and step 0)."""
    alarm, threshold = config.diagnosis.alarm, config.diagnosis.threshold
    labels, p = tables.method_axis(b.d)
    assessed = assess(p, threshold)
    held = verdict.held_states(assessed, alarm.confirm_steps, alarm.window, alarm.clear_steps)
    keep = None
    if probabilities == "decisions":
        keep = np.ones(assessed.shape, dtype=bool)
        keep[..., 1:] = (assessed[..., 1:] != assessed[..., :-1]) | (held[..., 1:] != held[..., :-1])
    methods_of = [slice(None)] if rows is None else [slice(j, j + 1) for j in range(len(labels))]
    for j in methods_of:
        for r in _run_blocks(b, p.shape[2], rows):
            yield tables.run_probabilities_frame(
                {k: np.asarray(v)[r] for k, v in b.ids.items()}, labels[j], p[r, j], b.d.states, assessed[r, j],
                held[r, j] if alarm.enabled else None, None if b.time is None else b.time[r],
                None if b.missing is None else b.missing[r], None if keep is None else keep[r, j])


def residual_frames(b: Batch, rows: int | None = None) -> Iterator[pd.DataFrame]:
    """residuals.csv's rows of a batch (run-major), in frames of about ``rows`` rows."""
    d = b.d
    for r in _run_blocks(b, d.residual.shape[1], rows):
        yield tables.residuals_frame({k: np.asarray(v)[r] for k, v in b.ids.items()}, d.states, d.residual[r],
                                     d.white[r], d.sd[r], d.loglik[r], None if b.time is None else b.time[r],
                                     None if b.absent is None else b.absent[r])




def _with_record(config: Config, summary: pd.DataFrame, b: Batch, labels, held: np.ndarray, eps: verdict.Episodes,
                 unscored: np.ndarray | None) -> pd.DataFrame:
    """The summary's columns of what an operator was shown and how sure it was: alarms and
    the changes within them, the first fault isolated, the faults held (alarms.csv's fault
    episodes of at least ``confirm_steps``), the final p's relation to the floor's cap, the
    evidence for the final state, and the run's model-fit check (``model_fit_*``)."""
    runs, n_methods, steps = held.shape
    states = b.d.states
    keys = np.array(states, dtype=object)
    out = summary.copy()
    out["run_steps"] = steps
    out["changes"] = out["episodes"] - out["alarms"]
    lists = verdict.held_lists(eps, runs * n_methods, config.diagnosis.alarm.confirm_steps)
    out["held"] = [[{"state": keys[s], "start": a, "end": e} for s, a, e in row] for row in lists]
    first = [row[0] if row else None for row in lists]
    out["first_isolated_state"] = np.array([keys[f[0]] if f else None for f in first], dtype=object)
    step = np.array([f[1] if f else -1 for f in first])
    out["first_isolated_step"] = np.where(step >= 0, step, np.nan)
    run = np.repeat(np.arange(runs), n_methods)
    if b.time is not None:
        out["first_isolated_time"] = tables.at_steps(b.time, run, step)
    if b.time_labels is not None:
        out["first_isolated_at"] = np.where(step >= 0, b.time_labels[run, np.maximum(step, 0)], None)
    m, floor = len(states), config.diagnosis.floor
    alpha = np.array([a for _, a in labels])
    cap = np.where(np.array([meth for meth, _ in labels]) == "SVM", 1.0, alpha * (1.0 - (m - 1) * floor) + (1.0 - alpha))
    out["p_cap"] = np.tile(cap, runs)
    out["final_p_at_cap"] = (np.tile(np.array([meth != "SVM" for meth, _ in labels]), runs)
                             & (out["final_p"].to_numpy() >= out["p_cap"].to_numpy() - CAP_TOLERANCE))
    ev = verdict.evidence(held, b.d.loglik)
    out["evidence_llr"] = ev.llr.reshape(-1)
    out["evidence_word"] = verdict.evidence_word(ev.llr).reshape(-1)
    out["evidence_steps"] = ev.steps.reshape(-1)
    out["evidence_model"] = keys[ev.model.reshape(-1)]
    out["evidence_against"] = keys[ev.against.reshape(-1)]
    if unscored is not None:
        out["eps_d_unscored"] = unscored.reshape(-1)
    if b.fit is not None:
        f = b.fit
        worst = f.worst_channel
        pick = (np.arange(runs), worst)
        for key, value in (("ok", f.ok), ("statistic", f.statistic), ("expected", np.full(runs, f.expected)),
                           ("limit", f.limit), ("steps", f.steps),
                           ("worst_channel", np.array(CHANNELS, dtype=object)[worst]),
                           ("offset", f.offset[pick]), ("offset_sigma", f.offset_sigma[pick]),
                           ("early_alarm", f.early_alarm)):
            out[f"model_fit_{key}"] = np.asarray(value)[run]
    return out


#: A final probability this close to its method's cap (1 − (m − 1)·floor, fused with the
#: SVM's 1 for SVM-MM) is the cap: more evidence cannot raise it.
CAP_TOLERANCE = 1e-3


def batch_fit(config: Config, y: np.ndarray, d: Diagnosis, onset: np.ndarray | None = None,
              runs: int = VERDICT_RUNS, dt: np.ndarray | None = None) -> model_fit.ModelFit:
    """The model-fit check of each run of ``y`` (runs, steps, 5) diagnosed as ``d``, judged
    where the verdict method holds no alarm (before a known ``onset``), ``runs`` runs at a
    time; ``dt`` (runs, steps) a time column's Δt in nominal steps, as the bank took it."""
    alarm, threshold = config.diagnosis.alarm, config.diagnosis.threshold
    method, alpha = verdict_method(config)
    def rows(r: slice) -> Diagnosis:   # the runs r of every method (--method's too)
        return d._replace(p_mm=d.p_mm[r], p_svm=d.p_svm[r], p_fused=d.p_fused[r],
                          others=tuple((m, a, p[r]) for m, a, p in d.others))

    labels, _ = tables.method_axis(rows(slice(0, 1)))
    j = labels.index((method, alpha))
    parts = []
    for lo in range(0, len(y), runs):
        r = slice(lo, lo + runs)
        p = tables.method_axis(rows(r))[1][:, j]
        held = verdict.held_states(assess(p, threshold), alarm.confirm_steps, alarm.window, alarm.clear_steps)
        parts.append(model_fit.check_runs(config, y[r], held != verdict.NORMAL, None if onset is None else onset[r],
                                          None if dt is None else dt[r]))
    if len(parts) == 1:
        return parts[0]
    return model_fit.ModelFit(*(parts[0].expected if k == "expected" else np.concatenate([getattr(q, k) for q in parts])
                                for k in model_fit.ModelFit._fields))


def sensor_notes(batches) -> dict[str, tuple[str, ...]]:
    """Run id → what its sensors' checks marked missing (only runs with a note)."""
    return {str(r): n for b in batches if b.sensor is not None for r, n in zip(b.run, b.sensor) if n}
