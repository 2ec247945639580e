"""Tidy tables (pandas DataFrames) and their Markdown form, built from core results."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from pumpdiag_cli.config import method_label as config_method_label
from pumpdiag_cli.diagnosis.metrics import single_fault_metrics, summarise
from pumpdiag_cli.diagnosis.probability import UNKNOWN, assess
from pumpdiag_cli.experiments.pipeline import Diagnosis, methods, shown_methods
from pumpdiag_cli.experiments.simulate import Scenario
from pumpdiag_cli.units import CHANNELS

METRIC_COLUMNS = ("eps_d", "eps_i", "false_alarm_steps", "wrong_isolation_steps", "unknown_steps")


def method_label(method: str, alpha_p: float) -> str:
    """"SVM-MM(0.98)", "log-linear(0.95)", "MM", "CUSUM" (see :func:`config.method_label`)."""
    return config_method_label(method, alpha_p)


def measurements_frame(scenario: Scenario, seeds: Sequence[int], y: np.ndarray) -> pd.DataFrame:
    """One row per seed × step: scenario, seed, step, ramp, true_state and the five channels."""
    n_seeds, steps, _ = y.shape
    ramp = scenario.ramps(seeds)     # (steps,), or (seeds, steps): a random-walk path per seed
    frame = pd.DataFrame({
        "scenario": scenario.name,
        "seed": np.repeat(np.asarray(seeds), steps),
        "step": np.tile(np.arange(steps), n_seeds),
        "ramp": np.tile(ramp, n_seeds) if ramp.ndim == 1 else ramp.reshape(-1),
        "true_state": np.tile(scenario.true_state, n_seeds),
    })
    for c, name in enumerate(CHANNELS):
        frame[name] = y[..., c].reshape(-1)
    return frame


def state_names(states: Sequence[str], index: np.ndarray) -> np.ndarray:
    names = np.array([*states, UNKNOWN], dtype=object)
    return names[np.where(index < 0, len(states), index)]


def taken(values: Sequence | np.ndarray, index: np.ndarray):
    """``values[index]`` as a table column. Text is taken from the distinct values as one
    pandas array (the dtype pandas gives text), instead of pandas converting one Python
    string per row, which takes seconds for the 16 million rows of 10,000 runs."""
    values = np.asarray(values)
    if values.dtype != object or not len(index) or not all(isinstance(v, str) for v in values):
        return values[index]
    return pd.Index(values).take(index)


def state_column(states: Sequence[str], index: np.ndarray):
    """:func:`state_names` as a table column (see :func:`taken`)."""
    return taken(np.array([*states, UNKNOWN], dtype=object), np.where(index < 0, len(states), index))


def probabilities_frame(scenario: str, seeds: Sequence[int], diagnosis: Diagnosis, threshold: float,
                        columns: Sequence[str] | None = None) -> pd.DataFrame:
    """One row per seed × step × method: p of each state and the assessed state (Eq. 13)."""
    frames = []
    columns = columns or [f"p_{s}" for s in diagnosis.states]
    for method, alpha, p in methods(diagnosis):
        n_seeds, steps, m = p.shape
        part = pd.DataFrame({
            "scenario": scenario,
            "seed": np.repeat(np.asarray(seeds), steps),
            "step": np.tile(np.arange(steps), n_seeds),
            "method": method,
            "alpha_p": alpha,
        })
        for i, col in enumerate(columns):
            part[col] = p[..., i].reshape(-1)
        part["state"] = state_names(diagnosis.states, assess(p, threshold).reshape(-1))
        frames.append(part)
    return pd.concat(frames, ignore_index=True)


def metrics_frame(scenario: Scenario, seeds: Sequence[int], diagnosis: Diagnosis, threshold: float) -> pd.DataFrame:
    """One row per seed × method: ε_d, ε_i (NaN = never), false-alarm, wrong-isolation and
    unknown steps. A fault outside the model set has no ε_i."""
    fault = scenario.faults[0]
    true_index = diagnosis.states.index(fault) if fault in diagnosis.states else None
    rows = []
    for method, alpha, p in methods(diagnosis):
        m = single_fault_metrics(p, true_index, scenario.onsets[0], scenario.ramp_steps, threshold)
        part = pd.DataFrame({"scenario": scenario.name, "seed": np.asarray(seeds), "method": method, "alpha_p": alpha})
        for key in METRIC_COLUMNS:
            part[key] = m[key]
        rows.append(part)
    return pd.concat(rows, ignore_index=True)


def _eps_columns(name: str, values: pd.Series) -> dict[str, float | int]:
    """<name>_median, _lo, _hi (90 % interval) and _never of one ε column over seeds."""
    s = summarise(values.to_numpy())
    return {f"{name}_median": float(s["median"]), f"{name}_lo": float(s["lo"]),
            f"{name}_hi": float(s["hi"]), f"{name}_never": int(s["never"])}


def summary_frame(metrics: pd.DataFrame, keys: Sequence[str] = ("scenario", "method", "alpha_p")) -> pd.DataFrame:
    """Per group: median ε_d and ε_i with a 90 % interval over seeds, and the never counts."""
    rows = []
    for group, part in metrics.groupby(list(keys), sort=False):
        row = dict(zip(keys, group if isinstance(group, tuple) else (group,)))
        row["seeds"] = len(part)
        for col in ("eps_d", "eps_i"):
            row.update(_eps_columns(col, part[col]))
        for col in ("false_alarm_steps", "wrong_isolation_steps", "unknown_steps"):
            if col in part:
                row[f"{col}_mean"] = float(part[col].mean())
        rows.append(row)
    return pd.DataFrame(rows)


def summary_of_groups(keys: dict[str, Sequence], values: dict[str, np.ndarray]) -> pd.DataFrame:
    """:func:`summary_frame` of groups of equal size at once: ``keys`` (one value per group),
    ``values`` (groups, seeds) per metric column; the same columns and numbers."""
    n_groups, n = next(iter(values.values())).shape
    out: dict[str, object] = {k: list(v) for k, v in keys.items()}
    out["seeds"] = np.full(n_groups, n, dtype=np.int64)
    for col in ("eps_d", "eps_i"):
        s = summarise(values[col], axis=1)
        out.update({f"{col}_median": s["median"], f"{col}_lo": s["lo"], f"{col}_hi": s["hi"],
                    f"{col}_never": s["never"].astype(np.int64)})
    for col in ("false_alarm_steps", "wrong_isolation_steps", "unknown_steps"):
        if col in values:
            out[f"{col}_mean"] = values[col].mean(axis=1)
    return pd.DataFrame(out)


def fmt(value: float | None, digits: int = 3) -> str:
    """A number for Markdown; never reached (NaN/None) is the paper's "/"."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "/"
    return f"{value:.{digits}f}"


