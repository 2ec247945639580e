"""`pumpdiag compare`: every method (MM, SVM, SVM-MM, IMM prior, log-linear fusion, χ²,
CUSUM, GLR) over seeds on the fault scenarios and on long healthy runs, for a grid of each
method's own threshold → compare_runs.csv, compare.csv, compare.md and the
operating-characteristic figure."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log, quiet, sweep_svm
from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import ConfigError
from pumpdiag_cli.experiments import comparison
from pumpdiag_cli.experiments.pipeline import single_model_set
from pumpdiag_cli.io import figurefiles, manifests, runfolder, tablefiles
from pumpdiag_cli.report import comparison_table, tables
from pumpdiag_cli.sweeps import backends
from pumpdiag_cli.sweeps import engine as chunks
from pumpdiag_cli.sweeps.plan_settings import CompareSettings

RESULT = "compare_runs.csv"


def compare_plan(config: Config, faults: Sequence[str], seeds: int) -> dict[str, Any]:
    """What identifies a comparison: the whole config and every setting that changes a number."""
    c = config.compare
    return {"kind": "compare", "config": config.model_dump(mode="json"),
            "settings": {"scenarios": list(faults), "seeds": int(seeds), "chunk_seeds": c.chunk_seeds,
                         "healthy_chunk_seeds": c.healthy_chunk_seeds, "healthy_steps": c.healthy_steps}}


def resumed_options(out: Path, config_path: Path | None, overrides: Sequence[str] | None, seeds: int | None,
                    faults: Sequence[str] | None) -> tuple[Config, int, list[str]]:
    """Settings of ``--resume`` from the folder's plan; a flag given must agree with it."""
    config, s = chunks.resume_plan(out, "compare", {
        "seeds": seeds, "scenarios": list(faults) if faults is not None else None}, config_path, overrides,
        CompareSettings, lambda c: list(c.faults))
    return config, int(s["seeds"]), list(s["scenarios"])


def compare_tasks(config: Config, faults: Sequence[str], seeds: int) -> list[chunks.Task]:
    """The healthy runs first (they take longest), then each fault's chunks."""
    c = config.compare
    return (chunks.seed_tasks([comparison.HEALTHY], seeds, c.healthy_chunk_seeds)
            + chunks.seed_tasks(faults, seeds, c.chunk_seeds))


