"""Tidy tables (pandas DataFrames) and their Markdown form, built from core results."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from .experiment import Diagnosis, methods
from .metrics import single_fault_metrics, summarise
from .probability import UNKNOWN, assess
from .simulate import Scenario
from .units import CHANNELS

METRIC_COLUMNS = ("eps_d", "eps_i", "false_alarm_steps", "wrong_isolation_steps", "unknown_steps")


def method_label(method: str, alpha_p: float) -> str:
    return f"SVM-MM({alpha_p:g})" if method == "SVM-MM" else method


def measurements_frame(scenario: Scenario, seeds: Sequence[int], y: np.ndarray) -> pd.DataFrame:
    """One row per seed × step: scenario, seed, step, ramp, true_state and the five channels."""
    n_seeds, steps, _ = y.shape
    frame = pd.DataFrame({
        "scenario": scenario.name,
        "seed": np.repeat(np.asarray(seeds), steps),
        "step": np.tile(np.arange(steps), n_seeds),
        "ramp": np.tile(scenario.ramp, n_seeds),
        "true_state": np.tile(scenario.true_state, n_seeds),
    })
    for c, name in enumerate(CHANNELS):
        frame[name] = y[..., c].reshape(-1)
    return frame


def state_names(states: Sequence[str], index: np.ndarray) -> np.ndarray:
    names = np.array([*states, UNKNOWN], dtype=object)
    return names[np.where(index < 0, len(states), index)]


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