def fmt_interval(median: float, lo: float, hi: float, never: int, n: int) -> str:
    text = "/" if math.isnan(median) else f"{median:.3f} [{lo:.3f}, {hi:.3f}]"
    return f"{text} ({never}/{n} never)" if never else text


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def two_fault_probabilities_frame(scenario: str, seeds: Sequence[int], d, threshold: float) -> pd.DataFrame:
    """One row per seed × step × method of a two-fault run: p of every state of both sets
    (empty when the state is not in the set in use), the set in use and the assessment."""
    frames = []
    n_seeds, _, steps, n_states = d.p.shape
    k = np.arange(steps)
    for mi, (method, alpha) in enumerate(d.labels):
        p = d.p[:, mi]
        part = pd.DataFrame({
            "scenario": scenario,
            "seed": np.repeat(np.asarray(seeds), steps),
            "step": np.tile(k, n_seeds),
            "method": method,
            "alpha_p": alpha,
            "model_set": np.where((k[None, :] > d.switch[:, mi, None]) & (d.switch[:, mi, None] >= 0),
                                  d.second_set.key, d.first_set.key).reshape(-1),
        })
        for i, state in enumerate(d.states):
            part[f"p_{state}"] = p[..., i].reshape(-1)
        index = assess(np.nan_to_num(p, nan=0.0), threshold).reshape(-1)
        part["state"] = state_names(d.states, index)
        frames.append(part)
    return pd.concat(frames, ignore_index=True)


