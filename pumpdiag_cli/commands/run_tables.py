"""A batch of diagnosed runs and its per-run tables (the shell of `diagnose`).

:class:`Batch` holds runs of one length diagnosed together (a measurement file's runs, or
a simulated scenario's seeds) with what is known about each; from it, each built once for
all its runs: the verdicts (``verdicts.csv``, ``alarms.csv``, ``metrics.csv``), the large
``probabilities`` and ``residuals`` tables in streamed frames, the stdout verdict lines and
``summary.json``. :mod:`pumpdiag_cli.commands.diagnose` runs the diagnosis and writes them.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis import verdict
from pumpdiag_cli.diagnosis.probability import assess
from pumpdiag_cli.experiments.pipeline import Diagnosis
from pumpdiag_cli.report import tables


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
    summary = tables.verdict_frame(b.ids, labels, states, names, v, b.time, truth, b.fault, b.onset, b.time_labels)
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
        for key in tables.METRIC_COLUMNS:
            cols[key] = paper[key][rows].reshape(-1)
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

    d = b.d._replace(p_mm=b.d.p_mm[rows], p_svm=b.d.p_svm[rows], p_fused=b.d.p_fused[rows],
                     loglik=part(b.d.loglik), residual=part(b.d.residual), white=part(b.d.white), sd=part(b.d.sd))
    return b._replace(ids={k: np.asarray(v)[rows] for k, v in b.ids.items()}, run=b.run[rows], d=d,
                      time=part(b.time), missing=part(b.missing), absent=part(b.absent), fault=b.fault[rows],
                      true_index=b.true_index[rows], onset=b.onset[rows], ramp_steps=b.ramp_steps[rows],
                      time_labels=part(b.time_labels),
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


def verdict_method(config: Config) -> tuple[str, float]:
    """The method whose verdict is printed: SVM-MM at the first configured α_p."""
    return "SVM-MM", float(config.diagnosis.alpha_p[0])


def sensor_notes(batches) -> dict[str, tuple[str, ...]]:
    """Run id → what its sensors' checks marked missing (only runs with a note)."""
    return {str(r): n for b in batches if b.sensor is not None for r, n in zip(b.run, b.sensor) if n}


def verdict_lines(config: Config, summary: pd.DataFrame, time_unit: str | None,
                  sensor: dict[str, tuple[str, ...]] | None = None) -> list[str]:
    """One line per run: first alarm, isolated fault (key, name) and when, final state with
    its probability, the number of alarm episodes; with truth, ε_d and ε_i; what a damaged
    sensor had marked missing (``sensor``: run id → notes)."""
    method, alpha = verdict_method(config)
    rows = summary[(summary["method"] == method) & (summary["alpha_p"] == alpha)]
    run = rows["run"] if "run" in rows else rows["scenario"] + "_" + rows["seed"].astype(str)

    def when(step, t, label) -> str:
        if np.isnan(step):
            return "never"
        if isinstance(label, str):
            return f"step {int(step)} ({label})"
        unit = f" {time_unit}" if time_unit else ""
        return f"step {int(step)}" + (f" (t = {t:g}{unit})" if time_unit is not None and not np.isnan(t) else "")

    def column(name: str, fill=np.nan) -> np.ndarray:
        return rows[name].to_numpy() if name in rows else np.full(len(rows), fill, dtype=object)

    lines = []
    first_t, iso_t = column("first_alarm_time"), column("isolated_time")
    first_at, iso_at = column("first_alarm_at", None), column("isolated_at", None)
    for i, r in enumerate(rows.itertuples(index=False)):
        iso = (f"{r.isolated} {r.isolated_name} at {when(r.isolated_step, iso_t[i], iso_at[i])}"
               if r.isolated else "none")
        line = (f"{run.iloc[i]}: first alarm {when(r.first_alarm_step, first_t[i], first_at[i])}; isolated {iso}; "
                f"final {r.final_state} (p = {r.final_p:.3f}); {r.episodes} alarm episode(s)")
        if "eps_d" in rows and r.fault:
            line += f"; true {r.fault}: ε_d {tables.fmt(r.eps_d)}, ε_i {tables.fmt(r.eps_i)}"
        notes = (sensor or {}).get(str(run.iloc[i]))
        if notes:
            line += "; sensor: " + ", ".join(notes)
        lines.append(line + f" [{tables.method_label(method, alpha)}]")
    return lines


