"""REPORT.md of ``pumpdiag reproduce``: our tables beside the paper's and an honest
reading of each of the paper's claims, decided from the numbers of this run.

Pure functions of tables and arrays; :mod:`pumpdiag_cli.commands.reproduce` writes the file.
A claim compares medians over seeds: strictly better is "yes", equal (to 1e-12) is a
**tie**, which is reported as such and never counted as support; "never" (NaN) is later
than any step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config, dump_config
from pumpdiag_cli.report.tables import markdown_table

YES, TIE, NO = "yes", "tie", "no"


class Cell(NamedTuple):
    """One case of a claim: the numbers compared, and the outcome (yes / tie / no / None)."""

    text: str
    outcome: str | None


class Check(NamedTuple):
    """A claim checked over cases (faults, or pair × fault): one row of the checks table."""

    claim: str
    cells: Mapping[str, Cell]
    paper: bool = True     # a claim of the paper (SPEC §9), or one of our own checks


def _median(t3: pd.DataFrame, scenario: str, method: str, alpha: float, col: str) -> float:
    row = t3[(t3["scenario"] == scenario) & (t3["method"] == method) & (abs(t3["alpha_p"] - alpha) < 1e-12)]
    return float(row[col].iloc[0]) if len(row) else math.nan


def _num(x: float) -> str:
    return "never" if math.isnan(x) else f"{x:.3f}"


def earlier(a: float, b: float) -> Cell:
    """Is ε ``a`` earlier than ε ``b``? NaN (never) is later than any step; equal is a tie."""
    a_inf = math.inf if math.isnan(a) else a
    b_inf = math.inf if math.isnan(b) else b
    if a_inf == b_inf or (math.isfinite(a_inf) and math.isfinite(b_inf) and abs(a - b) <= 1e-12):
        return Cell(f"{_num(a)} = {_num(b)}", TIE)
    if a_inf < b_inf:
        return Cell(f"{_num(a)} < {_num(b)}", YES)
    return Cell(f"{_num(a)} > {_num(b)}", NO)


def more(a: float, b: float, digits: int = 2) -> Cell:
    """Is count ``a`` larger than count ``b``? Equal is a tie."""
    if abs(a - b) <= 1e-12:
        return Cell(f"{a:.{digits}f} = {b:.{digits}f}", TIE)
    return Cell(f"{a:.{digits}f} {'>' if a > b else '<'} {b:.{digits}f}", YES if a > b else NO)


def held_steps(p: np.ndarray, states: Sequence[str], held: str, onset: int, threshold: float) -> np.ndarray:
    """Per seed, the steps from ``onset`` on with state ``held`` above ``threshold``.

    ``p`` is (seeds, steps, m) with the states on the last axis (Eq. 13's assessment of
    ``held``); returns (seeds,) integer counts.
    """
    return (p[:, onset:, list(states).index(held)] > threshold).sum(axis=1)


def single_fault_checks(t3: pd.DataFrame, faults: Sequence[str], alphas: Sequence[float],
                        s4_as_s3: Cell | None = None) -> list[Check]:
    """Every single-fault claim of SPEC §9 (and our own range check of the MM) per fault.

    ``s4_as_s3``, if given, is the measured "MM holds S3 wrongly during S4" cell.
    """
    fused = sorted(a for a in alphas if a < 1)
    hi, lo = (max(fused), min(fused)) if fused else (math.nan, math.nan)
    checks: list[Check] = []

    def per_fault(claim: str, cell) -> None:
        checks.append(Check(claim, {f: cell(f) for f in faults}))

    def med(f, method, a, col):
        return _median(t3, f, method, a, col)

    for a in sorted(fused, reverse=True):
        per_fault(f"SVM-MM({a:g}) detects earlier than MM (median ε_d)",
                  lambda f, a=a: earlier(med(f, "SVM-MM", a, "eps_d_median"), med(f, "MM", 1.0, "eps_d_median")))
    for a in sorted(fused, reverse=True):
        per_fault(f"SVM-MM({a:g}) isolates earlier than MM (median ε_i)",
                  lambda f, a=a: earlier(med(f, "SVM-MM", a, "eps_i_median"), med(f, "MM", 1.0, "eps_i_median")))
    if len(fused) >= 2:
        per_fault(f"detection more so at {lo:g} than at {hi:g} (median ε_d)",
                  lambda f: earlier(med(f, "SVM-MM", lo, "eps_d_median"), med(f, "SVM-MM", hi, "eps_d_median")))
        per_fault(f"isolation more so at {lo:g} than at {hi:g} (median ε_i)",
                  lambda f: earlier(med(f, "SVM-MM", lo, "eps_i_median"), med(f, "SVM-MM", hi, "eps_i_median")))
        per_fault(f"more fluctuation at {lo:g} than at {hi:g} (mean false-alarm steps before onset)",
                  lambda f: more(med(f, "SVM-MM", lo, "false_alarm_steps_mean"),
                                 med(f, "SVM-MM", hi, "false_alarm_steps_mean")))
    if s4_as_s3 is not None:
        checks.append(Check("MM holds S3 wrongly during S4 (mean steps after onset with p_S3 > threshold)",
                            {f: (s4_as_s3 if f == "S4" else Cell("—", None)) for f in faults}))

    def in_range(f):
        d = med(f, "MM", 1.0, "eps_d_median")
        return Cell(f"{_num(d)}", YES if 0.2 <= d <= 0.8 else NO)

    checks.append(Check("(ours, not the paper's) MM median ε_d in [0.2, 0.8], the paper's 0.43–0.79 widened",
                        {f: in_range(f) for f in faults}, paper=False))
    return checks


def verdict(check: Check) -> str:
    """A row's verdict: holds only where every case is strictly better; ties are said."""
    groups: dict[str, list[str]] = {YES: [], TIE: [], NO: []}
    for case, cell in check.cells.items():
        if cell.outcome is not None:
            groups[cell.outcome].append(case)
    n = sum(len(v) for v in groups.values())
    if n and len(groups[YES]) == n:
        return "**holds**"
    if n and len(groups[TIE]) == n:
        return "**tie** (not confirmed)"
    if n and len(groups[NO]) == n:
        return "**does not hold**"
    words = {YES: "holds for", TIE: "tie for", NO: "**not** for"}
    return "; ".join(f"{words[k]} {', '.join(v)}" for k, v in groups.items() if v)


