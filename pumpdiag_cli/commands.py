"""What each command does, as plain functions with keyword-only options: the shell between
the CLI's argument parsing and the pure core. Files go through :mod:`pumpdiag_cli.io`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import io, plots, tables
from .config import Config
from .errors import InputError
from .experiment import (Diagnosis, ModelSet, diagnose, methods, model_sets_needed,
                         single_model_set, train_svm)
from .ingest import Run
from .simulate import Scenario, scenario_by_name, simulate

Log = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


def _ramp_spans(scenario: Scenario) -> list[tuple[int, int]]:
    return [(k0, k0 + scenario.ramp_steps) for k0 in scenario.onsets]


def _start(folder: Path, config: Config) -> str:
    """The start time; nothing is written until the inputs have been checked."""
    return io.now()


# ---------------------------------------------------------------- simulate

def run_simulate(*, config: Config, out: Path, faults: Sequence[str], seeds: int, log: Log = _quiet) -> Path:
    """Simulate ``seeds`` noisy runs of each scenario; write measurements.csv and a plot."""
    started = _start(out, config)
    frames = []
    for name in faults:
        scenario = scenario_by_name(config, name)
        y = simulate(config, scenario, range(seeds))
        frames.append(tables.measurements_frame(scenario, range(seeds), y))
        fig = plots.measurement_figure(np.arange(scenario.steps), y[0], f"Measurements, scenario {name}, seed 0",
                                       _ramp_spans(scenario))
        io.save_figure(fig, out, f"measurements_{name}")
        plots.close(fig)
    path = io.write_csv(out / "measurements.csv", pd.concat(frames, ignore_index=True))
    io.write_manifest(out, config, started, {"scenarios": list(faults), "seeds": list(range(seeds))})
    log(f"wrote {path}")
    return path


# ---------------------------------------------------------------- train-svm

def svm_report(config: Config, evaluations: dict[str, Any], sets: dict[str, ModelSet]) -> str:
    lines = ["# SVM posterior models", "",
             f"RBF SVC (C = {config.svm.C:g}, γ = {config.svm.gamma}) with per-class Platt sigmoids "
             f"(Eq. 11) fitted on {config.svm.calibration_folds} held-out folds, on residuals of each set's "
             f"normal model: {config.svm.train_steps_per_state} steady steps per state after "
             f"{config.svm.settle_steps} settling steps. Evaluated on an independent noise stream.", ""]
    for key, ev in evaluations.items():
        states = sets[key].states
        lines += [f"## Model set {key}: {', '.join(states)}", "",
                  f"Held-out accuracy {ev.accuracy:.4f}, Brier score {ev.brier:.4f} "
                  "(mean over samples of Σᵢ (pᵢ − 1[i = true])²).", "",
                  "Confusion matrix (rows: true state, columns: predicted):", ""]
        rows = [[s, *(str(v) for v in ev.confusion[i])] for i, s in enumerate(states)]
        lines.append(tables.markdown_table(["true \\ predicted", *states], rows))
    return "\n".join(lines)


def train_models(config: Config, log: Log = _quiet) -> tuple[dict[str, Any], dict[str, ModelSet], dict[str, Any]]:
    models, sets, evaluations = {}, {}, {}
    for model_set in model_sets_needed(config):
        log(f"training the SVM of model set {model_set.key} ({', '.join(model_set.states)})")
        model, ev = train_svm(config, model_set)
        models[model_set.key], sets[model_set.key], evaluations[model_set.key] = model, model_set, ev
    return models, sets, evaluations


def write_models(out: Path, config: Config, models: dict[str, Any], sets: dict[str, ModelSet],
                 evaluations: dict[str, Any] | None = None) -> Path:
    """svm.skops (every set's SVM together) and, with evaluations, svm_report.md."""
    path = io.save_models(out / "svm.skops", config, models, {k: list(s.states) for k, s in sets.items()})
    if evaluations is not None:
        io.write_text(out / "svm_report.md", svm_report(config, evaluations, sets))
    return path


def run_train_svm(*, config: Config, out: Path, log: Log = _quiet) -> Path:
    """Train every SVM the configured scenarios need; write svm.skops and svm_report.md."""
    started = _start(out, config)
    models, sets, evaluations = train_models(config, log)
    path = write_models(out, config, models, sets, evaluations)
    io.write_manifest(out, config, started, {
        "model_sets": {k: list(s.states) for k, s in sets.items()},
        "holdout_accuracy": {k: ev.accuracy for k, ev in evaluations.items()},
    })
    log(f"wrote {path}")
    return path


def load_models(path: Path, config: Config) -> dict[str, Any]:
    """{model-set key: fitted SVM} from a model file."""
    return {k: v["model"] for k, v in io.load_models(path, config).items()}


def load_or_train(config: Config, model: Path | None, out: Path, log: Log) -> dict[str, Any]:
    """Models from ``--model``, or freshly trained and saved beside the results."""
    if model is not None:
        return load_models(model, config)
    models, sets, evaluations = train_models(config, log)
    write_models(out, config, models, sets, evaluations)
    return models


# ---------------------------------------------------------------- diagnose

def table3(config: Config, summary: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    """Table 3 as CSV rows and Markdown, ours beside the paper's."""
    from .paper import TABLE3

    summary = summary.copy()
    summary["method_label"] = [tables.method_label(m, a) for m, a in zip(summary["method"], summary["alpha_p"])]
    paper = [TABLE3.get((s, 1.0 if m == "MM" else a)) if m != "SVM" else None
             for s, m, a in zip(summary["scenario"], summary["method"], summary["alpha_p"])]
    summary["paper_eps_d"] = [p[0] if p else np.nan for p in paper]
    summary["paper_eps_i"] = [(p[1] if p[1] is not None else np.nan) if p else np.nan for p in paper]
    rows = []
    for _, r in summary.iterrows():
        rows.append([r["scenario"], r["method_label"],
                     tables.fmt_interval(r["eps_d_median"], r["eps_d_lo"], r["eps_d_hi"], r["eps_d_never"], r["seeds"]),
                     tables.fmt_interval(r["eps_i_median"], r["eps_i_lo"], r["eps_i_hi"], r["eps_i_never"], r["seeds"]),
                     f"{r['false_alarm_steps_mean']:.2f}", f"{r['wrong_isolation_steps_mean']:.1f}",
                     "—" if r["method"] == "SVM" else tables.fmt(r["paper_eps_d"]),
                     "—" if r["method"] == "SVM" else tables.fmt(r["paper_eps_i"])])
    md = tables.markdown_table(
        ["fault", "method", "ε_d median [90 %]", "ε_i median [90 %]", "false-alarm steps",
         "wrong-isolation steps", "paper ε_d", "paper ε_i"], rows)
    md = (f"Medians over {int(summary['seeds'].max())} seeds with the central 90 % interval; "
          "\"/\" = never reached; \"(k/n never)\" counts seeds that never detected/isolated. "
          "False-alarm steps: mean steps before onset with p_S0 < threshold; wrong-isolation steps: "
          "mean steps after onset with another fault above it.\n\n" + md)
    cols = ["scenario", "method", "alpha_p", "method_label", "seeds",
            "eps_d_median", "eps_d_lo", "eps_d_hi", "eps_d_never",
            "eps_i_median", "eps_i_lo", "eps_i_hi", "eps_i_never",
            "false_alarm_steps_mean", "wrong_isolation_steps_mean", "paper_eps_d", "paper_eps_i"]
    return summary[cols], md


FIGURE_TITLES = {"figure5": "Figure 5", "figure_unknown": "Unknown fault", "figure_run": "Measured run"}


def _figure5(config: Config, scenario: Scenario, diagnosis: Diagnosis, seed: int, index: int, out: Path,
             kind: str = "figure5") -> None:
    """Figure 5's panels (MM, SVM, each SVM-MM) for run ``index`` of ``diagnosis``."""
    panels = [("MM", diagnosis.p_mm[index]), ("SVM", diagnosis.p_svm[index])]
    panels += [(f"SVM-MM (α_p = {a:g})", diagnosis.p_fused[index, i]) for i, a in enumerate(diagnosis.alphas)]
    fig = plots.probability_figure(panels, diagnosis.states, config.diagnosis.threshold,
                                   f"{FIGURE_TITLES[kind]} ({scenario.name}): probabilities of each state, seed {seed}",
                                   _ramp_spans(scenario) if scenario.faults != ("S0",) else [])
    stem = f"{kind}_{scenario.name}" + (f"_{seed}" if kind == "figure_run" else "")
    io.save_figure(fig, out, io.safe_child(out, stem).name)
    plots.close(fig)


def diagnose_scenarios(config: Config, models: dict[str, Any], names: Sequence[str], seeds: int,
                       out: Path, log: Log, kind: str = "figure5", diagnoses: list | None = None,
                       ) -> tuple[list[pd.DataFrame], list[pd.DataFrame], dict[str, int]]:
    """Simulate and diagnose each single-fault (or unknown-fault) scenario; ``diagnoses``,
    if given, collects (scenario, Diagnosis) pairs for further use."""
    model_set = single_model_set(config)
    probs, mets, counts = [], [], {"jitter": 0, "missing_steps": 0}
    for name in names:
        scenario = scenario_by_name(config, name)
        y = simulate(config, scenario, range(seeds))
        log(f"diagnosing {name}: {seeds} seeds × {scenario.steps} steps")
        d = diagnose(config, y, model_set, models[model_set.key], config.diagnosis.alpha_p)
        probs.append(tables.probabilities_frame(name, range(seeds), d, config.diagnosis.threshold))
        mets.append(tables.metrics_frame(scenario, range(seeds), d, config.diagnosis.threshold))
        counts["jitter"] += d.jitter
        _figure5(config, scenario, d, 0, 0, out, kind)
        if diagnoses is not None:
            diagnoses.append((scenario, d))
    return probs, mets, counts


#: At most this many probability figures for a measurement file (one per run).
MAX_RUN_FIGURES = 20


def _truth(config: Config, run: Run) -> Scenario:
    """What a run's ``true_state`` and ``ramp`` columns say happened (onset, fault, T)."""
    steps = len(run.y)
    abnormal = np.flatnonzero(run.true_state != "S0") if run.true_state is not None else []
    if len(abnormal) == 0:   # no truth, or normal throughout: nothing to measure from
        return Scenario(run.scenario, ("S0",), np.zeros((steps, 4)), np.zeros(steps), np.full(steps, "S0"), (steps,), 1)
    onset = int(abnormal[0])
    ramp_steps = config.schedule.ramp_steps
    if run.ramp is not None and (run.ramp >= 1).any():
        ramp_steps = max(int(np.argmax(run.ramp >= 1)) - onset + 1, 1)
    ramp = run.ramp if run.ramp is not None else np.zeros(steps)
    return Scenario(run.scenario, (str(run.true_state[onset]),), np.zeros((steps, 4)), ramp, run.true_state,
                    (onset,), ramp_steps)


def diagnose_runs(config: Config, models: dict[str, Any], runs: Sequence[Run], out: Path, log: Log,
                  ) -> tuple[list[pd.DataFrame], list[pd.DataFrame], dict[str, int]]:
    """Diagnose measured runs, runs of equal length as one batch; metrics where the file
    gives the true state."""
    model_set = single_model_set(config)
    probs, mets, counts = [], [], {"jitter": 0, "missing_steps": 0}
    by_length: dict[int, list[int]] = {}
    for i, run in enumerate(runs):
        by_length.setdefault(len(run.y), []).append(i)
    figures = 0
    for length, members in by_length.items():
        log(f"diagnosing {len(members)} run(s) of {length} steps")
        d = diagnose(config, np.stack([runs[i].y for i in members]), model_set, models[model_set.key],
                     config.diagnosis.alpha_p)
        counts["jitter"] += d.jitter
        counts["missing_steps"] += d.missing_steps
        for row, i in enumerate(members):
            run = runs[i]
            one = d._replace(p_mm=d.p_mm[row:row + 1], p_svm=d.p_svm[row:row + 1], p_fused=d.p_fused[row:row + 1])
            frame = tables.probabilities_frame(run.scenario, [run.seed], one, config.diagnosis.threshold)
            frame.insert(3, "missing", np.tile(np.isnan(run.y).any(axis=1), len(methods(one))))
            probs.append(frame)
            scenario = _truth(config, run)
            if scenario.faults != ("S0",):
                mets.append(tables.metrics_frame(scenario, [run.seed], one, config.diagnosis.threshold))
            if figures < MAX_RUN_FIGURES:
                _figure5(config, scenario, one, run.seed, 0, out, "figure_run")
                figures += 1
    if len(runs) > MAX_RUN_FIGURES:
        log(f"plotted the first {MAX_RUN_FIGURES} of {len(runs)} runs")
    return probs, mets, counts


def write_diagnosis(config: Config, out: Path, probs: list[pd.DataFrame], mets: list[pd.DataFrame]) -> pd.DataFrame | None:
    io.write_csv(out / "probabilities.csv", pd.concat(probs, ignore_index=True))
    if not mets:
        return None
    metrics = pd.concat(mets, ignore_index=True)
    io.write_csv(out / "metrics.csv", metrics.drop(columns=["unknown_steps"]))
    summary = tables.summary_frame(metrics)
    t3, md = table3(config, summary)
    io.write_csv(out / "table3.csv", t3)
    io.write_text(out / "table3.md", "# Table 3: single-fault diagnosis\n\n" + md)
    return t3


def run_diagnose(*, config: Config, out: Path, model: Path | None, measurements: Path | None,
                 units: dict[str, str] | None = None, scenario: str = "single", log: Log = _quiet) -> Path:
    """MM, SVM and SVM-MM on measurements from a file, or on fresh simulations of the
    configured scenarios: ``single`` (Table 3), ``two-fault`` (Table 4), ``unknown`` or ``all``."""
    started = _start(out, config)
    runs = None
    if measurements is not None:   # check every input before anything is written
        runs = io.read_measurements(measurements, {**config.input_units, **(units or {})})
    models = load_or_train(config, model, out, log)
    seeds = config.monte_carlo.seeds
    extra: dict[str, Any] = {"seeds": list(range(seeds)), "cholesky_jitter": 0, "missing_steps": 0}
    if runs is not None:
        probs, mets, counts = diagnose_runs(config, models, runs, out, log)
        write_diagnosis(config, out, probs, mets)
        extra.update(seeds=sorted({f"{r.scenario}/{r.seed}" for r in runs}), measurements=str(measurements),
                     cholesky_jitter=counts["jitter"], missing_steps=counts["missing_steps"])
    else:
        if scenario in ("single", "all"):
            probs, mets, counts = diagnose_scenarios(config, models, config.scenarios.single, seeds, out, log)
            write_diagnosis(config, out, probs, mets)
            extra["cholesky_jitter"] += counts["jitter"]
        if scenario in ("two-fault", "all"):
            diagnose_pairs(config, models, seeds, out, log)
        if scenario in ("unknown", "all"):
            diagnose_unknown(config, models, seeds, out, log)
    io.write_manifest(out, config, started, extra)
    log(f"wrote results to {out}")
    return out


# ---------------------------------------------------------------- reproduce

def fault_signatures(config: Config) -> dict[str, np.ndarray]:
    """Relative change of each measured channel at each catalogued fault's full size."""
    from .faults import combined_theta
    from .pump import measure, nominal_measurement, operating_state

    y0 = nominal_measurement(config.pump)
    x0 = operating_state(config.pump)
    return {f: measure(x0, combined_theta(config, (f,)), config.pump) / y0 - 1.0 for f in config.faults}


def _reading_single(config: Config, t3: pd.DataFrame, claims) -> str:
    """The honest reading of Table 3, written from the numbers."""
    from .paper import TABLE3
    from .units import CHANNELS

    failed = [c for c in claims if not c[2]]
    mm = t3[t3["method"] == "MM"].set_index("scenario")
    lo, hi = mm["eps_d_median"].min(), mm["eps_d_median"].max()
    lines = []
    if not failed:
        lines.append(f"Every single-fault claim the paper makes holds here over the seeds' medians: the plain MM "
                     f"detects well into the ramp (median ε_d {lo:.2f}–{hi:.2f}; the paper's single runs 0.43–0.79), "
                     "SVM-MM detects earlier, no later at the smaller α_p, and SVM-MM(0.98) isolates no later than "
                     "the MM.")
    else:
        lines.append("These claims do **not** hold in this run: " + "; ".join(f"{f}: {c}" for f, c, _ in failed) + ".")
    signatures = fault_signatures(config)
    late = [s for s in mm.index if not math.isnan(mm.loc[s, "eps_i_median"]) and mm.loc[s, "eps_i_median"] > 1.0]
    for fault in late:
        sig = signatures[fault]
        cos = {g: float(sig @ v / (np.linalg.norm(sig) * np.linalg.norm(v))) for g, v in signatures.items() if g != fault}
        twin = max(cos, key=cos.get)
        moved = lambda v: ", ".join(f"{CHANNELS[c]} {100 * v[c]:+.1f} %" for c in range(len(v)) if abs(v[c]) > 1e-9)  # noqa: E731
        ratio = np.linalg.norm(signatures[twin]) / np.linalg.norm(sig)
        lines.append(
            f"The MM isolates {fault} only after its ramp has ended (median ε_i {mm.loc[fault, 'eps_i_median']:.2f}). "
            f"This is the geometry, not the filter: at full size {fault} moves the measurements by ({moved(sig)}) "
            f"and {twin} by ({moved(signatures[twin])}), almost the same direction (cosine {cos[twin]:.4f}), so "
            f"{fault}'s ramp passes through {twin}'s signature at about {100 * ratio:.0f} % of its course and the "
            f"bank holds {twin} there (the wrong-isolation column) — the kind of confusion the paper reports "
            "between S4 and S3.")
    wrong = t3[(t3["method"] == "MM") & (t3["wrong_isolation_steps_mean"] > 1)]
    if len(wrong):
        fused = t3[t3["method"] == "SVM-MM"]
        shorter = [r.scenario for r in wrong.itertuples()
                   if (fused[fused["scenario"] == r.scenario]["wrong_isolation_steps_mean"] < r.wrong_isolation_steps_mean).all()]
        lines.append("Wrong isolations by the MM (mean steps after onset with another fault above the threshold): "
                     + ", ".join(f"{r.scenario} {r.wrong_isolation_steps_mean:.0f}" for r in wrong.itertuples())
                     + (f"; SVM-MM at every α_p shortens them for {', '.join(shorter)}." if shorter else "."))
    fa = t3[t3["method"] == "SVM-MM"]
    if len(fa):
        lines.append("The price of the SVM's help is false alarms before onset: up to "
                     f"{fa['false_alarm_steps_mean'].max():.1f} steps on average for SVM-MM against "
                     f"{t3[t3['method'] == 'MM']['false_alarm_steps_mean'].max():.1f} for the MM; the paper's "
                     "\"more fluctuation near the threshold at 0.95\" shows up as these.")
    d = config.diagnosis
    cap = 1.0 - (1 + len(config.faults) - 1) * d.floor
    a = min(d.alpha_p)
    need = (d.threshold - a * cap) / (1.0 - a) if a < 1 else float("nan")
    earlier = [f for f in mm.index if (f, 1.0) in TABLE3 and mm.loc[f, "eps_d_median"] < TABLE3[f, 1.0][0]]
    ours = t3[(t3["method"] == "SVM-MM") & (abs(t3["alpha_p"] - a) < 1e-12)]["eps_d_median"]
    lines.append(
        "Our numbers are medians over noise seeds, the paper's single runs on a geometry and tuning it does not "
        "print, so the comparison is of shape, not digits. Our MM detects earlier than the paper's for "
        f"{', '.join(earlier) if earlier else 'no fault'}. Our SVM-MM({a:g}) detects at median ε_d "
        f"{ours.min():.2f}–{ours.max():.2f}, not at the paper's ≈ 0.01: with the floor the MM's S0 probability is at "
        f"most {cap:.2f}, so the fused one falls below {d.threshold:g} only once the SVM's S0 probability drops under "
        f"{need:.2f}, and our SVM stays confident of the normal state early in the ramp.")
    return "\n\n".join(lines)


def run_reproduce(*, config: Config, out: Path, log: Log = _quiet) -> Path:
    """Train, diagnose the paper's scenarios, sweep α_p and write REPORT.md: Table 3 and
    Figure 5, Table 4 and Figures 7–8, the unknown-fault result and the α_p trade-off."""
    from .report import build_report, claims_table, single_fault_claims

    started = _start(out, config)
    models, sets, evaluations = train_models(config, log)
    model_path = write_models(out, config, models, sets, evaluations)
    seeds = config.monte_carlo.seeds
    probs, mets, counts = diagnose_scenarios(config, models, config.scenarios.single, seeds, out, log)
    t3 = write_diagnosis(config, out, probs, mets)
    claims = single_fault_claims(t3, config.scenarios.single, config.diagnosis.alpha_p)
    t3_md = (out / "table3.md").read_text(encoding="utf-8").split("\n", 2)[2]
    figures5 = "\n".join(f"![Figure 5, {s}](figure5_{s}.png)" for s in config.scenarios.single)
    sections = [
        ("Table 3: single faults, ours beside the paper's", t3_md),
        ("The paper's single-fault claims, checked", claims_table(claims)),
        ("Reading of Table 3", _reading_single(config, t3, claims)),
        ("Figure 5: probabilities over steps (seed 0; PDFs beside the PNGs)", figures5),
    ]
    if config.scenarios.pairs:
        t4, t4_md = diagnose_pairs(config, models, seeds, out, log)
        figures = "\n".join(f"![Figure {7 + i}, {a}+{b}](figure{7 + i}_{a}+{b}.png)"
                            for i, (a, b) in enumerate(config.scenarios.pairs))
        sections += [("Table 4: two faults in sequence, ours beside the paper's", t4_md),
                     ("Reading of Table 4", _reading_pairs(t4)),
                     ("Figures 7–8: two faults, model-set switch marked (seed 0)", figures)]
    if config.scenarios.unknown:
        unknown, unknown_md = diagnose_unknown(config, models, seeds, out, log)
        figures = "\n".join(f"![Unknown fault {n}](figure_unknown_{n}.png)" for n in config.scenarios.unknown)
        sections += [("Faults outside the catalogue", unknown_md + "\n" + _reading_unknown(config, unknown) + "\n\n" + figures)]
    summary = run_sweep(config=config, out=out, alphas=parse_alphas(None, config), seeds=config.sweep.seeds,
                        faults=config.scenarios.single, model=model_path, log=log, manifest=False)
    sections += [("α_p sweep", _reading_sweep(summary, config.sweep.seeds)
                  + "\n\n![ε against α_p](sweep_eps.png)\n![trade-off](sweep_tradeoff.png)\n\n"
                  + "Full table: [sweep_summary.md](sweep_summary.md).")]
    sections.append(("SVM", f"Held-out accuracy {evaluations['S0'].accuracy:.3f}, Brier {evaluations['S0'].brier:.3f} "
                     "for the single-fault set; all sets in [svm_report.md](svm_report.md)."))
    io.write_text(out / "REPORT.md", build_report(config, sections))
    io.write_manifest(out, config, started, {"seeds": list(range(seeds)), "sweep_seeds": config.sweep.seeds,
                                             "cholesky_jitter": counts["jitter"]})
    log(f"wrote {out / 'REPORT.md'}")
    return out


def _reading_pairs(t4: pd.DataFrame) -> str:
    lines = []
    for (scenario, fault), part in t4.groupby(["scenario", "fault"], sort=False):
        mm = part[part["method"] == "MM"].iloc[0]
        for r in part[part["method"] == "SVM-MM"].itertuples():
            faster_d = r.eps_d_median <= mm.eps_d_median
            faster_i = r.eps_i_median <= mm.eps_i_median
            lines.append(f"{scenario}, {fault}: SVM-MM({r.alpha_p:g}) detects {'no later' if faster_d else '**later**'} "
                         f"({r.eps_d_median:.3f} vs {mm.eps_d_median:.3f}) and isolates "
                         f"{'no later' if faster_i else '**later**'} ({r.eps_i_median:.3f} vs {mm.eps_i_median:.3f}) "
                         f"than the MM; {r.seeds - r.eps_i_never} of {r.seeds} seeds isolate it.")
    return ("The paper's Table 4 claim is that SVM-MM diagnoses both faults faster than the MM once the model set "
            "is updated. Here:\n\n- " + "\n- ".join(lines))


def _reading_unknown(config: Config, unknown: pd.DataFrame) -> str:
    after = config.schedule.ramp_steps + config.schedule.fault_steps
    parts = []
    for scenario, part in unknown.groupby("scenario", sort=False):
        mm = part[part["method"] == "MM"].iloc[0]
        best = part.loc[part["unknown_steps_mean"].idxmax()]
        parts.append(
            f"{scenario}: the MM reports \"unknown\" on {mm.unknown_steps_mean:.0f} of {after} steps after onset and "
            f"holds a wrong catalogued fault on {mm.wrong_isolation_steps_mean:.0f}; the most \"unknown\" method is "
            f"{tables.method_label(best.method, best.alpha_p)} ({best.unknown_steps_mean:.0f} steps).")
    floor = config.diagnosis.floor
    m = 1 + len(config.faults)
    cap = 1 - (m - 1) * floor
    no_floor = unknown[unknown["method"] == "MM, no floor"]
    with_floor = unknown[unknown["method"] == "MM"]
    compare = ""
    if len(no_floor) and len(with_floor):
        compare = (f" Without the floor the MM reports \"unknown\" on {no_floor['unknown_steps_mean'].mean():.0f} "
                   f"steps on average (against {with_floor['unknown_steps_mean'].mean():.0f} with it): once a model "
                   "wins, the others' probabilities fall to numbers so small that they cannot recover, so the winner is "
                   "held whatever comes next.")
    return ("The paper's conclusion claims that when no model fits, no probability passes the threshold and the "
            "method reports an unknown state. " + " ".join(parts) + f" With {m} states the floor ({floor:g}) caps "
            f"the winner at {cap:.2f}, above the {config.diagnosis.threshold:g} threshold, so the floor alone never "
            "forces \"unknown\"; what it does is keep every model alive so the probabilities can move."
            + compare + " \"Unknown\" therefore shows only while two or more models explain the data about "
            "equally well. Eq. 5 compares models only with each other, so a change that one wrong model explains "
            "best is reported as that fault, however badly it fits: the claim holds for changes that fall between "
            "catalogued faults, not for changes that resemble one of them.")


def _reading_sweep(summary: pd.DataFrame, seeds: int) -> str:
    lines = [f"{seeds} seeds per fault, α_p from {summary['alpha_p'].min():g} to {summary['alpha_p'].max():g}."]
    knees = []
    for scenario, part in summary.groupby("scenario", sort=False):
        part = part.sort_values("alpha_p")
        mm, lo = part.iloc[-1], part.iloc[0]
        lines.append(f"- {scenario}: median ε_d {mm.eps_d_median:.3f} at α_p = {mm.alpha_p:g} (MM) → "
                     f"{lo.eps_d_median:.3f} at {lo.alpha_p:g}; false-alarm steps {mm.false_alarm_steps_mean:.2f} → "
                     f"{lo.false_alarm_steps_mean:.2f}; median ε_i {mm.eps_i_median:.3f} → {lo.eps_i_median:.3f}.")
        best = part["eps_d_median"].min()
        knee = part[part["eps_d_median"] <= best + 0.01]["alpha_p"].max()
        knees.append((scenario, knee, knee <= part["alpha_p"].min() + 1e-12))
    lines.append("")
    text = ("The largest α_p whose median ε_d is within 0.01 of the best over the grid: "
            + ", ".join(f"{s} {k:g}" for s, k, _ in knees) + ". ")
    plateau = [s for s, _, at_end in knees if not at_end]
    still = [s for s, _, at_end in knees if at_end]
    if plateau:
        text += (f"Below it, for {', '.join(plateau)}, detection no longer speeds up while the false alarms before "
                 "onset keep growing as α_p falls")
        text += f"; {', '.join(still)} still gains down to the grid's end." if still else "."
    else:
        text += "Every fault still gains down to the grid's end."
    lines.append(text)
    return "\n".join(lines)


# ---------------------------------------------------------------- sweep-alpha

def parse_alphas(text: str | None, config: Config) -> list[float]:
    """``start:stop:step`` (inclusive) or a comma list; default: the config's sweep grid."""
    from .config import alpha_grid

    if text is None:
        s = config.sweep
        return alpha_grid(s.start, s.stop, s.step)
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if step <= 0 or stop < start:
                raise ValueError
            values = alpha_grid(start, stop, step)
        else:
            values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--alphas {text!r}: expected start:stop:step (like 0.90:1.00:0.005) or a list like 0.95,0.98,1") from None
    bad = [v for v in values if not (0.0 <= v <= 1.0)]
    if not values or bad:
        raise InputError(f"--alphas {text!r}: every α_p must lie in [0, 1]" + (f" (got {bad[0]:g})" if bad else ""))
    return sorted(set(values))


def _chunks(names: Sequence[str], seeds: int, chunk: int) -> list[tuple[str, list[int]]]:
    return [(name, list(range(start, min(start + chunk, seeds)))) for name in names for start in range(0, seeds, chunk)]


def _chunk_path(folder: Path, name: str, seeds: list[int]) -> Path:
    return io.safe_child(folder, f"{name}-{seeds[0]:07d}-{seeds[-1]:07d}.csv")


def _execute(tasks: list, config: Config, model: Any, alphas: list[float], jobs: int, backend: str,
             scheduler: str | None):
    """Yield (task index, DataFrame) as chunks finish, on joblib or a Dask cluster."""
    from .experiment import sweep_chunk

    if backend == "dask":
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise InputError("--backend dask needs the 'distributed' package: pip install 'pumpdiag[dask]'") from None
        try:
            client = Client(scheduler, timeout="10s") if scheduler else Client(processes=False, n_workers=jobs)
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc.__class__.__name__})") from None
        try:
            model_f = client.scatter(model, broadcast=True)
            futures = {client.submit(sweep_chunk, config, model_f, name, seeds, alphas, pure=False): i
                       for i, (name, seeds) in enumerate(tasks)}
            for future in as_completed(futures):
                yield futures[future], future.result()
        finally:
            client.close()
        return
    if jobs == 1:
        for i, (name, seeds) in enumerate(tasks):
            yield i, sweep_chunk(config, model, name, seeds, alphas)
        return
    from joblib import Parallel, delayed

    parallel = Parallel(n_jobs=jobs, return_as="generator_unordered")
    calls = (delayed(_indexed)(i, config, model, name, seeds, alphas) for i, (name, seeds) in enumerate(tasks))
    yield from parallel(calls)