TWO_FAULT_COLUMNS = ("eps_d_1", "eps_i_1", "eps_d_2", "eps_i_2", "false_alarm_steps_1", "false_alarm_steps_2",
                     "wrong_isolation_steps_1", "wrong_isolation_steps_2", "switch_step")


def two_fault_metrics_frame(scenario: str, seeds: Sequence[int], d, metrics: dict[str, np.ndarray]) -> pd.DataFrame:
    rows = []
    for mi, (method, alpha) in enumerate(d.labels):
        part = pd.DataFrame({"scenario": scenario, "seed": np.asarray(seeds), "method": method, "alpha_p": alpha})
        for key in TWO_FAULT_COLUMNS:
            part[key] = metrics[key][:, mi]
        rows.append(part)
    return pd.concat(rows, ignore_index=True)


def table4_frame(metrics: pd.DataFrame) -> pd.DataFrame:
    """Per pair × fault (first, second) × method: medians with 90 % intervals and never counts."""
    rows = []
    for (scenario, method, alpha), part in metrics.groupby(["scenario", "method", "alpha_p"], sort=False):
        first, second = scenario.split("+")
        for which, fault in ((1, first), (2, second)):
            row = {"scenario": scenario, "fault": fault, "order": which, "method": method, "alpha_p": alpha,
                   "seeds": len(part)}
            for col in ("eps_d", "eps_i"):
                row.update(_eps_columns(col, part[f"{col}_{which}"]))
            row["false_alarm_steps_mean"] = float(part[f"false_alarm_steps_{which}"].mean())
            row["wrong_isolation_steps_mean"] = float(part[f"wrong_isolation_steps_{which}"].mean())
            rows.append(row)
    return pd.DataFrame(rows)


# ---------------------------------------------------------------- per-run tables, all runs at once

def method_axis(diagnosis: Diagnosis) -> tuple[list[tuple[str, float]], np.ndarray]:
    """(method, α_p) of the methods shown (MM, SVM and each SVM-MM unless ``--method`` chose
    others), and their probabilities stacked on a method axis: (runs, methods, steps, m)."""
    ms = shown_methods(diagnosis)
    return [(m, a) for m, a, _ in ms], np.stack([p for _, _, p in ms], axis=1)


def _method_columns(labels: Sequence[tuple[str, float]], index: np.ndarray) -> dict[str, np.ndarray]:
    return {"method": taken(np.array([m for m, _ in labels], dtype=object), index),
            "alpha_p": np.array([a for _, a in labels], dtype=float)[index]}


def at_steps(values: np.ndarray | None, run: np.ndarray, step: np.ndarray) -> np.ndarray | None:
    """``values`` (runs, steps) at each (run, step); NaN where step < 0 (never)."""
    if values is None:
        return None
    step = np.asarray(step)
    return np.where(step >= 0, values[run, np.maximum(step, 0)], np.nan)


