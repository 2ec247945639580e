"""`pumpdiag diagnose`: MM, SVM and SVM-MM on a measurement file or on simulations of the
configured single-fault scenarios (Table 3, Figure 5); two-fault and unknown-fault scenarios
are in their own modules, and a batch of runs' per-run tables (verdicts, probabilities,
residuals, summary.json) in :mod:`pumpdiag_cli.commands.run_tables`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log, load_or_train, quiet, start
from pumpdiag_cli.commands.file_figures import figure_mode, file_figures
from pumpdiag_cli.commands.run_tables import (
    CHUNK_ROWS,
    Batch,
    Verdicts,
    batch_fit,
    blocked_verdicts,
    fit_warning,
    probability_frames,
    residual_frames,
    sensor_notes,
    summary_json,
    verdict_lines,
    verdict_method,
)
from pumpdiag_cli.commands.scenarios import diagnose_scenarios
from pumpdiag_cli.commands.severity import run_severity
from pumpdiag_cli.commands.severity_files import file_severity, start_filters
from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis import verdict
from pumpdiag_cli.diagnosis.probability import assess
from pumpdiag_cli.experiments.methods import configured, needs_innovations, with_methods
from pumpdiag_cli.experiments.pipeline import Diagnosis, diagnose, single_model_set
from pumpdiag_cli.experiments.simulate import Scenario, simulate
from pumpdiag_cli.filters.timestep import relative_dt
from pumpdiag_cli.io import figurefiles, manifests, measurementfiles, runfolder, tablefiles
from pumpdiag_cli.io.ingest import Run
from pumpdiag_cli.report import tables


def table3(config: Config, summary: pd.DataFrame, paper: bool = True, unit: str = "seeds",
           unfit: tuple[int, int] = (0, 0)) -> tuple[pd.DataFrame, str]:
    """Table 3 as CSV rows and Markdown, ours beside the paper's (``paper``; not for a
    measurement file, whose pump is not the paper's). ``unit`` names what the medians are
    over. ``unfit`` (runs on which the model does not fit, runs) and an ``eps_d_unscored``
    count per row (a file's runs) say where ε_d was not scored and why."""
    from pumpdiag_cli.report.paper import TABLE3

    summary = summary.copy()
    summary["method_label"] = [tables.method_label(m, a) for m, a in zip(summary["method"], summary["alpha_p"])]
    marks = TABLE3 if paper else {}
    looked_up = [marks.get((s, 1.0 if m == "MM" else a)) if m in ("MM", "SVM-MM") else None
                 for s, m, a in zip(summary["scenario"], summary["method"], summary["alpha_p"])]
    summary["paper_eps_d"] = [p[0] if p else np.nan for p in looked_up]
    summary["paper_eps_i"] = [(p[1] if p[1] is not None else np.nan) if p else np.nan for p in looked_up]
    unscored = summary["eps_d_unscored"] if "eps_d_unscored" in summary else pd.Series(0, index=summary.index)
    rows = []
    for (_, r), u in zip(summary.iterrows(), unscored):
        eps_d = tables.fmt_interval(r["eps_d_median"], r["eps_d_lo"], r["eps_d_hi"], r["eps_d_never"] - u, r["seeds"])
        if u:
            eps_d += f" ({u}/{r['seeds']} not scored)"
        row = [r["scenario"], r["method_label"], eps_d,
               tables.fmt_interval(r["eps_i_median"], r["eps_i_lo"], r["eps_i_hi"], r["eps_i_never"], r["seeds"]),
               f"{r['false_alarm_steps_mean']:.2f}", f"{r['wrong_isolation_steps_mean']:.1f}"]
        if paper:
            row += ["—" if r["method"] not in ("MM", "SVM-MM") else tables.fmt(r["paper_eps_d"]),
                    "—" if r["method"] not in ("MM", "SVM-MM") else tables.fmt(r["paper_eps_i"])]
        rows.append(row)
    header = ["fault", "method", "ε_d median [90 %]", "ε_i median [90 %]", "false-alarm steps",
              "wrong-isolation steps"] + (["paper ε_d", "paper ε_i"] if paper else [])
    md = tables.markdown_table(header, rows)
    n = int(summary["seeds"].max())
    over = f"Medians over {n} seeds" if unit == "seeds" else f"Medians over up to {n} {unit} of each fault"
    md = (f"{over} with the central 90 % interval; "
          f"\"/\" = never reached; \"(k/n never)\" counts {unit} that never detected/isolated. "
          "False-alarm steps: mean steps before onset with p_S0 < threshold; wrong-isolation steps: "
          "mean steps after onset with another fault above it.\n\n" + md)
    if unfit[0]:
        md = (f"**The model does not fit this pump** on {unfit[0]} of {unfit[1]} {unit} (`model_fit.ok` false in "
              "summary.json): "
              "there an alarm already on before onset counts as a false alarm, never as a detection (ε_d = 0), "
              f"so those {unit}' ε_d are \"not scored\"; the other numbers are measured against a model of another "
              "pump. Calibrate on a healthy recording (`pumpdiag calibrate`) and diagnose again.\n\n" + md)
    cols = ["scenario", "method", "alpha_p", "method_label", "seeds",
            "eps_d_median", "eps_d_lo", "eps_d_hi", "eps_d_never",
            "eps_i_median", "eps_i_lo", "eps_i_hi", "eps_i_never",
            "false_alarm_steps_mean", "wrong_isolation_steps_mean"]
    cols += ["paper_eps_d", "paper_eps_i"] if paper else [c for c in ("eps_d_unscored",) if c in summary]
    return summary[cols], md


def _truth(config: Config, run: Run) -> Scenario:
    """What a run's ``true_state`` and ``ramp`` columns say happened (onset, fault, T)."""
    steps = len(run.y)
    abnormal = np.flatnonzero(run.true_state != "S0") if run.true_state is not None else []
    if len(abnormal) == 0:   # no truth, or normal throughout: nothing to measure from
        return Scenario(run.scenario, ("S0",), np.zeros((steps, 4)), np.zeros(steps), np.full(steps, "S0"), (steps,), 1)
    onset = int(abnormal[0])
    ramp_steps = run.ramp_steps or config.schedule.ramp_steps   # T as ingest inferred it from ramp
    ramp = run.ramp if run.ramp is not None else np.zeros(steps)
    return Scenario(run.scenario, (str(run.true_state[onset]),), np.zeros((steps, 4)), ramp, run.true_state,
                    (onset,), ramp_steps)


def run_ids(runs: Sequence[Run]) -> list[str]:
    """Each run's id: ``Run.run`` where ingest gives one, else the file's run or scenario
    (with ``-<seed>`` when the file has seeds)."""
    if all(getattr(r, "run", None) for r in runs):
        return [str(r.run) for r in runs]
    seeded = any(str(r.seed) != "0" for r in runs)
    return [f"{r.scenario}_{r.seed}" if seeded else r.scenario for r in runs]


def _run_time(run: Run) -> np.ndarray | None:
    t = getattr(run, "time", None)
    return None if t is None else np.asarray(t, dtype=float)


def _iso_labels(run: Run) -> np.ndarray | None:
    """The run's times as the file wrote them, if they are ISO-8601 text (not numbers)."""
    labels = getattr(run, "time_labels", None)
    if labels is None or len(labels) == 0 or not isinstance(labels[0], str):
        return None
    try:
        float(labels[0])
    except ValueError:
        return np.asarray(labels, dtype=object)
    return None


def time_unit(runs: Sequence[Run]) -> str | None:
    """The unit of the runs' time axis: "s" for ISO-8601 times, "" for the file's own numbers
    (whatever unit it counts in), None without a time column."""
    if not runs or any(_run_time(r) is None for r in runs):
        return None
    return "s" if all(_iso_labels(r) is not None for r in runs) else ""


def diagnose_runs(config: Config, models: dict[str, Any], runs: Sequence[Run], log: Log,
                  innovations: bool = False) -> list[Batch]:
    """Diagnose measured runs, runs of equal length as one batch; truth where the file
    gives the true state."""
    model_set = single_model_set(config)
    ids = np.array(run_ids(runs), dtype=object)
    by_length: dict[int, list[int]] = {}
    for i, run in enumerate(runs):
        by_length.setdefault(len(run.y), []).append(i)
    batches = []
    for length, members in by_length.items():
        log(f"diagnosing {len(members)} run(s) of {length} steps")
        y = np.stack([runs[i].y for i in members])
        times = [_run_time(runs[i]) for i in members]
        time = np.stack(times) if all(t is not None for t in times) else None
        dt = None if time is None else relative_dt(time)[0]   # the bank's Δt: Q per nominal step
        d = diagnose(config, y, model_set, models[model_set.key], config.diagnosis.alpha_p,
                     innovations=innovations or needs_innovations(config), dt=dt)
        d = with_methods(config, d)   # the methods of diagnosis.methods (--method) beside MM, SVM, SVM-MM
        truths = [_truth(config, runs[i]) for i in members]
        onset = np.array([t.onsets[0] for t in truths])
        faults = np.array(["" if t.faults == ("S0",) else t.faults[0] for t in truths], dtype=object)
        labels = [_iso_labels(runs[i]) for i in members]
        batches.append(Batch(
            ids={"run": ids[members]}, run=ids[members], d=d,
            time=time,
            missing=np.stack([np.isnan(runs[i].y).any(axis=1) for i in members]),
            absent=np.stack([np.isnan(runs[i].y) for i in members]),
            fault=faults,
            true_index=np.array([(d.states.index(f) if f in d.states else -1) if f else -2 for f in faults]),
            onset=onset, ramp_steps=np.array([t.ramp_steps for t in truths]),
            time_labels=np.stack(labels) if all(lab is not None for lab in labels) else None,
            fit=batch_fit(config, y, d, onset, dt=dt), sensor=tuple(runs[i].sensor for i in members)))
    return batches


def scenario_batch(config: Config, scenario: Scenario, d: Diagnosis, seeds: int, y: np.ndarray | None = None) -> Batch:
    """A simulated scenario's seeds as a :class:`Batch` (ids: scenario, seed); with the
    measurements ``y`` (seeds, steps, 5) the model-fit check of each seed too."""
    fault = scenario.faults[0]
    n = len(d.p_mm)
    onset = np.full(n, scenario.onsets[0])
    fit = None if y is None else batch_fit(config, y, d, onset)
    return Batch(ids={"scenario": np.full(n, scenario.name, dtype=object), "seed": np.arange(seeds)},
                 run=np.array([f"{scenario.name}_{s}" for s in range(seeds)], dtype=object), d=d, time=None,
                 missing=None, absent=None, fault=np.full(n, fault, dtype=object),
                 true_index=np.full(n, d.states.index(fault) if fault in d.states else -1),
                 onset=onset, ramp_steps=np.full(n, scenario.ramp_steps), fit=fit)


def write_tables(config: Config, out: Path, mets: list[pd.DataFrame], unit: str = "seeds") -> pd.DataFrame | None:
    """metrics.csv and Table 3 from per-run metrics (``scenario`` = the fault). ``unit``
    "runs" is a measurement file's: Table 3 speaks of runs, has no paper columns, and says
    on how many runs the model does not fit (``model_fit_ok``) and whose ε_d is not scored
    (``eps_d_unscored``)."""
    mets = [m for m in mets if len(m)]
    if not mets:
        return None
    metrics = pd.concat(mets, ignore_index=True)
    tablefiles.write_csv(out / "metrics.csv", metrics.drop(columns=["unknown_steps"]))
    keys = ["scenario", "method", "alpha_p"] if "scenario" in metrics else ["fault", "method", "alpha_p"]
    summary = tables.summary_frame(metrics, keys)
    unfit = (0, 0)
    if "eps_d_unscored" in metrics:
        counts = metrics.groupby(keys, sort=False)["eps_d_unscored"].sum().reset_index()
        summary = summary.merge(counts, on=keys, how="left", sort=False)
        per_run = metrics.drop_duplicates(["run"] if "run" in metrics else ["scenario", "seed"])
        unfit = (int((~per_run["model_fit_ok"].astype(bool)).sum()), len(per_run))
    if "fault" in keys:
        summary = summary.rename(columns={"fault": "scenario"})
    t3, md = table3(config, summary, paper=unit == "seeds", unit=unit, unfit=unfit)
    if unit != "seeds":
        t3 = t3.rename(columns={"scenario": "fault", "seeds": unit})
    tablefiles.write_csv(out / "table3.csv", t3)
    runfolder.write_text(out / "table3.md", "# Table 3: single-fault diagnosis\n\n" + md)
    return t3


def write_diagnosis(config: Config, out: Path, probs: list[pd.DataFrame], mets: list[pd.DataFrame]) -> pd.DataFrame | None:
    tablefiles.write_csv(out / "probabilities.csv", pd.concat(probs, ignore_index=True))
    return write_tables(config, out, mets)


def write_verdicts(config: Config, out: Path, batches: Sequence[Batch], *, fmt: str = "csv",
                   probabilities: str = "all", residuals: bool = False, figures: bool | str = True,
                   time_unit: str | None = None, log: Log = quiet, echo: Log = quiet,
                   results: Sequence[Verdicts] | None = None, source: str = "this file",
                   summary: bool = True) -> list[Verdicts]:
    """summary.json, alarms.csv, probabilities and residuals (streamed to their files; the
    :class:`Verdicts` returned hold neither); one stdout line per run through ``echo``, and
    through ``log`` one warning block if the model does not fit some runs of ``source``.
    ``results``: the batches' :func:`blocked_verdicts`, if already worked out. ``summary``
    false leaves summary.json and the lines to :func:`write_summary` (after the severity
    outputs, whose held fault's severity and RUL they carry)."""
    results = list(results) if results is not None else [blocked_verdicts(config, b) for b in batches]
    table = pd.concat([r.summary for r in results], ignore_index=True)
    warning = fit_warning(table, source)
    if warning:
        log(warning)
    if summary:
        write_summary(config, out, results, batches, time_unit, None, echo, lines=False)
    tablefiles.write_csv(out / "alarms.csv", pd.concat([r.alarms for r in results], ignore_index=True))
    if probabilities != "none":   # streamed, CHUNK_ROWS at a time
        tablefiles.write_table_chunks(out, "probabilities", (f for b in batches for f in
                                                     probability_frames(config, b, probabilities, CHUNK_ROWS)), fmt)
    if residuals:
        tablefiles.write_table_chunks(out, "residuals", (f for b in batches for f in residual_frames(b, CHUNK_ROWS)), fmt)
    if summary:
        for line in verdict_lines(config, table, time_unit, sensor_notes(batches)):
            echo(line)
    return results


def write_summary(config: Config, out: Path, results: Sequence[Verdicts], batches: Sequence[Batch],
                  time_unit: str | None, severity: Any = None, echo: Log = quiet, lines: bool = True) -> None:
    """summary.json and (``lines``) one stdout line per run through ``echo``, each verdict
    with the severity and RUL of its held fault when the severity outputs ran (``severity``:
    what :func:`run_severity` or :func:`file_severity` returned), and the runs' sensor notes."""
    from pumpdiag_cli.report.held_severity import with_severity

    if not results:
        return
    summary = pd.concat([r.summary for r in results], ignore_index=True)
    summary = with_severity(config, summary, None if severity is None else (severity.held or {}))
    sensor = sensor_notes(batches)
    runfolder.write_text(out / "summary.json", summary_json(config, summary, time_unit, sensor))
    if lines:
        for line in verdict_lines(config, summary, time_unit, sensor):
            echo(line)


#: What a file's figures import (the figure server imports them while the numbers are made).
FIGURE_MODULES = ("pumpdiag_cli.report.run_plots", "pumpdiag_cli.commands.severity_figures")


def run_diagnose(*, config: Config, out: Path, model: Path | None, measurements: Path | None,
                 units: dict[str, str] | None = None, scenario: str = "single", log: Log = quiet,
                 echo: Log = quiet, fmt: str = "csv", probabilities: str = "all", residuals: bool = False,
                 figures: bool | str = True, methods: Sequence[str] | None = None) -> Path:
    """MM, SVM and SVM-MM (or the ``methods`` of ``compare``: ``--method``) on measurements from a file,
    or on fresh simulations of the
    configured scenarios: ``single`` (Table 3), ``two-fault`` (Table 4), ``unknown`` or ``all``.

    ``figures`` (:data:`file_figures.FIGURE_CHOICES`; True the default, False none): for a
    file, none, the overview, it and the first and worst runs' figures, or every run's; for
    simulations, none or the scenarios' figures (whatever the choice). A file's figures are
    forked before the severity filters' thread starts, so they are drawn beside the numbers.

    Per run: summary.json, alarms.csv and a verdict line through ``echo``; ``fmt`` (csv or
    parquet) for the large tables, ``probabilities`` all, decisions (the steps where a state
    changes) or none, ``residuals`` the normal filter's residuals and every log-likelihood."""
    from pumpdiag_cli.errors import InputError

    if fmt not in ("csv", "parquet"):
        raise InputError(f"--format {fmt!r}: choose csv or parquet")
    if probabilities not in ("all", "decisions", "none"):
        raise InputError(f"--probabilities {probabilities!r}: choose all, decisions or none")
    mode = figure_mode(figures)
    figures = mode != "none"
    if figures and measurements is not None:   # their processes, importing matplotlib while the numbers are made
        figurefiles.serve(1 if mode == "overview" else 2, FIGURE_MODULES)
    config = configured(config, methods)
    started = start(out, config)
    runs = None
    if measurements is not None:   # check every input before anything is written
        runs = measurementfiles.read_measurements(measurements, {**config.input_units, **(units or {})}, config=config, warn=log)
    models = load_or_train(config, model, out, log)
    seeds = config.monte_carlo.seeds
    extra: dict[str, Any] = {"seeds": list(range(seeds)), "cholesky_jitter": 0, "missing_steps": 0}
    diagnoses: list = []   # (scenario, Diagnosis) of the simulated single faults, for the severity
    diagnosed: list = []   # (run ids, Diagnosis) of a file's batches, for the severity
    filters = None         # their severity filters, started early
    verdict_results: list = []   # summary.json's verdicts (and their batches), written after the severity
    verdict_batches: list = []
    unit = None
    options = {"fmt": fmt, "probabilities": probabilities, "residuals": residuals, "figures": figures,
               "log": log, "echo": echo}
    if runs is not None:
        batches = diagnose_runs(config, models, runs, log, innovations=residuals)
        diagnosed = [(b.run, b.d) for b in batches]
        unit = time_unit(runs)
        results = [blocked_verdicts(config, b) for b in batches]
        # the figures' processes fork before the filters' thread exists (a fork copies one thread)
        ids = run_ids(runs)
        chosen = set(file_figures(config, batches, [r.summary for r in results], dict(zip(ids, (r.y for r in runs))),
                                  out, log, unit, mode, name=Path(measurements).name))
        figure_runs = [r.run for r, i in zip(runs, ids) if i in chosen]   # their severity figures too
        filters = start_filters(config, models, runs, diagnosed)   # in the background, beside the writing
        try:
            results = verdict_results = write_verdicts(config, out, batches, time_unit=unit, results=results,
                                                       source=measurements.name, summary=False, **options)
            verdict_batches = batches
            write_tables(config, out, [r.metrics for r in results], unit="runs")
        except BaseException:   # a failed write (or Ctrl-C): the filters' thread stops too
            if filters is not None:
                filters.close()
            raise
        extra.pop("seeds")
        extra.update(runs=[str(r) for b in batches for r in b.run], measurements=str(measurements),
                     cholesky_jitter=sum(b.d.jitter for b in batches),
                     missing_steps=sum(b.d.missing_steps for b in batches))
    else:
        if scenario in ("single", "all"):
            _, mets, counts = diagnose_scenarios(config, models, config.scenarios.single, seeds, out, log,
                                                 diagnoses=diagnoses, figures=figures, probabilities=False)
            batches = []
            for sc, d in diagnoses:
                y = simulate(config, sc, range(seeds))   # the same keyed noise: for the model-fit check
                if residuals or needs_innovations(config):   # the bank again, keeping the innovations
                    d = diagnose(config, y, single_model_set(config), models["S0"], config.diagnosis.alpha_p,
                                 innovations=True)
                batches.append(scenario_batch(config, sc, with_methods(config, d), seeds, y))
            verdict_results = write_verdicts(config, out, batches, source="the simulated runs", summary=False,
                                             **options)
            verdict_batches = batches
            write_tables(config, out, mets)
            extra["cholesky_jitter"] += counts["jitter"]
        if scenario in ("two-fault", "all"):
            from pumpdiag_cli.commands.two_fault import diagnose_pairs

            diagnose_pairs(config, models, seeds, out, log, figures=figures)
        if scenario in ("unknown", "all"):
            from pumpdiag_cli.commands.unknown import diagnose_unknown

            diagnose_unknown(config, models, seeds, out, log, figures=figures)
    if runs is not None:
        sev = file_severity(config, models, out, log, runs=runs, figures=figures, fmt=fmt, diagnosed=diagnosed,
                            filters=filters, figure_runs=figure_runs)
    else:
        sev = run_severity(config, models, out, log, scenario=scenario, diagnoses=diagnoses, figures=figures, fmt=fmt)
    write_summary(config, out, verdict_results, verdict_batches, unit, sev, echo)
    manifests.write_manifest(out, config, started, extra)
    log(f"wrote results to {out}")
    return out


#: Alarm settings the report compares with the paper when the config leaves the logic off:
#: (confirm k, window n, clear m).
DEMO_ALARMS = ((2, 2, 2), (3, 3, 3), (3, 5, 5))


def alarm_comparison(config: Config, batches: Sequence[Batch],
                     settings: Sequence[tuple[int, int, int]]) -> pd.DataFrame:
    """Per method × alarm setting (the paper first), over every run of ``batches``: false
    alarms before onset (alarms raised, and steps), flicker (held-state changes after the
    true fault's isolation), median ε_d and ε_i and the runs never isolated."""
    threshold = config.diagnosis.threshold
    rows = []
    for b in batches:
        labels, p = tables.method_axis(b.d)
        assessed = assess(p, threshold)
        for k, n, m in [(1, 1, 1), *settings]:
            held = verdict.held_states(assessed, k, n, m)
            t = verdict.truth_metrics(p, None if (k, n, m) == (1, 1, 1) else held, b.true_index, b.onset,
                                      b.ramp_steps, threshold)
            eps = verdict.episodes(held, p)
            early = np.zeros(held.shape[:2], dtype=int).reshape(-1)
            np.add.at(early, eps.row, eps.start < np.repeat(b.onset, len(labels))[eps.row])
            for j, (method, alpha) in enumerate(labels):
                rows.append(pd.DataFrame({"setting": "off (paper)" if (k, n, m) == (1, 1, 1) else
                                          f"{k} of {n}, clear {m}", "method": tables.method_label(method, alpha),
                                          "false_alarms": early.reshape(held.shape[:2])[:, j],
                                          "false_alarm_steps": t["false_alarm_steps"][:, j],
                                          "flicker": t["flicker"][:, j], "eps_d": t["eps_d"][:, j],
                                          "eps_i": t["eps_i"][:, j]}))
    frame = pd.concat(rows, ignore_index=True)
    out = []
    for (setting, method), part in frame.groupby(["setting", "method"], sort=False):
        out.append({"setting": setting, "method": method, "runs": len(part),
                    "false_alarms_mean": part["false_alarms"].mean(),
                    "false_alarm_steps_mean": part["false_alarm_steps"].mean(),
                    "flicker_mean": part["flicker"].mean(), "flicker_max": part["flicker"].max(),
                    "eps_d_median": part["eps_d"].median(), "eps_i_median": part["eps_i"].median(),
                    "eps_i_never": int(part["eps_i"].isna().sum())})
    result = pd.DataFrame(out)
    order = {lab: i for i, lab in enumerate(result["method"].unique())}
    return result.sort_values(["method", "setting"], key=lambda c: c.map(order) if c.name == "method" else
                              c.map({s: i for i, s in enumerate(result["setting"].unique())}), kind="stable")


def alarm_section(config: Config, models: dict[str, Any], log: Log = quiet,
                  diagnoses: Sequence[tuple[Scenario, Diagnosis]] | None = None) -> tuple[str, str]:
    """The report's section on the alarm logic: false alarms, flicker and delay without it (the
    paper) and with it, over the seeds of every single-fault scenario (the runs of Table 3,
    given as ``diagnoses`` or diagnosed afresh). Returns (title, Markdown)."""
    alarm = config.diagnosis.alarm
    settings = [(alarm.confirm_steps, alarm.window, alarm.clear_steps)] if alarm.enabled else list(DEMO_ALARMS)
    collected = list(diagnoses or [])
    if not collected:
        diagnose_scenarios(config, models, config.scenarios.single, config.monte_carlo.seeds, Path("."), log,
                           diagnoses=collected, figures=False, probabilities=False)
    batches = [scenario_batch(config, sc, d, config.monte_carlo.seeds) for sc, d in collected]
    t = alarm_comparison(config, batches, settings)
    T = config.schedule.ramp_steps
    rows = [[r.method, r.setting, f"{r.false_alarms_mean:.2f}", f"{r.false_alarm_steps_mean:.2f}",
             f"{r.flicker_mean:.2f} (max {r.flicker_max:.0f})", tables.fmt(r.eps_d_median), tables.fmt(r.eps_i_median),
             f"{r.eps_i_never}/{r.runs}"] for r in t.itertuples()]
    faults = ", ".join(config.scenarios.single)
    text = (f"Beyond the paper, `diagnosis.alarm` reports a state only once it is confirmed: a new fault or "
            "\"unknown\" is held after k of the last n steps assessed it, and an alarm clears only after m "
            f"normal steps in a row (k = n = m = 1 is the paper, the default). Over {t['runs'].iloc[0]} runs "
            f"({config.monte_carlo.seeds} seeds of each of {faults}; the runs of Table 3): false alarms = alarms "
            "raised before onset, false-alarm steps as in Table 3, flicker = changes of the reported state after "
            "the true fault was first isolated. ε are measured on the reported state with the same metric code; "
            f"one step of delay is {1 / T:.3f} in ε (T = {T}).\n\n")
    text += tables.markdown_table(["method", "alarm logic", "false alarms", "false-alarm steps",
                                   "flicker after isolation", "median ε_d", "median ε_i", "never isolated"], rows)
    method = tables.method_label(*verdict_method(config))
    part = t[t["method"] == method]
    if len(part) > 1:
        off, on = part.iloc[0], part.iloc[-1]
        text += (f"\nFor {method} (the method of the verdict line), {on.setting} takes the false alarms from "
                 f"{off.false_alarms_mean:.2f} to {on.false_alarms_mean:.2f} per run and the flicker after isolation "
                 f"from {off.flicker_mean:.2f} to {on.flicker_mean:.2f} changes, at the price of "
                 f"{(on.eps_d_median - off.eps_d_median) * T:+.0f} steps of median detection delay and "
                 f"{(on.eps_i_median - off.eps_i_median) * T:+.0f} of isolation delay.\n")
    return "Alarm logic beyond the paper: confirmation and hysteresis", text