def tally(checks: Sequence[Check]) -> dict[str, int]:
    """How many rows hold, are all ties, fail everywhere, or are mixed."""
    out = {"holds": 0, "tie": 0, "does not hold": 0, "mixed": 0}
    for c in checks:
        v = verdict(c)
        key = {"**holds**": "holds", "**tie** (not confirmed)": "tie", "**does not hold**": "does not hold"}.get(v, "mixed")
        out[key] += 1
    return out


def checks_table(checks: Sequence[Check], cases: Sequence[str], case_title: str = "") -> str:
    """One compact table: a row per claim, a column per case, and the row's verdict."""
    rows = [[check.claim, *(check.cells[c].text if c in check.cells else "—" for c in cases), verdict(check)]
            for check in checks]
    return markdown_table(["claim", *(f"{case_title}{c}" for c in cases), "verdict"], rows)


DEFINITIONS = (
    "k₀ is the fault's onset (its first ramp step) and T the ramp's length in steps ({ramp} here): the fault "
    "grows from nothing at k₀ to full size at k₀ + T.\n\n"
    "- **ε_d (detection)** = (k_d − k₀)/T, where k_d is the first step k ≥ k₀ at which p_S0, the normal "
    "state's probability, falls below the threshold ({threshold:g}).\n"
    "- **ε_i (isolation)** = (k_i − k₀)/T, where k_i is the first step k ≥ k₀ at which the true fault's "
    "probability rises above the threshold.\n\n"
    "Smaller is earlier: 0 is at onset, 0.5 halfway up the ramp, 1 at its end; **ε > 1 means after the ramp**, "
    "once the fault is already at full size; \"/\" or \"never\" means not within the run. False-alarm steps: steps "
    "before onset with p_S0 below the threshold; wrong-isolation steps: steps after onset with another fault above it."
)


def definitions(config: Config) -> str:
    return DEFINITIONS.format(ramp=config.schedule.ramp_steps, threshold=config.diagnosis.threshold)


def build_report(config: Config, sections: Sequence[tuple[str, str]], preface: str = "") -> str:
    """Assemble REPORT.md: title, ``preface`` (provenance, bottom line), the titled Markdown
    ``sections`` in order, and the resolved config."""
    parts = ["# pumpdiag: reproduction of Yu et al. (2022)", "",
             "Yu et al., \"A Multi-Model Diagnosis Method for Slowly Varying Faults of Plunger Pump\", "
             "J. Mar. Sci. Eng. 2022, 10(12), 1968, https://doi.org/10.3390/jmse10121968. Generated by "
             "`pumpdiag reproduce`; every number below comes from this run (the config is at the end).", ""]
    if preface:
        parts += [preface.rstrip(), ""]
    for title, body in sections:
        parts += [f"## {title}", "", body.rstrip(), ""]
    parts += ["## The configuration used", "", "```yaml", dump_config(config).rstrip(), "```", ""]
    return "\n".join(parts)