def summary_json(config: Config, summary: pd.DataFrame, time_unit: str | None,
                 sensor: dict[str, tuple[str, ...]] | None = None) -> str:
    """summary.json: settings, then per run its fault (if known) and each method's verdict,
    and for a run whose sensor checks marked samples missing, its ``sensor`` notes.

    The text is what ``json.dumps(doc, indent=1, ensure_ascii=False)`` gives for the nested
    document (runs in order of first appearance, each with its ``methods`` and then its
    ``fault``); it is assembled column by column instead, since Python's indenting encoder
    takes seconds for 10,000 runs."""
    import json

    method, alpha = verdict_method(config)
    alarm = config.diagnosis.alarm
    doc = {"threshold": config.diagnosis.threshold,
           "alarm_logic": {"enabled": alarm.enabled, "confirm_steps": alarm.confirm_steps,
                           "window_steps": alarm.window, "clear_steps": alarm.clear_steps},
           "verdict_method": tables.method_label(method, alpha),
           "time_unit": {None: "step (no time column)", "": "the file's time column", "s": "s"}[time_unit]}
    head = json.dumps(doc, indent=1, ensure_ascii=False, default=json_number)
    if summary.empty:
        return head[:-2] + ',\n "runs": []\n}\n'
    id_cols = ["run"] if "run" in summary else ["scenario", "seed"]
    cells = {c: _json_cells(summary[c], c.endswith(("_step", "_steps")) or c == "flicker") for c in summary.columns}
    keys = [c for c in summary.columns if c not in id_cols and c != "fault"]
    lines = [[f'     {_json_scalar(k)}: {v}' for v in cells[k]] for k in keys]
    records = ["    {\n" + ",\n".join(rec) + "\n    }" for rec in zip(*lines)]
    group = summary.groupby(id_cols, sort=False, dropna=False).ngroup().to_numpy()
    order = np.argsort(group, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(group))])
    fault = cells.get("fault")
    runs = []
    for g in range(len(bounds) - 1):
        rows = order[bounds[g]:bounds[g + 1]]
        first, last = rows[0], rows[-1]
        text = "  {\n" + "".join(f'   {_json_scalar(c)}: {cells[c][first]},\n' for c in id_cols)
        text += '   "methods": [\n' + ",\n".join(records[i] for i in rows) + "\n   ]"
        if fault is not None:   # the run's true fault ("" → null), after its methods
            text += ',\n   "fault": ' + ("null" if fault[last] == '""' else fault[last])
        notes = (sensor or {}).get(str(summary[id_cols[0]].iloc[first])) if id_cols == ["run"] else None
        if notes:
            text += ',\n   "sensor": [\n' + ",\n".join(f"    {_json_scalar(n)}" for n in notes) + "\n   ]"
        runs.append(text + "\n  }")
    return head[:-2] + ',\n "runs": [\n' + ",\n".join(runs) + "\n ]\n}\n"


def _json_cells(column: pd.Series, whole: bool) -> list[str]:
    """Each value of a summary column as JSON text: NaN → null; ``whole`` numbers as integers."""
    values = column.astype(object).where(column.notna(), None).tolist()
    if whole:
        return ["null" if v is None else str(int(v)) for v in values]
    return [_json_scalar(v) for v in values]


def _json_scalar(value) -> str:
    """One scalar as ``json.dumps(value, ensure_ascii=False)`` writes it."""
    import json

    if value is None:
        return "null"
    if value is True or value is False:
        return "true" if value else "false"
    if type(value) is str:
        return json.encoder.encode_basestring(value)
    if type(value) is int:
        return int.__repr__(value)
    if isinstance(value, float) and math.isfinite(value):
        return float.__repr__(value)
    return json.dumps(value, ensure_ascii=False, default=json_number)


def json_number(value):
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