def run_probabilities_frame(ids: dict[str, np.ndarray], labels: Sequence[tuple[str, float]], p: np.ndarray,
                            states: Sequence[str], assessed: np.ndarray, held: np.ndarray | None = None,
                            time: np.ndarray | None = None, missing: np.ndarray | None = None,
                            keep: np.ndarray | None = None) -> pd.DataFrame:
    """One row per method × run × step (method-major): the id columns, step, ``time`` and
    ``missing`` where given, method, α_p, p of each state, Eq. 13's ``state`` and, with the
    alarm logic, the ``held`` state. ``p`` (runs, methods, steps, m); ``keep`` (runs, methods,
    steps) bool selects rows. Built in one pass for every run."""
    runs, n_methods, steps, m = p.shape
    method = np.repeat(np.arange(n_methods), runs * steps)
    run = np.tile(np.repeat(np.arange(runs), steps), n_methods)
    step = np.tile(np.arange(steps), runs * n_methods)
    select = None if keep is None else np.flatnonzero(np.swapaxes(keep, 0, 1).reshape(-1))
    pick = (lambda a: a) if select is None else (lambda a: a[select])
    method, run, step = pick(method), pick(run), pick(step)
    cols: dict[str, np.ndarray] = {name: taken(values, run) for name, values in ids.items()}
    cols["step"] = step
    if time is not None:
        cols["time"] = time[run, step]
    if missing is not None:
        cols["missing"] = missing[run, step]
    cols.update(_method_columns(labels, method))
    flat = np.swapaxes(p, 0, 1).reshape(-1, m)
    for i, state in enumerate(states):
        cols[f"p_{state}"] = pick(flat[:, i])
    cols["state"] = state_column(states, pick(np.swapaxes(assessed, 0, 1).reshape(-1)))
    if held is not None:
        cols["held"] = state_column(states, pick(np.swapaxes(held, 0, 1).reshape(-1)))
    return pd.DataFrame(cols)


def residuals_frame(ids: dict[str, np.ndarray], states: Sequence[str], residual: np.ndarray, white: np.ndarray,
                    sd: np.ndarray, loglik: np.ndarray, time: np.ndarray | None = None,
                    absent: np.ndarray | None = None) -> pd.DataFrame:
    """One row per run × step: the normal filter's residual of each channel (``r_<ch>``, internal
    units), its normalised residual r/σ (``z_<ch>``, σ = √diag P_yy), the NIS Σ w² of the
    whitened innovation w = C⁻¹e (χ²₅ while the normal model is right and R is the data's
    noise), and every model's log-likelihood (``loglik_<state>``). A channel missing at a
    step (``absent`` (runs, steps, 5)) has empty r and z cells there."""
    runs, steps, _ = residual.shape
    run = np.repeat(np.arange(runs), steps)
    cols: dict[str, np.ndarray] = {name: taken(values, run) for name, values in ids.items()}
    cols["step"] = np.tile(np.arange(steps), runs)
    if time is not None:
        cols["time"] = time.reshape(-1)
    r, s = residual.reshape(-1, len(CHANNELS)), sd.reshape(-1, len(CHANNELS))
    if absent is not None:
        r = np.where(absent.reshape(-1, len(CHANNELS)), np.nan, r)
    for c, name in enumerate(CHANNELS):
        cols[f"r_{name}"] = r[:, c]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(s > 0, r / s, np.nan)
    for c, name in enumerate(CHANNELS):
        cols[f"z_{name}"] = z[:, c]
    cols["nis"] = (white.reshape(-1, len(CHANNELS)) ** 2).sum(axis=1)
    ll = loglik.reshape(-1, loglik.shape[-1])
    for i, state in enumerate(states):
        cols[f"loglik_{state}"] = ll[:, i]
    return pd.DataFrame(cols)


