"""What a user reads of a batch's verdicts: one stdout line per run, summary.json, and the
one warning block of a file on which the model does not fit. Text from the summary frame
(:func:`pumpdiag_cli.commands.run_tables.batch_verdicts`' ``summary``), nothing computed.

summary.json holds per run its methods (each a record of the frame's columns; the columns
``first_isolated_*`` and ``evidence_*`` become the nested objects ``first_isolated`` and
``evidence``, ``held`` a list of {state, start, end}), then ``model_fit`` (the frame's
``model_fit_*`` columns, one per run) and the run's true ``fault``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config
from pumpdiag_cli.report import tables

#: Nested objects of a method's record: key → the prefix of its columns.
METHOD_GROUPS = {"first_isolated": "first_isolated_", "evidence": "evidence_"}
#: Nested objects of a run (one value per run, repeated on its methods' rows).
RUN_GROUPS = {"model_fit": "model_fit_"}
#: What the line and the warning ask a user to do where the model does not fit.
CALIBRATE_ADVICE = "run `pumpdiag calibrate --measurements HEALTHY.csv` on a healthy recording of this pump"
#: Held entries the line shows in full; beyond that the first ones, "…" and the last.
LINE_HELD = 5


def verdict_method(config: Config) -> tuple[str, float]:
    """The method whose verdict is printed: ``diagnosis.verdict_method``, by default SVM-MM
    at the first configured α_p (else the first method shown)."""
    return config.diagnosis.reported()


def held_text(held: list[dict] | None, steps: int | None = None) -> str:
    """The held faults shortened: consecutive entries of one fault merged ("S4 183–201"),
    the last one "from" its start if it lasts to the end of the run."""
    merged: list[list] = []
    for h in held or []:
        if merged and merged[-1][0] == h["state"]:
            merged[-1][2] = h["end"]
        else:
            merged.append([h["state"], h["start"], h["end"]])
    parts = [f"{s} from {a}" if steps is not None and b == steps - 1 else f"{s} {a}" if a == b else f"{s} {a}–{b}"
             for s, a, b in merged]
    if len(parts) > LINE_HELD:
        parts = [*parts[:LINE_HELD - 2], f"… {len(parts) - LINE_HELD + 1} more", parts[-1]]
    return ", ".join(parts) if parts else "none"


def p_text(p: float, at_cap: bool | None) -> str:
    if at_cap:
        return f"p {p:.3f}, at the floor's cap"
    return f"p = {p:.3f}"


def fit_text(row) -> str:
    """"model fit: ok" or "model fit: poor (NIS 38 ≫ 5; q off by −7.0 %): run `pumpdiag calibrate` …"."""
    if getattr(row, "model_fit_ok", None) is None:
        return ""
    if row.model_fit_ok:
        return "; model fit: ok"
    return f"; model fit: poor ({fit_reason(row)}): {CALIBRATE_ADVICE}"


def fit_reason(row) -> str:
    stat = row.model_fit_statistic
    if stat is None or (isinstance(stat, float) and math.isnan(stat)):
        return "no healthy step to check"
    nis = f"NIS {_short(stat)}" + (" ≫ 5" if stat > row.model_fit_limit else f", expected ≤ {row.model_fit_limit:.1f}")
    text = f"{nis}; {row.model_fit_worst_channel} off by {_signed(100 * row.model_fit_offset)} %"
    return text + ("; alarm within the first steps" if row.model_fit_early_alarm else "")


def _signed(value: float) -> str:
    """A signed percentage with the minus sign of print: "+8.0", "−7.0"."""
    return f"{value:+.1f}".replace("-", "−")


def _short(value: float) -> str:
    return f"{value:.0f}" if value >= 10 else f"{value:.1f}"


def verdict_lines(config: Config, summary: pd.DataFrame, time_unit: str | None,
                  sensor: dict[str, tuple[str, ...]] | None = None) -> list[str]:
    """One line per run: the first alarm, the first fault isolated and when, the faults held
    in order, the final state with its probability (labelled where it is the floor's cap)
    and the evidence for it, alarms (stretches away from normal) and changes within them,
    the model-fit check; with truth, ε_d, ε_i and the wrong-isolation steps; the held
    fault's severity and RUL in short (with the ``severity`` and ``rul`` columns of
    :func:`pumpdiag_cli.report.held_severity.with_severity`); what a damaged sensor had
    marked missing (``sensor``: run id → notes)."""
    from pumpdiag_cli.report.held_severity import line_fragment

    method, alpha = verdict_method(config)
    rows = summary[(summary["method"] == method) & (summary["alpha_p"] == alpha)]
    run = rows["run"] if "run" in rows else rows["scenario"] + "_" + rows["seed"].astype(str)

    def when(step, t, label) -> str:
        if step is None or np.isnan(step):
            return "never"
        if isinstance(label, str):
            return f"step {int(step)} ({label})"
        unit = f" {time_unit}" if time_unit else ""
        return f"step {int(step)}" + (f" (t = {t:g}{unit})" if time_unit is not None and not np.isnan(t) else "")

    def column(name: str, fill=np.nan) -> np.ndarray:
        return rows[name].to_numpy() if name in rows else np.full(len(rows), fill, dtype=object)

    names = {"S0": "normal", **{k: f.name for k, f in config.faults.items()}}
    lines = []
    first_t, first_at = column("first_alarm_time"), column("first_alarm_at", None)
    fi_t, fi_at = column("first_isolated_time"), column("first_isolated_at", None)
    length = column("run_steps", None)
    for i, r in enumerate(rows.itertuples(index=False)):
        state = getattr(r, "first_isolated_state", None)
        state = state if isinstance(state, str) else None   # None or NaN: none isolated
        if "first_isolated_state" in rows:
            iso = (f"first isolated {state} {names.get(state, '')} at {when(r.first_isolated_step, fi_t[i], fi_at[i])}"
                   if state else "first isolated none")
            iso += f"; held {held_text(r.held, None if length[i] is None else int(length[i]))}"
        else:   # a frame without the held record (older callers): the last fault isolated
            iso = (f"isolated {r.isolated} {r.isolated_name} at step {int(r.isolated_step)}" if r.isolated
                   else "isolated none")
        final = f"final {r.final_state} {names.get(r.final_state, '')}".rstrip()
        how = p_text(r.final_p, getattr(r, "final_p_at_cap", None))
        if getattr(r, "evidence_word", None) is not None:
            n = int(r.evidence_steps)
            how += (f"; evidence {r.evidence_word}: LLR {r.evidence_llr:.1f} nats over {n} "
                    f"step{'s' if n != 1 else ''} vs {r.evidence_against}")
        alarms = f"{r.alarms} alarm{'s' if r.alarms != 1 else ''}"
        if "changes" in rows:
            alarms += f", {r.changes} change{'s' if r.changes != 1 else ''} within"
        line = (f"{run.iloc[i]}: first alarm {when(r.first_alarm_step, first_t[i], first_at[i])}; {iso}; "
                f"{final} ({how}); {alarms}{fit_text(r)}")
        if "eps_d" in rows and r.fault:
            eps_d = tables.fmt(r.eps_d)
            if getattr(r, "eps_d_unscored", False):
                eps_d = "not scored (alarm on before onset)"
            line += f"; true {r.fault}: ε_d {eps_d}, ε_i {tables.fmt(r.eps_i)}"
            if not np.isnan(r.wrong_isolation_steps):
                line += f", wrong isolation {int(r.wrong_isolation_steps)} steps"
        if "rul" in rows and (short := line_fragment(config, {"severity": r.severity, "rul": r.rul})):
            line += f"; {short}"
        notes = (sensor or {}).get(str(run.iloc[i]))
        if notes:
            line += "; sensor: " + ", ".join(notes)
        lines.append(line + f" [{tables.method_label(method, alpha)}]")
    return lines


def fit_warning(summary: pd.DataFrame, source: str = "this file") -> str | None:
    """One warning block for the runs of ``source`` on which the model does not fit (None
    if it fits on all): how many, their median NIS against what passes, the channel most
    often furthest off and its median offset, and what to do."""
    if "model_fit_ok" not in summary or summary.empty:
        return None
    per_run = summary.drop_duplicates(["run"] if "run" in summary else ["scenario", "seed"])
    bad = per_run[~per_run["model_fit_ok"].astype(bool)]
    if bad.empty:
        return None
    channel = bad["model_fit_worst_channel"].mode().iloc[0]
    off = bad.loc[bad["model_fit_worst_channel"] == channel, "model_fit_offset"].median()
    stat = bad["model_fit_statistic"].median()
    nis = "no healthy steps to check" if np.isnan(stat) else (
        f"NIS {_short(stat)}, expected ≤ {bad['model_fit_limit'].median():.1f}")
    early = int(bad["model_fit_early_alarm"].sum())
    return (f"warning: the model does not fit this pump on {len(bad)} of {len(per_run)} runs of {source} "
            f"({nis}; {channel} off by {_signed(100 * off)} %"
            + (f"; {early} run(s) alarm within their first steps" if early else "") + ").\n"
            "  Its alarms and verdicts are not to be trusted: alarms before onset count as false alarms, "
            "and no ε_d is scored from them.\n"
            f"  To fix: {CALIBRATE_ADVICE}, then diagnose with the calibrated config (--config).")


def summary_json(config: Config, summary: pd.DataFrame, time_unit: str | None,
                 sensor: dict[str, tuple[str, ...]] | None = None) -> str:
    """summary.json: settings, then per run its methods, model fit and fault (if known),
    and for a run whose sensor checks marked samples missing, its ``sensor`` notes; the
    ``held`` list and (with the severity outputs) ``severity`` and ``rul`` are nested objects.

    The text is what ``json.dumps(doc, indent=1, ensure_ascii=False)`` gives for the nested
    document (runs in order of first appearance, each with its ``methods``, then its
    ``model_fit`` and ``fault``); it is assembled column by column instead, since Python's
    indenting encoder takes seconds for 10,000 runs."""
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
    objects = [c for c in ("held", "severity", "rul") if c in summary]
    cells = {c: _json_cells(summary[c], c.endswith(("_step", "_steps")) or c == "flicker") for c in summary.columns
             if c not in objects}
    for c in objects:
        cells[c] = [_indented(v, 5) for v in summary[c]]
    run_cols = [c for c in summary.columns if any(c.startswith(p) for p in RUN_GROUPS.values())]
    keys = _grouped(cells, [c for c in summary.columns if c not in id_cols and c != "fault" and c not in run_cols],
                    METHOD_GROUPS, 5)
    run_keys = _grouped(cells, run_cols, RUN_GROUPS, 3)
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
        text += "".join(f',\n   {_json_scalar(k)}: {cells[k][first]}' for k in run_keys)
        if fault is not None:   # the run's true fault ("" → null), after its methods
            text += ',\n   "fault": ' + ("null" if fault[last] == '""' else fault[last])
        notes = (sensor or {}).get(str(summary[id_cols[0]].iloc[first])) if id_cols == ["run"] else None
        if notes:
            text += ',\n   "sensor": [\n' + ",\n".join(f"    {_json_scalar(n)}" for n in notes) + "\n   ]"
        runs.append(text + "\n  }")
    return head[:-2] + ',\n "runs": [\n' + ",\n".join(runs) + "\n ]\n}\n"


def _grouped(cells: dict[str, list[str]], columns: list[str], groups: dict[str, str], depth: int) -> list[str]:
    """``columns`` with each group's columns replaced (at its first one's place) by one
    nested object, its cells put in ``cells`` under the group's key, indented as
    json.dumps(indent=1) indents an object whose keys sit at ``depth`` spaces."""
    keys: list[str] = []
    for c in columns:
        group = next((g for g, p in groups.items() if c.startswith(p)), None)
        if group is None:
            keys.append(c)
            continue
        if group in keys:
            continue
        keys.append(group)
        members = [m for m in columns if m.startswith(groups[group])]
        pad, inner = " " * depth, " " * (depth + 1)
        names = [_json_scalar(m[len(groups[group]):]) for m in members]
        cells[group] = ["{\n" + ",\n".join(f"{inner}{n}: {v}" for n, v in zip(names, values)) + f"\n{pad}}}"
                        for values in zip(*(cells[m] for m in members))]
    return keys


def _indented(value, depth: int) -> str:
    """``value`` as json.dumps(indent=1) writes it nested at ``depth`` spaces."""
    return json.dumps(value, indent=1, ensure_ascii=False, default=json_number).replace("\n", "\n" + " " * depth)


def _json_cells(column: pd.Series, whole: bool) -> list[str]:
    """Each value of a summary column as JSON text: NaN → null; ``whole`` numbers as integers."""
    values = column.astype(object).where(column.notna(), None).tolist()
    if whole:
        return ["null" if v is None else str(int(v)) for v in values]
    return [_json_scalar(v) for v in values]


def _json_scalar(value) -> str:
    """One scalar as ``json.dumps(value, ensure_ascii=False)`` writes it."""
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
