"""`pumpdiag compare`'s summary: each method's delays and false-alarm rates with 90 % intervals,
the methods matched at a false-alarm rate, and the reading of who wins.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.comparison import HEALTHY, Z_90, comparison_plan


def _mean_interval(v: np.ndarray) -> tuple[float, float, float]:
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return (np.nan,) * 3
    m = float(v.mean())
    half = Z_90 * float(v.std(ddof=1)) / np.sqrt(len(v)) if len(v) > 1 else np.nan
    return m, m - half, m + half


def _median_interval(v: np.ndarray) -> tuple[float, float, float]:
    """Median with its distribution-free 90 % interval (order statistics, binomial ranks)."""
    from scipy.stats import binom

    v = np.sort(v[~np.isnan(v)])
    n = len(v)
    if n == 0:
        return (np.nan,) * 3
    lo = int(binom.ppf(0.05, n, 0.5))
    hi = int(binom.isf(0.05, n, 0.5))
    return float(np.median(v)), float(v[max(lo - 1, 0)]), float(v[min(hi, n - 1)])


def wilson(k: float, n: float) -> tuple[float, float, float]:
    """A proportion k/n with its 90 % Wilson interval."""
    if n == 0:
        return (np.nan,) * 3
    p = k / n
    centre = (p + Z_90**2 / (2 * n)) / (1 + Z_90**2 / n)
    half = Z_90 * np.sqrt(p * (1 - p) / n + Z_90**2 / (4 * n * n)) / (1 + Z_90**2 / n)
    return float(p), float(max(centre - half, 0.0)), float(min(centre + half, 1.0))


def rate_interval(counts: np.ndarray, steps: float) -> tuple[float, float, float]:
    """Events per step with a 90 % interval: over seeds (CLT) when there are ≥ 30 events,
    else the exact Poisson interval of the total."""
    from scipy.stats import chi2

    counts = np.asarray(counts, dtype=float)
    total, n = counts.sum(), len(counts)
    rate = total / (n * steps)
    if total >= 30 and n > 1:
        half = Z_90 * counts.std(ddof=1) / np.sqrt(n) / steps
        return rate, max(rate - half, 0.0), rate + half
    lo = chi2.ppf(0.05, 2 * total) / 2 if total > 0 else 0.0
    hi = chi2.ppf(0.95, 2 * total + 2) / 2
    return rate, lo / (n * steps), hi / (n * steps)


SUMMARY_COLUMNS = (
    "scenario", "method", "threshold", "seeds", "healthy_seeds", "healthy_steps",
    "arl0", "arl0_lo", "arl0_hi", "false_alarms_per_1000", "false_alarms_per_1000_lo", "false_alarms_per_1000_hi",
    "episodes_per_1000", "episodes_per_1000_lo", "episodes_per_1000_hi",
    "delay_mean", "delay_mean_lo", "delay_mean_hi", "delay_median", "delay_median_lo", "delay_median_hi",
    "missed", "missed_lo", "missed_hi",
    "isolation_delay_mean", "isolation_delay_mean_lo", "isolation_delay_mean_hi",
    "isolation_delay_median", "isolation_delay_median_lo", "isolation_delay_median_hi",
    "wrong_isolations", "wrong_isolations_lo", "wrong_isolations_hi", "isolated_by")


def healthy_summary(runs: pd.DataFrame) -> pd.DataFrame:
    """Per method × threshold over the healthy runs: ARL₀ (steps per false alarm), false
    alarms per 1,000 steps and alarm episodes per 1,000 steps, each with its 90 % interval."""
    rows = []
    for (method, threshold), part in runs.groupby(["method", "threshold"], sort=False):
        steps = float(part["steps"].iloc[0])
        rate, lo, hi = rate_interval(part["alarms"].to_numpy(), steps)
        ep = rate_interval(part["episodes"].to_numpy(), steps)
        rows.append({"method": method, "threshold": threshold, "healthy_seeds": len(part), "healthy_steps": steps,
                     "arl0": _inverse(rate), "arl0_lo": _inverse(hi), "arl0_hi": _inverse(lo),
                     "false_alarms_per_1000": 1000 * rate, "false_alarms_per_1000_lo": 1000 * lo,
                     "false_alarms_per_1000_hi": 1000 * hi, "episodes_per_1000": 1000 * ep[0],
                     "episodes_per_1000_lo": 1000 * ep[1], "episodes_per_1000_hi": 1000 * ep[2]})
    return pd.DataFrame(rows)


def _inverse(rate: float) -> float:
    return 1.0 / rate if rate > 0 else np.inf


def summarise(runs: pd.DataFrame, config: Config) -> pd.DataFrame:
    """compare.csv: per fault × method × threshold, every figure with its 90 % interval.

    Delays are in steps from onset, over the seeds that detected (isolated) at all within
    the run; ``missed`` is the share of seeds with no alarm before the ramp's end; wrong
    isolations the share, among seeds that isolated anything, whose first isolated fault
    was not the true one. Intervals: means ± 1.645 standard errors, medians by order
    statistics, shares by Wilson, rates over seeds (or exact Poisson below 30 events).
    """
    plan = comparison_plan(config)
    healthy = healthy_summary(runs[runs["scenario"] == HEALTHY])
    ramp = config.schedule.ramp_steps
    iso_by = {s.label: ("itself" if s.isolates else plan.isolating_label) for s in plan.methods}
    rows = []
    faults = runs[runs["scenario"] != HEALTHY]
    for (scenario, method, threshold), part in faults.groupby(["scenario", "method", "threshold"], sort=False):
        delay = part["detection_delay"].to_numpy(dtype=float)
        iso = part["isolation_delay"].to_numpy(dtype=float)
        wrong = part["wrong_isolation"].to_numpy(dtype=float)
        n = len(part)
        missed = wilson(float(np.sum(~(delay < ramp))), n)
        w = wrong[~np.isnan(wrong)]
        r = {"scenario": scenario, "method": method, "threshold": threshold, "seeds": n}
        for key, values in (("delay_mean", _mean_interval(delay)), ("delay_median", _median_interval(delay)),
                            ("missed", missed), ("isolation_delay_mean", _mean_interval(iso)),
                            ("isolation_delay_median", _median_interval(iso)),
                            ("wrong_isolations", wilson(float(w.sum()), len(w)))):
            r[key], r[f"{key}_lo"], r[f"{key}_hi"] = values
        r["isolated_by"] = iso_by.get(method, "")
        rows.append(r)
    table = pd.DataFrame(rows)
    if len(healthy):
        table = table.merge(healthy, on=["method", "threshold"], how="left")
    else:
        for col in SUMMARY_COLUMNS:
            if col not in table:
                table[col] = np.nan
    return table[list(SUMMARY_COLUMNS)]


# ---------------------------------------------------------------- matched ARL₀

def at_arl0(points: pd.DataFrame, target: float, column: str = "delay_mean") -> tuple[float, str]:
    """``column`` of one method's operating characteristic at ARL₀ = ``target``.

    Linear in log ARL₀ between the two thresholds that bracket the target. Returns (value,
    how): "interpolated"; "bound" (the target lies beyond every measured ARL₀ but below a
    threshold that raised no alarm, whose value is then an upper bound on the delay); or
    (NaN, "unreached").
    """
    p = points.sort_values("arl0")
    finite = p[np.isfinite(p["arl0"]) & p[column].notna()]
    x, y = np.log(finite["arl0"].to_numpy()), finite[column].to_numpy()
    t = np.log(target)
    for i in range(len(x) - 1):
        if x[i] <= t <= x[i + 1]:
            f = 0.0 if x[i + 1] == x[i] else (t - x[i]) / (x[i + 1] - x[i])
            return float(y[i] + f * (y[i + 1] - y[i])), "interpolated"
    if len(x) and x[-1] == t:
        return float(y[-1]), "interpolated"
    silent = p[~np.isfinite(p["arl0"]) & p[column].notna()]
    if (len(x) == 0 or t > x[-1]) and len(silent) and silent["arl0_lo"].max() >= target:
        return float(silent[column].min()), "bound"
    return float("nan"), "unreached"


def matched(summary: pd.DataFrame, targets: Sequence[float]) -> pd.DataFrame:
    """Mean delay, missed share and wrong isolations of every fault × method at each ARL₀."""
    rows = []
    for (scenario, method), part in summary.groupby(["scenario", "method"], sort=False):
        for target in targets:
            delay, how = at_arl0(part, target)
            missed, _ = at_arl0(part, target, "missed")
            iso, _ = at_arl0(part, target, "isolation_delay_mean")
            rows.append({"scenario": scenario, "method": method, "arl0": target, "delay_mean": delay, "how": how,
                         "missed": missed, "isolation_delay_mean": iso})
    return pd.DataFrame(rows)


def _fmt_delay(value: float, how: str) -> str:
    if how == "unreached" or np.isnan(value):
        return "not reached"
    return ("≤ " if how == "bound" else "") + f"{value:.1f}"


def which_method_wins(summary: pd.DataFrame, config: Config) -> str:
    """The verdict at matched ARL₀, in plain sentences built from the numbers."""
    targets = config.compare.arl0_targets
    m = matched(summary, targets)
    seeds = int(summary["seeds"].max()) if len(summary) else 0
    lines = [f"Mean detection delay (steps from onset) of each method at matched false-alarm rates: ARL₀ "
             f"(mean healthy steps between false alarms) interpolated on each method's own threshold grid, "
             f"{seeds} seeds per fault, healthy runs of {config.compare.healthy_steps:,} steps per seed. "
             "\"≤\": the method raised no false alarm at a threshold, so its delay at this ARL₀ is at most that "
             "threshold's; \"not reached\": no threshold of its grid reaches this ARL₀.", ""]
    methods = list(dict.fromkeys(summary["method"]))
    header = ["fault", "ARL₀", *methods]
    rows = []
    verdicts = []
    for target in targets:
        for scenario, part in m[m["arl0"] == target].groupby("scenario", sort=False):
            part = part.set_index("method")
            rows.append([scenario, f"{target:,.0f}", *(_fmt_delay(part.loc[x, "delay_mean"], part.loc[x, "how"])
                                                      if x in part.index else "" for x in methods)])
            ok = part[part["how"] == "interpolated"].sort_values("delay_mean")
            if len(ok) == 0:
                verdicts.append(f"- ARL₀ {target:,.0f}, {scenario}: no method reaches this false-alarm rate on its grid.")
                continue
            best = ok.iloc[0]
            text = (f"- ARL₀ {target:,.0f}, {scenario}: **{ok.index[0]}** detects first, {best.delay_mean:.1f} steps "
                    f"after onset on average (missed within the ramp: {best.missed:.0%})")
            if len(ok) > 1:
                second = ok.iloc[1]
                text += (f", {second.delay_mean - best.delay_mean:.1f} steps before {ok.index[1]} "
                         f"({second.delay_mean:.1f})")
            mm = part.loc["MM"] if "MM" in part.index else None
            if mm is not None and mm["how"] == "interpolated" and ok.index[0] != "MM":
                text += f"; the paper's MM needs {mm.delay_mean:.1f}"
            verdicts.append(text + ".")
    from pumpdiag_cli.report.tables import markdown_table

    lines.append(markdown_table(header, rows))
    wins = [v.split("**")[1] for v in verdicts if "**" in v]
    if wins:
        counts = pd.Series(wins).value_counts()
        lines.append(f"Overall: {counts.index[0]} detects first in {counts.iloc[0]} of {len(verdicts)} fault × ARL₀ "
                     "cases" + ("" if len(counts) == 1 else " (" + ", ".join(f"{k} {v}" for k, v in
                                                                        counts.iloc[1:].items()) + ")") + ".")
    lines += ["", *verdicts, ""]
    lines.append(_svm_mm_reading(m, summary, config))
    lines.append("")
    lines.append(_alternatives_reading(m, config))
    return "\n".join(lines)


def _svm_mm_reading(m: pd.DataFrame, summary: pd.DataFrame, config: Config) -> str:
    """Does SVM-MM's earlier ε_d (at the paper's threshold) survive matched false alarms?"""
    thr = config.diagnosis.threshold
    fused = [x for x in dict.fromkeys(summary["method"]) if x.startswith("SVM-MM(")]
    if "MM" not in set(summary["method"]) or not fused:
        return "SVM-MM or the MM is not among the compared methods, so the paper's claim is not tested here."
    sentences = []
    for label in fused:
        at = summary[np.isclose(summary["threshold"], thr) & summary["method"].isin(["MM", label])]
        raw = at.groupby("method")["delay_mean"].mean()
        fa = at.groupby("method")["arl0"].first()
        text = ""
        if "MM" in raw and label in raw:
            text = (f"At the paper's threshold ({thr:g}) {label} detects {raw['MM'] - raw[label]:.1f} steps "
                    f"{'earlier' if raw['MM'] > raw[label] else 'later'} than the MM on average over the faults, "
                    f"but with a false alarm every {_arl(fa[label])} healthy steps against {_arl(fa['MM'])} for the MM. ")
        gains = []
        for target in config.compare.arl0_targets:
            lead = _lead(m, target, "MM", label)
            if lead is not None:
                d, n_first, n = lead
                gains.append(f"{abs(d):.1f} steps {'earlier' if d > 0 else 'later'} at ARL₀ {target:,.0f} "
                             f"({n_first} of {n} faults earlier)")
        if gains:
            text += f"At matched false alarms {label} detects " + ", and ".join(gains) + "."
        sentences.append(text.strip())
    return "SVM-MM against the MM. " + " ".join(sentences)


def _arl(value: float) -> str:
    return "∞ (none seen)" if not np.isfinite(value) else f"{value:,.0f}"


def _lead(m: pd.DataFrame, target: float, base: str, other: str) -> tuple[float, int, int] | None:
    """Mean over faults of base's delay − other's at ARL₀ ``target``, and how many faults other detects first."""
    sel = m[(m["arl0"] == target) & (m["how"] == "interpolated")]
    a = sel[sel["method"] == base].set_index("scenario")["delay_mean"]
    b = sel[sel["method"] == other].set_index("scenario")["delay_mean"]
    both = [s for s in a.index if s in b.index]
    if not both:
        return None
    diff = np.array([a[s] - b[s] for s in both])
    return float(diff.mean()), int((diff > 0).sum()), len(both)


def _alternatives_reading(m: pd.DataFrame, config: Config) -> str:
    """Whether the IMM prior or the log-linear fusion changes the picture."""
    methods = list(dict.fromkeys(m["method"]))
    pairs = [(x, "MM", "the IMM prior against the MM's floor") for x in methods if x.startswith("IMM(")]
    pairs += [(x, "SVM-MM" + x[len("log-linear"):], f"log-linear against linear fusion at α_p = {x[len('log-linear') + 1:-1]}")
              for x in methods if x.startswith("log-linear(") and "SVM-MM" + x[len("log-linear"):] in methods]
    if not pairs:
        return "Neither the IMM prior nor the log-linear fusion is among the compared methods."
    out = []
    for target in config.compare.arl0_targets:
        sel = m[(m["arl0"] == target) & (m["how"] == "interpolated")]
        parts = []
        for new, base, what in pairs:
            lead = _lead(m, target, base, new)
            if lead is not None:
                d, n_first, n = lead
                parts.append(f"{what}: {abs(d):.1f} steps {'earlier' if d > 0 else 'later'} on average "
                             f"({n_first} of {n} faults earlier)")
        if not sel.empty:
            winners = sel.loc[sel.groupby("scenario")["delay_mean"].idxmin()]
            won = [f"{r.scenario} ({r.method})" for r in winners.itertuples()
                   if r.method.startswith("IMM(") or r.method.startswith("log-linear(")]
            parts.append("so they win " + ", ".join(won) if won else "and neither wins any fault")
        if parts:
            out.append(f"At ARL₀ {target:,.0f}, " + "; ".join(parts) + ".")
    return "IMM prior and log-linear fusion. " + " ".join(out)
