"""The severity and RUL of the fault a verdict holds (issue 24, item 4): what summary.json's
``severity`` and ``rul`` keys and the verdict line's short form say about each run × method
at the end of the run, from the rows of severity.csv.

Kept apart from the verdict text (:mod:`.verdict_text`): :func:`with_severity` adds the
``severity`` and ``rul`` columns (one dict each) to the verdict table, summary.json writes
them as nested objects and the line appends :func:`line_fragment` of them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config
from pumpdiag_cli.prognosis.rul import limit_severity
from pumpdiag_cli.pump.faults import combined_theta
from pumpdiag_cli.report import tables

#: The fault name of severity.csv's rows of the candidates' mixture (before isolation).
MIXTURE = "any"
#: The verdict table's columns this module adds (summary.json's nested objects).
COLUMNS = ("severity", "rul")

#: What summary.json and the line say when ``prognosis.limit`` is left at its default.
CATALOGUED_LIMIT = ("the catalogued size (s = 1); prognosis.limit unset: set prognosis.limit for your own "
                    "failure criterion")

#: Key of a run × method × fault: (run, seed, method label, fault).
Key = tuple[str, str, str, str]


def limit_is_set(config: Config) -> bool:
    """Whether the config names its own failure criterion: a ``prognosis.limit`` other than
    the default, the catalogued size s = 1."""
    from pumpdiag_cli.config import SeverityLimit

    return config.prognosis.limit != SeverityLimit()


def held_estimates(config: Config, frame: pd.DataFrame) -> dict[Key, dict[str, Any]]:
    """Per run × method × fault of severity.csv's rows ``frame`` (all steps of each run):
    the last reported step's ŝ, its interval and rate, the RUL (steps, interval, time
    unit), the severity limit and the first step at which ŝ reached it (None if never)."""
    out: dict[Key, dict[str, Any]] = {}
    if frame is None or not len(frame):
        return out
    limits: dict[tuple[str, str], float] = {}
    for model_set, fault in frame[["model_set", "fault"]].drop_duplicates().itertuples(index=False):
        base = () if model_set == "S0" else (model_set,)
        limits[(model_set, fault)] = np.nan if fault == MIXTURE else limit_severity(
            config, combined_theta(config, base), combined_theta(config, (fault,)))
    limit = np.array([limits[(m, f)] for m, f in zip(frame["model_set"], frame["fault"])], dtype=float)
    work = frame.assign(limit_x=limit, reached_x=np.where(frame["s_hat"].to_numpy() >= limit, frame["step"], np.nan))
    keys = ["run", "seed", "method", "alpha_p", "fault"]
    candidate = frame["candidate"].to_numpy(dtype=bool) if "candidate" in frame else np.zeros(len(frame), bool)
    # a fault's own rows: its isolated reports (its candidate rows beside them are the window's)
    own = work[~candidate | (work["fault"] == MIXTURE).to_numpy()] if candidate.any() else work
    grouped = own.groupby(keys, sort=False, dropna=False)
    reached = grouped["reached_x"].min()
    first = grouped["step"].min()
    last = own.sort_values("step", kind="stable").groupby(keys, sort=False, dropna=False).tail(1)
    weights = _candidate_weights(frame, last)
    doubts = _unconfirmed(frame[candidate], last) if candidate.any() else {}
    for r in last.itertuples(index=False):
        hit = reached.loc[(r.run, r.seed, r.method, r.alpha_p, r.fault)]
        key = (str(r.run), str(r.seed), tables.method_label(r.method, r.alpha_p), str(r.fault))
        out[key] = {"step": int(r.step), "s_hat": float(r.s_hat), "s_lo": float(r.s_lo), "s_hi": float(r.s_hi),
                    "s_rate": float(r.s_rate), "rul_steps": float(r.rul_steps), "rul_lo": float(r.rul_lo),
                    "rul_hi": float(r.rul_hi), "rul_time": float(r.rul_time), "limit": float(r.limit_x),
                    "limit_reached_step": None if np.isnan(hit) else int(hit)}
        if r.fault == MIXTURE:   # before isolation: the candidates' weights at that step, the earliest RUL
            at = weights.get((r.run, r.seed, r.method, r.alpha_p, r.step), {})
            out[key].update(earliest=float(r.rul_earliest), candidates=at)
        elif candidate.any():    # prognosis.from_detection: does the fault's own filter confirm it?
            doubt = doubts.get((r.run, r.seed, r.method, r.alpha_p, r.step))
            out[key]["confirmed"] = doubt is None
            if doubt is not None:
                out[key]["unconfirmed"] = {"isolated_step": int(first.loc[(r.run, r.seed, r.method, r.alpha_p, r.fault)]),
                                           "filter_weight": doubt.get(str(r.fault)),
                                           "candidates": doubt}
    return out


def _unconfirmed(candidates: pd.DataFrame, last: pd.DataFrame) -> dict[tuple, dict[str, float]]:
    """The isolated faults of ``last`` whose step still has candidate rows: an isolation the
    fault's own severity filter does not confirm (it weighs less than
    ``prognosis.confirm_weight`` among the candidates, so their window stays open). Each:
    every candidate's filter weight at that step, largest first."""
    isolated = last[last["fault"] != MIXTURE]
    if not len(isolated) or "filter_weight" not in candidates:
        return {}
    keys = ["run", "seed", "method", "alpha_p", "step"]
    rows = candidates[candidates["fault"] != MIXTURE].merge(isolated[keys].drop_duplicates(), on=keys)
    out: dict[tuple, dict[str, float]] = {}
    for r in rows.sort_values("filter_weight", ascending=False, kind="stable").itertuples(index=False):
        w = float(r.filter_weight)
        out.setdefault((r.run, r.seed, r.method, r.alpha_p, r.step), {})[str(r.fault)] = w if math.isfinite(w) else None
    return out