def alarms_frame(ids: dict[str, np.ndarray], labels: Sequence[tuple[str, float]], states: Sequence[str],
                 names: dict[str, str], eps, n_methods: int, time: np.ndarray | None = None) -> pd.DataFrame:
    """One row per alarm episode (:class:`verdict.Episodes` of (runs, methods) rows): the id
    columns, method, α_p, the alarm it belongs to, the state held and its name, first and last
    step (and time), length in steps, the held state's peak probability."""
    run, method = eps.row // n_methods, eps.row % n_methods
    cols: dict[str, np.ndarray] = {name: taken(values, run) for name, values in ids.items()}
    cols.update(_method_columns(labels, method))
    cols["alarm"] = eps.alarm
    index = np.where(eps.state < 0, len(states), eps.state)
    keys = [*states, UNKNOWN]
    cols["state"] = taken(np.array(keys, dtype=object), index)
    cols["state_name"] = taken(np.array([names.get(k, k) for k in keys], dtype=object), index)
    cols["start_step"], cols["end_step"], cols["steps"] = eps.start, eps.end, eps.end - eps.start + 1
    if time is not None:
        cols["start_time"], cols["end_time"] = time[run, eps.start], time[run, eps.end]
    cols["peak_p"] = eps.peak_p
    return pd.DataFrame(cols)


def verdict_frame(ids: dict[str, np.ndarray], labels: Sequence[tuple[str, float]], states: Sequence[str],
                  names: dict[str, str], v, time: np.ndarray | None = None,
                  truth: dict[str, np.ndarray] | None = None, fault: np.ndarray | None = None,
                  onset: np.ndarray | None = None, time_labels: np.ndarray | None = None) -> pd.DataFrame:
    """One row per run × method (run-major) of a :class:`verdict.Verdict` over (runs, methods):
    first alarm, isolated fault and when, final state and probability, episode and alarm
    counts, with step and (where given) time; with ``truth`` (from :func:`verdict.truth_metrics`)
    the true fault, ε_d, ε_i, the delays after onset in steps and time, false alarms, wrong
    isolations and flicker after isolation. ``time_labels`` (runs, steps) adds ``<name>_at``,
    the file's own time text of each step reported."""
    runs, n_methods = v.first_alarm.shape
    run = np.repeat(np.arange(runs), n_methods)
    method = np.tile(np.arange(n_methods), runs)
    flat = {key: np.asarray(getattr(v, key)).reshape(-1) for key in v._fields}
    cols: dict[str, np.ndarray] = {name: np.asarray(values)[run] for name, values in ids.items()}
    cols.update(_method_columns(labels, method))
    label = np.array([method_label(m, a) for m, a in labels], dtype=object)
    cols["label"] = label[method]

    def steps_and_time(name: str, step: np.ndarray) -> None:
        cols[f"{name}_step"] = np.where(step >= 0, step, np.nan)
        if time is not None:
            cols[f"{name}_time"] = at_steps(time, run, step)
        if time_labels is not None:
            cols[f"{name}_at"] = np.where(step >= 0, time_labels[run, np.maximum(step, 0)], None)

    steps_and_time("first_alarm", flat["first_alarm"])
    iso = state_names(states, flat["isolated"])
    cols["isolated"] = np.where(flat["isolated"] >= 1, iso, "")
    cols["isolated_name"] = np.array([names.get(s, "") for s in cols["isolated"]], dtype=object)
    steps_and_time("isolated", flat["isolated_step"])
    cols["final_state"] = state_names(states, flat["final_state"])
    cols["final_p"] = flat["final_p"]
    cols["episodes"], cols["alarms"] = flat["episodes"], flat["alarms"]
    if truth is not None:
        cols["fault"] = np.asarray(fault)[run]
        for key in ("eps_d", "eps_i"):
            cols[key] = truth[key].reshape(-1)
        k0 = np.asarray(onset)[run]
        for name, key in (("detection", "detection_step"), ("isolation", "isolation_step")):
            step = truth[key].reshape(-1)
            cols[f"{name}_delay_steps"] = step - k0
            if time is not None:
                cols[f"{name}_delay_time"] = (at_steps(time, run, np.nan_to_num(step, nan=-1).astype(int))
                                              - time[run, np.maximum(k0, 0)])
        for key in ("false_alarm_steps", "wrong_isolation_steps", "flicker"):
            cols[key] = truth[key].reshape(-1)
    return pd.DataFrame(cols)