def _interval(v: float, lo: float, hi: float, digits: int = 1, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "/"
    f = (lambda x: f"{100 * x:.{digits}f} %") if pct else (lambda x: _num(x, digits))
    return f"{f(v)} [{f(lo)}, {f(hi)}]"


def _num(x: float, digits: int = 1) -> str:
    if x is None or np.isnan(x):
        return "/"
    if not np.isfinite(x):
        return "∞"
    return f"{x:,.0f}" if abs(x) >= 100 else f"{x:.{digits}f}"


def _threshold(method: str, value: float) -> str:
    return f"{value:.0e}" if method == "chi2" else f"{value:g}"


def compare_md(summary: pd.DataFrame, config: Config, verdict: str) -> str:
    c = config.compare
    plan = comparison.comparison_plan(config)
    lines = [
        "# Methods compared at matched false alarms", "",
        f"{int(summary['seeds'].max())} seeds per fault; {int(summary['healthy_seeds'].max())} healthy runs of "
        f"{c.healthy_steps:,} steps. A false alarm is a healthy step on which the method alarms (the paper's "
        "false-alarm steps; the CUSUM restarts after each alarm); ARL₀ is the mean number of healthy steps between "
        "false alarms. Delays are steps from the "
        "fault's onset to the first alarm at or after it, over the seeds that detected within the run; \"missed\" "
        f"is the share of seeds with no alarm before the ramp's end ({config.schedule.ramp_steps} steps). Isolation: "
        f"the first step after detection with the true fault's probability above {config.diagnosis.threshold:g}; "
        f"the detectors (χ², CUSUM, GLR) do not isolate, so they take the isolation of the {plan.isolating_label}. "
        "Wrong isolations: the share of seeds whose first isolated fault was not the true one. Brackets: 90 % "
        "intervals of the estimate (means ± 1.645 SE, medians by order statistics, shares by Wilson, rates over "
        "seeds or exact Poisson below 30 events).", "",
        f"Calibration: the filters assume R = {max(config.filter.measurement_noise_relative):g} relative noise and "
        f"the data carry {np.max(config.noise.relative_sigma):g}, so the detectors use the whitened innovations × "
        f"{plan.scale:.3g} (σ_R/σ_data), whose NIS is then close to χ²₅; χ² thresholds are nominal per-step levels "
        f"of the χ²_{5 * c.chi2_window} quantile (window {c.chi2_window}); CUSUM drift {c.cusum_drift:g} on the "
        f"10 one-sided charts of the channels' normalised residuals; GLR over change ages "
        f"{', '.join(str(int(n)) for n in plan.lags)}. Whatever the nominal value, each point's ARL₀ is measured.",
        "", "## Which method wins", "", verdict, ""]
    for scenario, part in summary.groupby("scenario", sort=False):
        rows = []
        for r in part.itertuples():
            rows.append([r.method, _threshold(r.method, r.threshold), _interval(r.arl0, r.arl0_lo, r.arl0_hi),
                         _interval(r.false_alarms_per_1000, r.false_alarms_per_1000_lo, r.false_alarms_per_1000_hi, 3),
                         _interval(r.delay_mean, r.delay_mean_lo, r.delay_mean_hi),
                         _interval(r.delay_median, r.delay_median_lo, r.delay_median_hi, 0),
                         _interval(r.missed, r.missed_lo, r.missed_hi, 1, pct=True),
                         _interval(r.isolation_delay_mean, r.isolation_delay_mean_lo, r.isolation_delay_mean_hi),
                         _interval(r.wrong_isolations, r.wrong_isolations_lo, r.wrong_isolations_hi, 1, pct=True)])
        lines += [f"## {scenario}", "", tables.markdown_table(
            ["method", "threshold", "ARL₀ [90 %]", "false alarms / 1,000 steps", "mean delay", "median delay",
             "missed in ramp", "mean isolation delay", "wrong isolations"], rows), ""]
    return "\n".join(lines)


def oc_figure(summary: pd.DataFrame, targets: Sequence[float]):
    """Mean detection delay against ARL₀ (log axis), one curve per method, one panel per fault."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    faults = list(dict.fromkeys(summary["scenario"]))
    cols = min(2, len(faults))
    rows = -(-len(faults) // cols)
    from pumpdiag_cli.report.layout import grid_layout

    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 4 * rows), squeeze=False, sharex=True)
    methods = list(dict.fromkeys(summary["method"]))
    styles = {m: (f"C{i % 10}", "-" if i < 10 else "--") for i, m in enumerate(methods)}
    for ax, scenario in zip(axes.flat, faults):
        part = summary[(summary["scenario"] == scenario) & np.isfinite(summary["arl0"])]
        for method, curve in part.groupby("method", sort=False):
            curve = curve.sort_values("arl0")
            color, ls = styles[method]
            ax.plot(curve["arl0"], curve["delay_mean"], marker="o", ms=3, color=color, ls=ls, label=method)
        for t in targets:
            ax.axvline(t, color="0.6", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_title(scenario, fontsize=10)
        ax.set_xlabel("ARL₀ (mean healthy steps between false alarms)")
        ax.set_ylabel("mean detection delay (steps from onset)")
        ax.grid(alpha=0.3, which="both")
    for ax in list(axes.flat)[len(faults):]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    legend = fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 6), fontsize=7,
                        frameon=False)
    fig.suptitle("Operating characteristic: detection delay against false alarms", fontsize=11)
    grid_layout(fig, axes, legend=legend, legend_side="bottom")
    return fig


#: What a worker imports as it starts (while the parent trains the SVM).
WORKER_MODULES = ("numba", "pumpdiag_cli.comparison")


def run_compare(*, config: Config, out: Path, seeds: int, faults: Sequence[str], jobs: int = 1,
                backend: str = "joblib", scheduler: str | None = None, resume: bool = False,
                model: Path | None = None, keep_chunks: bool = False, log: Log = quiet,
                echo: Callable[[str], None] | None = None, manifest: bool = True) -> pd.DataFrame:
    """Every method over ``seeds`` seeds of each fault and of the healthy runs; writes
    compare_runs.csv (per method × threshold × seed), compare.csv (the summary),
    compare.md (with "Which method wins") and compare_oc.{png,pdf}. Returns the summary."""

    started = manifests.now()
    if comparison.HEALTHY in faults:
        raise ConfigError(f"compare: {comparison.HEALTHY!r} names the healthy runs, not a fault")
    plan = compare_plan(config, faults, seeds)
    ms = single_model_set(config)
    from pumpdiag_cli.experiments.pipeline import warm_up

    with backends.Backend(backend, jobs, scheduler, warm=(*WORKER_MODULES, (warm_up, (config,)))) as pool:   # a Dask scheduler is reached first
        if resume:
            chunks.resume_settings(out, {})
        svm = sweep_svm(config, ms, out, model, resume, log)   # checked (a --model file) before anything is written
        svm.save()
        tasks = compare_tasks(config, faults, seeds)
        n_methods = len(comparison.comparison_plan(config).methods)
        log(f"compare: {n_methods} methods × {len(faults)} fault(s) × {seeds} seeds, and {seeds} healthy runs of "
            f"{config.compare.healthy_steps:,} steps")
        path = chunks.run_chunked(comparison.compare_worker, tasks, out=out, plan=plan, backend=pool,
                                  shared=(config, svm.posterior), resume=resume, keep_chunks=keep_chunks,
                                  result=RESULT, log=log, label="compare")
    runs = pd.read_csv(path, dtype={"scenario": str, "method": str})
    summary = comparison_table.summarise(runs, config)
    tablefiles.write_csv(out / "compare.csv", summary)
    verdict = comparison_table.which_method_wins(summary, config)
    runfolder.write_text(out / "compare.md", compare_md(summary, config, verdict))
    figurefiles.draw_figures(out, [(lambda: oc_figure(summary, config.compare.arl0_targets), "compare_oc")],
                             children=1)
    if manifest:
        manifests.write_manifest(out, config, started, {"seeds": seeds, "scenarios": list(faults), "jobs": pool.jobs,
                                                 "backend": backend, "resumed": resume, "chunks": len(tasks),
                                                 "healthy_steps": config.compare.healthy_steps, "svm": svm.source})
    log(f"wrote {out / 'compare.csv'}")
    if echo is not None:   # the result to show: who wins, per fault × ARL₀
        for line in verdict.splitlines():
            if line.startswith(("Overall:", "- ARL₀")):
                echo(line.removeprefix("- ").replace("**", ""))
    return summary


def report_section(config: Config, out: Path, model: Path | None = None, log: Log = quiet) -> str:
    """REPORT.md's "Which method wins": a small comparison (``compare.report_seeds`` seeds,
    ``compare.report_healthy_steps`` healthy steps) in ``out/compare/``, and its verdict."""
    c = config.compare
    small = config.model_copy(update={"compare": c.model_copy(update={"healthy_steps": c.report_healthy_steps})})
    folder = out / "compare"
    summary = run_compare(config=small, out=folder, seeds=c.report_seeds, faults=list(config.scenarios.single),
                          model=model, log=log, manifest=False)
    return (comparison_table.which_method_wins(summary, small)
            + f"\n\nA small run ({c.report_seeds} seeds, {c.report_healthy_steps:,} healthy steps per seed) to keep "
            "`reproduce` quick; `pumpdiag compare --seeds 1000` gives the full figures (README, \"Comparing methods\"). "
            "Tables: [compare/compare.md](compare/compare.md).\n\n"
            "![Operating characteristic](compare/compare_oc.png)")