def _candidate_weights(frame: pd.DataFrame, last: pd.DataFrame) -> dict[tuple, dict[str, float]]:
    """Each mixture row of ``last``'s candidates and their weights (from ``frame``'s rows)."""
    mixture = last[last["fault"] == MIXTURE]
    if not len(mixture) or "candidate" not in frame:
        return {}
    keys = ["run", "seed", "method", "alpha_p", "step"]
    rows = frame[frame["candidate"].astype(bool) & (frame["fault"] != MIXTURE)].merge(mixture[keys], on=keys)
    out: dict[tuple, dict[str, float]] = {}
    for r in rows.itertuples(index=False):
        out.setdefault((r.run, r.seed, r.method, r.alpha_p, r.step), {})[str(r.fault)] = float(r.weight)
    return out


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def fragment(config: Config, estimate: dict[str, Any] | None, fault: str) -> dict[str, Any]:
    """summary.json's ``severity`` and ``rul`` of a run × method holding ``fault`` ("" =
    none: both null). Once ŝ has reached the limit the RUL is 0 [0, 0] with
    ``limit_reached_step``, never ∞; a RUL that is not reached at that probability (the
    rate is not positive) is null. ``rul.limit`` is the severity the RUL counts to;
    ``rul.limit_source`` says where it comes from."""
    if estimate is not None and not fault and "candidates" in estimate:   # unisolated: the mixture
        steps, lo, hi, time, earliest = (_finite(estimate[k]) for k in ("rul_steps", "rul_lo", "rul_hi",
                                                                         "rul_time", "earliest"))
        return {"severity": None, "rul": {"steps": steps, "lo": lo, "hi": hi, "time": time, "limit": None,
                                          "limit_reached_step": None, "earliest": earliest,
                                          "candidates": estimate["candidates"], "step": estimate["step"]}}
    if not fault or estimate is None:
        return {"severity": None, "rul": None}
    e = estimate
    severity = {"state": fault, "estimate": e["s_hat"], "lo": e["s_lo"], "hi": e["s_hi"], "rate": e["s_rate"]}
    if "confirmed" in e:   # prognosis.from_detection: whether the fault's own severity filter confirms it
        severity["confirmed"] = e["confirmed"]
        if not e["confirmed"]:
            severity["unconfirmed"] = e["unconfirmed"]
    reached = e["limit_reached_step"]
    if reached is not None:
        steps = lo = hi = time = 0.0
    else:
        steps, lo, hi, time = (_finite(e[k]) for k in ("rul_steps", "rul_lo", "rul_hi", "rul_time"))
    source = "prognosis.limit" if limit_is_set(config) else CATALOGUED_LIMIT
    rul = {"steps": steps, "lo": lo, "hi": hi, "time": time, "limit": _finite(e["limit"]),
           "limit_reached_step": reached, "limit_source": source}
    return {"severity": severity, "rul": rul}


