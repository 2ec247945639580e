"""prognosis.csv / prognosis.md (beyond the paper): the per-seed severity and RUL metrics of
:func:`pumpdiag_cli.prognosis.rul.prognosis_metrics`, summarised per fault × method over seeds
(medians with the central 90 % interval; the coverage also pooled), and their Markdown."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config
from pumpdiag_cli.prognosis.rul import RUL_FRACTIONS, pooled_coverage
from pumpdiag_cli.report import tables

#: The method label of the evaluation-only row that is told the true fault at onset.
KNOWN = "known fault"
METRICS = ("severity_rmse", "coverage", *(f"rul_error_{int(f * 100)}" for f in RUL_FRACTIONS),
           "horizon", "alpha_lambda", "cone_mass")


def _quantiles(v: np.ndarray) -> tuple[float, float, float]:
    """Median, 5 % and 95 % quantiles; an infinite value (a forecast of "never") stays
    infinite instead of turning into NaN when interpolated against another."""
    if not len(v):
        return (np.nan,) * 3
    big = np.finfo(float).max / 4
    q = np.quantile(np.clip(v, -big, big), [0.5, 0.05, 0.95])
    return tuple(float(np.inf) if x >= big else float(x) for x in q)


def summarise(metrics: pd.DataFrame, unit: str = "seeds") -> pd.DataFrame:
    """Median and central 90 % interval over seeds of each metric, per fault × method;
    for the coverage also the pooled coverage over seeds × steps (:func:`~pumpdiag_cli.prognosis.rul.pooled_coverage`).
    ``unit`` names the count column: "seeds" for simulations, "runs" for a measurement file."""
    out = []
    keys = ["scenario", "fault", "order", "method", "alpha_p"]
    for key, part in metrics.groupby(keys, sort=False, dropna=False):
        row = dict(zip(keys, key))
        row[unit] = len(part)
        for m in METRICS:
            v = part[m].to_numpy(dtype=float)
            v = v[~np.isnan(v)]
            row[f"{m}_n"] = len(v)
            row[f"{m}_median"], row[f"{m}_lo"], row[f"{m}_hi"] = _quantiles(v)
            if m == "coverage":
                row["coverage_pooled"] = pooled_coverage(part["valid_steps"].to_numpy(),
                                                         part["covered_steps"].to_numpy())
        del row["alpha_lambda_median"], row["alpha_lambda_lo"], row["alpha_lambda_hi"]   # a share, not quantiles
        row["alpha_lambda_share"] = (part["alpha_lambda"].mean() if part["alpha_lambda"].notna().any() else np.nan)
        for m in (c for c in part.columns if c.startswith("weight_")):   # prognosis.models: median weights
            row[f"{m}_median"] = float(part[m].median()) if part[m].notna().any() else np.nan
        for m in (c for c in part.columns if c.endswith("_detection") or c == "forecast_share"):
            v = part[m].to_numpy(dtype=float)   # prognosis.from_detection: scored from detection on
            v = v[~np.isnan(v)]
            row[f"{m}_n"] = len(v)
            row[f"{m}_median"], row[f"{m}_lo"], row[f"{m}_hi"] = _quantiles(v)
        out.append(row)
    return pd.DataFrame(out)


def _cell(r: pd.Series, m: str) -> str:
    med = r[f"{m}_median"]
    if np.isnan(med):
        return "n/a"
    def num(v: float) -> str:
        if m == "horizon":
            return f"{v:.0f}"
        return "∞" if np.isinf(v) else f"{v:.3g}" if abs(v) >= 1000 else f"{v:.3f}"

    text = f"{num(med)} [{num(r[f'{m}_lo'])}, {num(r[f'{m}_hi'])}]"
    n = int(r["seeds"] if "seeds" in r else r["runs"])
    missing = int(n - r[f"{m}_n"])
    return text + (f" ({missing}/{n} n/a)" if missing else "")


def _coverage_cell(r: pd.Series) -> str:
    """The pooled coverage, then the per-seed median and interval (:func:`_cell`)."""
    per_seed = _cell(r, "coverage")
    unit = "seed" if "seeds" in r else "run"
    return per_seed if per_seed == "n/a" else f"{r['coverage_pooled']:.3f} (per {unit} {per_seed})"


def prognosis_markdown(config: Config, summary: pd.DataFrame) -> str:
    """prognosis.md's text. A summary counted in "runs" (a measurement file's, see
    :func:`summarise`) speaks of runs and names its rows by fault alone."""
    runs = "runs" in summary and "seeds" not in summary
    if runs:
        summary = summary.rename(columns={"runs": "seeds"})
    main, detection = _isolation_markdown(config, summary), _detection_markdown(summary)
    if runs:
        return _speak_of_runs(main) + ("\n" + _speak_of_runs(detection) if detection else "")
    return main + ("\n\n" + detection if detection else "")


def _isolation_markdown(config: Config, summary: pd.DataFrame) -> str:
    """prognosis.md's table, scored from each method's isolation on (counted in seeds)."""
    p = config.prognosis
    rows = []
    for _, r in summary.iterrows():
        label = r["method"] if r["method"] == KNOWN else tables.method_label(r["method"], r["alpha_p"])
        fault = r["fault"] if r["order"] == 1 else f"{r['fault']} (second)"
        rows.append([r["scenario"], fault, label, _cell(r, "severity_rmse"), _coverage_cell(r),
                     *(_cell(r, f"rul_error_{int(f * 100)}") for f in RUL_FRACTIONS), _cell(r, "horizon"),
                     "n/a" if np.isnan(r["alpha_lambda_share"]) else f"{r['alpha_lambda_share']:.2f}",
                     _cell(r, "cone_mass")])
    header = ["run", "fault", "method", "severity RMSE",
              f"{p.interval:.0%} coverage: pooled (per seed: median [90 %])",
              *(f"RUL rel. error at {int(f * 100)} %" for f in RUL_FRACTIONS), "prognostic horizon [steps]",
              f"α–λ pass share (α={p.alpha:g}, λ={p.lam:g})", "probability in the α cone at t_λ"]
    profile = config.schedule.profile
    params = ", ".join(f"{k}={v:g}" for k, v in profile.model_dump().items() if k != "kind")
    return (f"Severity profile: {profile.kind}{f' ({params})' if params else ''}; limit: "
            f"{_limit_text(config)}; estimator: {estimator_text(config)}. Medians over seeds with the central 90 % "
            "interval; \"n/a\" counts seeds on which the method had not isolated the fault (or did not hold it) at that "
            "step: forecasts start at each method's own isolation step, so a method that isolates after 50 % of the ramp "
            "has no forecast there (the diagnosis's delay, not the estimator's). RMSE and coverage over the "
            "steps from the method's isolation step on while it reports the true fault; the coverage is the share "
            "of all those seeds × steps inside the interval (what the interval is calibrated for), then the median "
            "and interval of each seed's share. RUL relative error "
            "|RUL̂ − RUL|/RUL at 25/50/75 % of the ramp. Prognostic horizon: steps before end of life from which "
            f"the median RUL stays within ±{p.alpha:g}·(EoL − onset) of the truth. α–λ: share of seeds whose "
            f"median forecast at λ = {p.lam:g} lies within (1 ± {p.alpha:g})·RUL, and the forecast's probability "
            "inside that cone. "
            f"\"{KNOWN}\" is told the true fault at onset (the estimator's own accuracy, not an online method).\n\n"
            + tables.markdown_table(header, rows))


def _detection_markdown(summary: pd.DataFrame) -> str:
    """prognosis.from_detection's table: the forecast from the first alarm on (the candidates'
    mixture before isolation), beside the table above's from isolation on; "" without it."""
    if "forecast_share_median" not in summary:
        return ""
    rows = []
    for _, r in summary[summary["method"] != KNOWN].iterrows():
        fault = r["fault"] if r["order"] == 1 else f"{r['fault']} (second)"
        rows.append([r["scenario"], fault, tables.method_label(r["method"], r["alpha_p"]), _cell(r, "forecast_share"),
                     *(_cell(r, f"rul_error_{int(f * 100)}_detection") for f in RUL_FRACTIONS)])
    return ("From detection on (`prognosis.from_detection`): from a method's first alarm until it isolates, "
            "the mixture of every candidate fault's forecast weighted by the candidates' evidence "
            "(`prognosis.candidate_weights`); after "
            "isolation the reported fault's. Share of the steps from the first alarm at or after onset to the "
            "true end of life with a forecast, and the relative RUL error of that forecast.\n\n"
            + tables.markdown_table(["run", "fault", "method", "steps with a forecast",
                                     *(f"RUL rel. error at {int(f * 100)} % from detection" for f in RUL_FRACTIONS)],
                                    rows))