def _indexed(i, config, model, name, seeds, alphas):
    from .experiment import sweep_chunk

    return i, sweep_chunk(config, model, name, seeds, alphas)


class _Progress:
    """A rich progress bar on a terminal; silent otherwise."""

    def __init__(self, total: int, description: str):
        import sys

        self.bar = None
        if sys.stderr.isatty():
            from rich.progress import Progress

            self.bar = Progress(transient=False)
            self.bar.start()
            self.task = self.bar.add_task(description, total=total)

    def advance(self, n: int = 1) -> None:
        if self.bar is not None:
            self.bar.advance(self.task, n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def sweep_plan(config: Config, names: Sequence[str], seeds: int, alphas: Sequence[float], chunk: int) -> dict:
    import hashlib
    import json

    cfg = json.dumps(config.model_dump(mode="json"), sort_keys=True)
    return {"config_sha256": hashlib.sha256(cfg.encode()).hexdigest(), "scenarios": list(names), "seeds": seeds,
            "alphas": list(alphas), "chunk_seeds": chunk}


def sweep_summary_md(summary: pd.DataFrame) -> str:
    rows = []
    for r in summary.itertuples():
        rows.append([r.scenario, f"{r.alpha_p:g}",
                     tables.fmt_interval(r.eps_d_median, r.eps_d_lo, r.eps_d_hi, 0, r.seeds),
                     f"{r.eps_d_never / r.seeds:.0%}",
                     tables.fmt_interval(r.eps_i_median, r.eps_i_lo, r.eps_i_hi, 0, r.seeds),
                     f"{r.eps_i_never / r.seeds:.0%}",
                     f"{r.false_alarm_steps_mean:.2f}", f"{r.wrong_isolation_steps_mean:.1f}"])
    return tables.markdown_table(["fault", "α_p", "ε_d median [90 %]", "never detected", "ε_i median [90 %]",
                                  "never isolated", "false-alarm steps", "wrong-isolation steps"], rows)


def run_sweep(*, config: Config, out: Path, alphas: Sequence[float], seeds: int, faults: Sequence[str],
              jobs: int = 1, backend: str = "joblib", scheduler: str | None = None, resume: bool = False,
              model: Path | None = None, log: Log = _quiet, manifest: bool = True) -> pd.DataFrame:
    """ε_d, ε_i, false alarms and wrong isolations for every fault × α_p × seed.

    Seeds run in chunks (``sweep.chunk_seeds``); each finished chunk is written atomically
    under ``chunks/``, so ``resume`` picks up a killed sweep where it stopped, and the final
    ``sweep.csv`` is the chunks joined in a fixed order — the same bytes at any worker
    count, on either backend, interrupted or not.
    """
    import json

    started = io.now()
    chunk_dir = out / "chunks"
    plan = sweep_plan(config, faults, seeds, alphas, config.sweep.chunk_seeds)
    plan_path = out / "sweep_plan.json"
    model_path = out / "svm.skops"
    ms = single_model_set(config)
    models = None
    if model is not None or (resume and model_path.exists()):   # checked before anything is written
        models = load_models(model or model_path, config)
    if resume:
        if not plan_path.exists():
            raise InputError(f"--resume: {out} holds no sweep to resume (no sweep_plan.json)")
        if json.loads(plan_path.read_text()) != plan:
            raise InputError(f"--resume: the sweep in {out} was started with other settings (config, faults, seeds or α_p)")
    else:
        if chunk_dir.exists():
            for old in chunk_dir.glob("*.csv"):
                old.unlink()
        io.write_text(plan_path, json.dumps(plan, indent=2) + "\n")
    if models is None:
        log("training the SVM")
        fitted, evaluation = train_svm(config, ms)
        models = {ms.key: fitted}
        write_models(out, config, models, {ms.key: ms}, {ms.key: evaluation})
    svm_model = models[ms.key]

    tasks = _chunks(faults, seeds, config.sweep.chunk_seeds)
    todo = [i for i, (name, s) in enumerate(tasks) if not (resume and _chunk_path(chunk_dir, name, s).exists())]
    log(f"sweep: {len(faults)} fault(s) × {seeds} seeds × {len(alphas)} α_p values in {len(tasks)} chunks"
        + (f" ({len(tasks) - len(todo)} already done)" if len(todo) < len(tasks) else ""))
    chunk_dir.mkdir(parents=True, exist_ok=True)
    progress = _Progress(len(todo), "sweep-alpha")
    try:
        for j, frame in _execute([tasks[i] for i in todo], config, svm_model, list(alphas), jobs, backend, scheduler):
            name, s = tasks[todo[j]]
            io.write_csv(_chunk_path(chunk_dir, name, s), frame)
            progress.advance()
    finally:
        progress.close()

    parts = [_chunk_path(chunk_dir, name, s).read_text(encoding="utf-8") for name, s in tasks]
    header = parts[0].split("\n", 1)[0]
    body = "".join(p.split("\n", 1)[1] for p in parts)
    with io.atomic_path(out / "sweep.csv") as tmp:
        tmp.write_text(header + "\n" + body, encoding="utf-8")
    sweep = pd.read_csv(out / "sweep.csv")
    sweep = sweep.sort_values(["scenario", "alpha_p", "seed"], kind="stable")
    summary = tables.summary_frame(sweep, keys=("scenario", "alpha_p"))
    order = {n: i for i, n in enumerate(faults)}
    summary = summary.sort_values(["scenario", "alpha_p"], key=lambda c: c.map(order) if c.name == "scenario" else c)
    io.write_csv(out / "sweep_summary.csv", summary)
    io.write_text(out / "sweep_summary.md", "# α_p sweep\n\n" + f"{seeds} seeds per fault; medians with the central 90 % "
                  "interval over the seeds that reached it; α_p = 1 is the plain MM.\n\n" + sweep_summary_md(summary))
    for fig, stem in ((plots.sweep_figure(summary), "sweep_eps"), (plots.tradeoff_figure(summary), "sweep_tradeoff")):
        io.save_figure(fig, out, stem)
        plots.close(fig)
    if manifest:
        io.write_manifest(out, config, started, {"seeds": seeds, "alphas": list(alphas), "scenarios": list(faults),
                                                 "jobs": jobs, "backend": backend, "resumed": resume,
                                                 "chunks": len(tasks), "chunks_run": len(todo)})
    log(f"wrote {out / 'sweep.csv'}")
    return summary


# ---------------------------------------------------------------- two faults, unknown faults

def diagnose_pairs(config: Config, models: dict[str, Any], seeds: int, out: Path, log: Log) -> tuple[pd.DataFrame, str]:
    """Two faults in sequence with the model-set update: Table 4 and Figures 7–8."""
    from .experiment import diagnose_two_faults
    from .metrics import two_fault_metrics
    from .paper import TABLE4
    from .simulate import two_faults

    probs, mets = [], []
    for i, (first, second) in enumerate(config.scenarios.pairs):
        scenario = two_faults(config, first, second)
        missing = [key for key in ("S0", first) if key not in models]
        if missing:
            raise InputError(f"the model file has no SVM for model set(s) {', '.join(missing)}; "
                             "run train-svm with this config (it trains one per first fault)")
        log(f"diagnosing {scenario.name}: {seeds} seeds × {scenario.steps} steps, model set switched at isolation")
        y = simulate(config, scenario, range(seeds))
        d = diagnose_two_faults(config, y, first, models, config.diagnosis.alpha_p)
        m = two_fault_metrics(d.p, d.states, first, second, d.switch, scenario.onsets, scenario.ramp_steps,
                              config.diagnosis.threshold)
        probs.append(tables.two_fault_probabilities_frame(scenario.name, range(seeds), d, config.diagnosis.threshold))
        mets.append(tables.two_fault_metrics_frame(scenario.name, range(seeds), d, m))
        panels = [(tables.method_label(meth, a) + f", switch after step {d.switch[0, mi]}", d.p[0, mi])
                  for mi, (meth, a) in enumerate(d.labels)]
        fig = plots.probability_figure(panels, d.states, config.diagnosis.threshold,
                                       f"Figure {7 + i} ({scenario.name}): two faults in sequence, seed 0",
                                       _ramp_spans(scenario), switches=[int(s) if s >= 0 else None for s in d.switch[0]])
        io.save_figure(fig, out, f"figure{7 + i}_{scenario.name}")
        plots.close(fig)
    io.write_csv(out / "probabilities_two_fault.csv", pd.concat(probs, ignore_index=True))
    metrics = pd.concat(mets, ignore_index=True)
    io.write_csv(out / "metrics_two_fault.csv", metrics)
    t4 = tables.table4_frame(metrics)
    t4["paper_eps_d"] = [TABLE4.get((s, f, a), (np.nan, np.nan))[0] for s, f, a in zip(t4["scenario"], t4["fault"], t4["alpha_p"])]
    t4["paper_eps_i"] = [TABLE4.get((s, f, a), (np.nan, np.nan))[1] for s, f, a in zip(t4["scenario"], t4["fault"], t4["alpha_p"])]
    io.write_csv(out / "table4.csv", t4)
    rows = [[r.scenario, f"{r.fault} ({'first' if r.order == 1 else 'second'})", tables.method_label(r.method, r.alpha_p),
             tables.fmt_interval(r.eps_d_median, r.eps_d_lo, r.eps_d_hi, r.eps_d_never, r.seeds),
             tables.fmt_interval(r.eps_i_median, r.eps_i_lo, r.eps_i_hi, r.eps_i_never, r.seeds),
             f"{r.false_alarm_steps_mean:.2f}", f"{r.wrong_isolation_steps_mean:.1f}",
             *(("—", "—") if (r.scenario, r.fault, r.alpha_p) not in TABLE4 else
               (tables.fmt(r.paper_eps_d), tables.fmt(r.paper_eps_i)))] for r in t4.itertuples()]
    md = (f"Medians over {seeds} seeds with the central 90 % interval. The first fault's ε count from step "
          f"{config.schedule.normal_steps}, the second's from the second onset (step "
          f"{config.schedule.normal_steps + config.schedule.ramp_steps + config.schedule.fault_steps}); the model set "
          "switches to {F, F+j} at each method's own isolation of the first fault. False alarms of the second fault: "
          "steps between the switch and the second onset with p_F < threshold.\n\n"
          + tables.markdown_table(["pair", "fault", "method", "ε_d median [90 %]", "ε_i median [90 %]",
                                   "false-alarm steps", "wrong-isolation steps", "paper ε_d", "paper ε_i"], rows))
    io.write_text(out / "table4.md", "# Table 4: two faults in sequence\n\n" + md)
    return t4, md


def diagnose_unknown(config: Config, models: dict[str, Any], seeds: int, out: Path, log: Log) -> tuple[pd.DataFrame, str]:
    """Faults outside the catalogue: how long each method says "unknown", how long it holds a
    wrong catalogued fault."""
    if not config.scenarios.unknown:
        return pd.DataFrame(), "No unknown-fault scenario is configured (scenarios.unknown)."
    from .probability import mm_recursion

    runs: list = []
    _, mets, _ = diagnose_scenarios(config, models, list(config.scenarios.unknown), seeds, out, log,
                                    kind="figure_unknown", diagnoses=runs)
    for scenario, d in runs:
        # The floor's role: the same filters' likelihoods through the plain MM without it.
        p_no_floor = mm_recursion(d.loglik, 0.0).p_fused[:, 0]
        plain = d._replace(alphas=np.zeros(0), p_mm=p_no_floor, p_fused=d.p_fused[:, :0])
        frame = tables.metrics_frame(scenario, range(seeds), plain, config.diagnosis.threshold)
        mets.append(frame[frame["method"] == "MM"].assign(method="MM, no floor"))
    metrics = pd.concat(mets, ignore_index=True)
    io.write_csv(out / "metrics_unknown.csv", metrics.drop(columns=["eps_i"]))
    after = config.schedule.ramp_steps + config.schedule.fault_steps
    rows, summary = [], []
    for (scenario, method, alpha), part in metrics.groupby(["scenario", "method", "alpha_p"], sort=False):
        change = config.scenarios.unknown[scenario].model_dump()
        desc = ", ".join(f"{k} = {v:+g}" for k, v in change.items() if v)
        rec = {"scenario": scenario, "change": desc, "method": method, "alpha_p": alpha, "seeds": len(part),
               "eps_d_median": float(np.nanmedian(part["eps_d"])) if part["eps_d"].notna().any() else np.nan,
               "unknown_steps_mean": float(part["unknown_steps"].mean()),
               "wrong_isolation_steps_mean": float(part["wrong_isolation_steps"].mean()),
               "steps_after_onset": after}
        summary.append(rec)
        rows.append([scenario, desc, tables.method_label(method, alpha), tables.fmt(rec["eps_d_median"]),
                     f"{rec['unknown_steps_mean']:.1f} / {after}", f"{rec['wrong_isolation_steps_mean']:.1f} / {after}"])
    frame = pd.DataFrame(summary)
    io.write_csv(out / "unknown.csv", frame)
    md = (f"Means over {seeds} seeds of the {after} steps after onset. \"Unknown\": no state above the threshold "
          "(Eq. 13); \"wrong fault\": a catalogued fault held above it.\n\n"
          + tables.markdown_table(["scenario", "change", "method", "ε_d median", "unknown steps", "wrong-fault steps"], rows))
    io.write_text(out / "unknown.md", "# Faults outside the catalogue\n\n" + md)
    return frame, md