def rul_phrase(rul: dict[str, Any]) -> str:
    """A RUL as the verdict line and ``monitor --format text`` say it: "RUL 0 (limit reached at
    step 341)", "RUL not in sight (the severity is not growing)" or "RUL 23 steps [12, 61]"."""
    if rul["limit_reached_step"] is not None:
        return f"RUL 0 (limit reached at step {rul['limit_reached_step']})"
    if rul["steps"] is None:
        return "RUL not in sight (the severity is not growing)"
    hi = "∞" if rul["hi"] is None else f"{rul['hi']:.0f}"
    return f"RUL {rul['steps']:.0f} steps [{rul['lo']:.0f}, {hi}]"


def _weight(w: float) -> str:
    """A weight as the line shows it: "0.03", "< 0.01" (not "0.00": it is not zero)."""
    return "< 0.01" if 0 < w < 0.005 else f"{w:.2f}"


def unconfirmed_phrase(fault: str, doubt: dict[str, Any]) -> str:
    """"S4 isolated at step 180, unconfirmed: its severity filter weighs 0.03 of the
    candidates (S1 0.95)": an isolation its own severity filter contradicts."""
    w = doubt["filter_weight"]
    others = ", ".join(f"{f} {_weight(v)}" for f, v in doubt["candidates"].items() if f != fault and v is not None)
    weighs = "has no weight among the candidates" if w is None else f"weighs {_weight(w)} of the candidates"
    return (f"{fault} isolated at step {doubt['isolated_step']}, unconfirmed: its severity filter {weighs}"
            + (f" ({others})" if others else ""))


def line_fragment(config: Config, part: dict[str, Any]) -> str:
    """The verdict line's short form of :func:`fragment`, e.g. "S1 severity 1.02 [0.95,
    1.10], RUL 0 (limit reached at step 341)"; "" when no fault is held."""
    sev, rul = part.get("severity"), part.get("rul")
    if not sev and rul and "candidates" in rul:
        weights = ", ".join(f"{f} {w:.2f}" for f, w in sorted(rul["candidates"].items(), key=lambda t: -t[1]))
        steps = "not in sight" if rul["steps"] is None else f"{rul['steps']:.0f} steps"
        earliest = "none in sight" if rul["earliest"] is None else f"{rul['earliest']:.0f}"
        return f"unisolated: RUL {steps} (mixture of {weights}; earliest {earliest})"
    if not sev:
        return ""
    text = f"{sev['state']} severity {sev['estimate']:.2f} [{sev['lo']:.2f}, {sev['hi']:.2f}], {rul_phrase(rul)}"
    if sev.get("confirmed") is False:
        text = unconfirmed_phrase(sev["state"], sev["unconfirmed"]) + "; " + text
    if not limit_is_set(config):
        text += " to the catalogued size s = 1 (set prognosis.limit for your own)"
    return text


def with_severity(config: Config, summary: pd.DataFrame, held: dict[Key, dict[str, Any]] | None) -> pd.DataFrame:
    """The verdict table ``summary`` with each row's ``severity`` and ``rul`` (its held
    fault's, :func:`run_fragments`); unchanged when the severity outputs are off (None)."""
    fragments = run_fragments(config, summary, held)
    if fragments is None:
        return summary
    return summary.assign(severity=[f["severity"] for f in fragments], rul=[f["rul"] for f in fragments])


def run_fragments(config: Config, summary: pd.DataFrame, held: dict[Key, dict[str, Any]] | None
                  ) -> list[dict[str, Any]] | None:
    """:func:`fragment` of every row of the verdict table ``summary`` (its held fault is
    ``isolated``), in its order; None when the severity outputs are off (``held`` None)."""
    if held is None:
        return None
    runs = summary["run"] if "run" in summary else summary["scenario"]
    seeds = summary["seed"].astype(str) if "seed" in summary else None
    by_run: dict[tuple[str, str, str], dict[str, Any]] = {}
    if seeds is None:   # a file's runs are named by run alone
        by_run = {(k[0], k[2], k[3]): v for k, v in held.items()}
    out = []
    for i, (run, label, fault) in enumerate(zip(runs.astype(str), summary["label"], summary["isolated"])):
        fault = str(fault) if isinstance(fault, str) else ""
        if seeds is None:
            estimate = by_run.get((run, label, fault))
        else:
            estimate = held.get((run, seeds.iloc[i], label, fault))
        if not fault:   # nothing isolated: the candidates' mixture, if prognosis.from_detection made one
            estimate = (by_run.get((run, label, MIXTURE)) if seeds is None
                        else held.get((run, seeds.iloc[i], label, MIXTURE)))
        out.append(fragment(config, estimate, fault))
    return out