def _speak_of_runs(text: str) -> str:
    """prognosis.md of a measurement file: rows by fault (the first column, which named a
    simulated scenario, dropped), and runs where the simulations have seeds."""
    head, table = text.split("\n\n", 1)
    lines = table.rstrip("\n").split("\n")
    cut = ["| " + line[2:].split(" | ", 1)[1] if i != 1 else "|" + line.split("|", 2)[2] for i, line in enumerate(lines)]
    for seed, run in (("seeds", "runs"), ("seed", "run")):
        head = head.replace(seed, run)
    return head + "\n\n" + "\n".join(cut).replace("per seed", "per run") + "\n"


def estimator_text(config: Config) -> str:
    p = config.prognosis
    rates = p.rate_change if isinstance(p.rate_change, tuple) else (p.rate_change,)
    if len(rates) == 1:
        return f"one constant-velocity UKF, rate change c = {rates[0]:g}"
    jumps = "; the manoeuvre models' rate jumps" if p.manoeuvre == "rate_jump" else ""
    return (f"IMM of {len(rates)} constant-velocity UKFs, c = {', '.join(f'{c:g}' for c in rates)} (quiet first; "
            f"switch probability {p.switch_probability:g}, manoeuvres of {p.manoeuvre_steps:g} steps{jumps}), "
            "moment-matched (s, ṡ)")


def _limit_text(config: Config) -> str:
    limit = config.prognosis.limit
    if hasattr(limit, "severity"):
        return f"s = {limit.severity:g}"
    if limit.relative_change is not None:
        return f"{limit.channel} changes by {100 * limit.relative_change:+g} % of nominal"
    return f"{limit.channel} changes by {limit.absolute_change:+g}"
