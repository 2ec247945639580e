"""`pumpdiag sweep`: Monte Carlo over seeds for every value of any config key(s) × fault ×
method, uncalibrated and (with ``--calibrate``) calibrated on a healthy run of each plant."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log, quiet
from pumpdiag_cli.commands.sweep_params import (  # noqa: F401
    Param,
    check_keys,
    grid,
    method_alphas,
    parse_param,
    point_count,
)
from pumpdiag_cli.config import Config, dump_config, validate
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io import figurefiles, manifests, modelfiles, runfolder, tablefiles
from pumpdiag_cli.report import tables
from pumpdiag_cli.sweeps import backends
from pumpdiag_cli.sweeps import engine as chunks
from pumpdiag_cli.sweeps.plan_settings import GeneralSweepSettings

#: Variants of a sweep point: the config as given, calibrated on a healthy run of its plant,
#: and matched (the filters told the plant's true pump and noise: the best calibration can do).
VARIANTS = ("uncalibrated", "calibrated", "matched")
METHOD_COLUMNS = ("value", "variant", "scenario", "method", "alpha_p", "seed", "eps_d", "eps_i",
                  "false_alarm_steps", "wrong_isolation_steps")


def _yaml(value: Any) -> str:
    import json

    return json.dumps(value)


def matched_config(config: Config) -> Config:
    """The filters told the truth: ``pump`` = the plant's pump at its operating point, the
    SVM's noise = the plant's, R = ``calibration.noise_inflation`` × the plant's noise."""
    from pumpdiag_cli.experiments.calibration import svm_window

    sigma = np.asarray(config.plant_sigma, dtype=float) * np.ones(5)
    data = config.model_dump(mode="json")
    plant = data["plant"]
    plant["pump"] = config.plant_pump.model_dump(mode="json")
    plant["relative_sigma"] = [float(s) for s in sigma]
    data["pump"] = config.plant_pump.model_dump(mode="json")
    data["noise"]["relative_sigma"] = [float(s) for s in sigma]
    data["filter"]["measurement_noise_relative"] = [float(config.calibration.noise_inflation * s) for s in sigma]
    data["svm"]["residual_window"] = svm_window(sigma, config.calibration.svm_sigma)
    return validate(data, "the matched config")


def calibrated_on_plant(config: Config) -> Config:
    """Calibrate ``config`` on ``calibration.healthy_steps`` healthy steps of its own plant
    (noise stream ``calibration``, seed index 0: the same for every sweep point)."""
    from pumpdiag_cli.experiments.calibration import calibrate
    from pumpdiag_cli.experiments.simulate import healthy, simulate

    y = simulate(config, healthy(config.calibration.healthy_steps, "calibration"), [0])[0]
    return calibrate(config, y, "the healthy simulated run", keep_plant=True).config


#: What a worker imports as it starts (while the parent trains the SVMs).
WORKER_MODULES = ("numba", "pandas", "pumpdiag_cli.experiments.pipeline", "pumpdiag_cli.diagnosis.svm")


def sweep_worker(shared: dict[str, Any], task: chunks.Task) -> pd.DataFrame:
    """One chunk of a general sweep (the engine's worker). ``task.args`` = (value index,
    variant, config, SVM key, the point's values); ``shared`` maps SVM keys to models."""
    from pumpdiag_cli.experiments.pipeline import sweep_chunk

    value, variant, config, svm_key, values, fault = task.args
    frame = sweep_chunk(config, shared[svm_key], fault, list(task.seeds), method_alphas(config))
    frame.insert(0, "value", value)
    frame.insert(1, "variant", variant)
    frame.insert(3, "method", [tables.method_label("MM" if a == 1 else "SVM" if a == 0 else "SVM-MM", a)
                               for a in frame["alpha_p"]])
    for k, v in values.items():
        frame[k] = v if isinstance(v, int | float | str | bool) else _yaml(v)
    return frame


def resumed_options(out: Path, config_path: Path | None, overrides: Sequence[str] | None,
                    params: Sequence[Param] | None, seeds: int | None, faults: Sequence[str] | None,
                    calibrate: bool, matched: bool) -> tuple[Config, list[Param], int, list[str], bool, bool]:
    """Settings of ``--resume`` from the folder's plan (nothing needs repeating); a flag
    given must agree with it, and the error names the setting."""
    config, s = chunks.resume_plan(out, "sweep", {
        "params": [[p.key, list(p.values)] for p in params] if params else None,
        "seeds": seeds, "scenarios": list(faults) if faults is not None else None}, config_path, overrides,
        GeneralSweepSettings, lambda c: [*c.faults, *c.scenarios.unknown])
    for flag, variant in ((calibrate, "calibrated"), (matched, "matched")):
        if flag and variant not in s["variants"]:
            raise InputError(f"--resume: --{'calibrate' if variant == 'calibrated' else 'matched'} conflicts with the "
                             f"sweep in {out}, which was started with variants = {s['variants']}; leave the flag out")
    return (config, [Param(k, tuple(v)) for k, v in s["params"]], int(s["seeds"]), list(s["scenarios"]),
            "calibrated" in s["variants"], "matched" in s["variants"])


def sweep_plan(base: Config, params: Sequence[Param], faults: Sequence[str], seeds: int,
               variants: Sequence[str]) -> dict[str, Any]:
    return {"kind": "sweep", "config": base.model_dump(mode="json"),
            "settings": {"params": [[p.key, list(p.values)] for p in params], "scenarios": list(faults),
                         "seeds": int(seeds), "variants": list(variants), "chunk_seeds": base.sweep.chunk_seeds}}


def summarise(sweep: pd.DataFrame, keys: Sequence[str]) -> pd.DataFrame:
    """Per point × variant × fault × method: ε medians with 90 % intervals and never counts,
    false-alarm and wrong-isolation steps as means with 90 % intervals."""
    rows = []
    group = ["value", "variant", "scenario", "method", "alpha_p"]
    for gkey, g in sweep.groupby(group, sort=False):
        row = dict(zip(group, gkey))
        for k in keys:
            row[k] = g[k].iloc[0]
        row["seeds"] = len(g)
        for col in ("eps_d", "eps_i"):
            v = g[col].to_numpy(dtype=float)
            hit = v[~np.isnan(v)]
            row[f"{col}_median"] = float(np.median(hit)) if len(hit) else math.nan
            row[f"{col}_lo"] = float(np.quantile(hit, 0.05)) if len(hit) else math.nan
            row[f"{col}_hi"] = float(np.quantile(hit, 0.95)) if len(hit) else math.nan
            row[f"{col}_never"] = int(np.isnan(v).sum())
        for col in ("false_alarm_steps", "wrong_isolation_steps"):
            v = g[col].to_numpy(dtype=float)
            row[f"{col}_mean"] = float(v.mean())
            row[f"{col}_lo"] = float(np.quantile(v, 0.05))
            row[f"{col}_hi"] = float(np.quantile(v, 0.95))
        rows.append(row)
    return pd.DataFrame(rows)


def summary_md(summary: pd.DataFrame, keys: Sequence[str]) -> str:
    rows = []
    for _, r in summary.iterrows():
        rows.append([", ".join(f"{r[k]}" for k in keys), r["variant"], r["scenario"], r["method"],
                     f"{r['false_alarm_steps_mean']:.2f} [{r['false_alarm_steps_lo']:g}, {r['false_alarm_steps_hi']:g}]",
                     tables.fmt_interval(r["eps_d_median"], r["eps_d_lo"], r["eps_d_hi"], r["eps_d_never"], r["seeds"]),
                     tables.fmt_interval(r["eps_i_median"], r["eps_i_lo"], r["eps_i_hi"], r["eps_i_never"], r["seeds"]),
                     f"{r['wrong_isolation_steps_mean']:.1f} [{r['wrong_isolation_steps_lo']:g}, "
                     f"{r['wrong_isolation_steps_hi']:g}]"])
    return tables.markdown_table([", ".join(keys), "filters", "fault", "method", "false-alarm steps [90 %]",
                                  "ε_d median [90 %]", "ε_i median [90 %]", "wrong-isolation steps [90 %]"], rows)


def sweep_figure(summary: pd.DataFrame, key: str, methods: Sequence[str] = ("MM", "SVM-MM(0.98)")):
    """False alarms, ε_d and ε_i against the first parameter; one colour per fault, solid
    uncalibrated, dashed calibrated, dotted matched; one row per method."""
    import matplotlib.pyplot as plt

    methods = [m for m in methods if m in set(summary["method"])] or [summary["method"].iloc[0]]
    from pumpdiag_cli.report.layout import grid_layout

    fig, axes = plt.subplots(len(methods), 3, figsize=(13, 3.4 * len(methods)), squeeze=False)
    faults = list(dict.fromkeys(summary["scenario"]))
    styles = {"uncalibrated": "-", "calibrated": "--", "matched": ":"}
    numeric = pd.api.types.is_numeric_dtype(summary[key])
    for i, method in enumerate(methods):
        for j, (col, label) in enumerate((("false_alarm_steps_mean", "false-alarm steps (mean)"),
                                          ("eps_d_median", "ε_d (median)"), ("eps_i_median", "ε_i (median)"))):
            ax = axes[i, j]
            for c, fault in enumerate(faults):
                for variant, ls in styles.items():
                    part = summary[(summary["method"] == method) & (summary["scenario"] == fault)
                                   & (summary["variant"] == variant)]
                    if len(part):
                        ax.plot(part[key] if numeric else part["value"], part[col], ls=ls, marker="o", ms=3,
                                color=f"C{c}",
                                label=f"{fault} {variant}" if (i, j) == (0, 0) else None)
            ax.set_title(f"{method}: {label}", fontsize=9)
            ax.set_xlabel(key if numeric else f"point (the value column of sweep_summary.csv; {key})", fontsize=8)
    grid_layout(fig, axes, legend=fig.legend(loc="outside lower center", ncol=min(6, 3 * len(faults)), fontsize=7,
                                             frameon=False), legend_side="bottom")
    return fig


def _point_svm(config: Config, what: str, log: Log) -> Any:
    """The SVM of one point's config as plain arrays: trained before for its training
    inputs (the trained-SVM cache, :mod:`pumpdiag_cli.io.model_cache`), or trained now and kept."""
    from pumpdiag_cli.diagnosis.svm import PosteriorModel, posterior_model
    from pumpdiag_cli.experiments.pipeline import single_model_set, train_svm
    from pumpdiag_cli.io import model_cache

    model_set = single_model_set(config)
    states = {model_set.key: list(model_set.states)}
    cached = model_cache.find(config, states, files=())
    if cached is not None:
        log(f"the SVM for {what}, from the cache")
        return cached.models[model_set.key]
    log(f"training the SVM for {what}")
    arrays = posterior_model(train_svm(config, model_set)[0])
    if isinstance(arrays, PosteriorModel):
        model_cache.store_arrays(config, states, {model_set.key: arrays})
    return arrays


def run_general_sweep(*, config: Config, out: Path, params: Sequence[Param], seeds: int, faults: Sequence[str],
                      calibrate: bool = False, matched: bool = False, jobs: int = 1, backend: str = "joblib",
                      scheduler: str | None = None, resume: bool = False, keep_chunks: bool = False,
                      log: Log = quiet, manifest: bool = True) -> pd.DataFrame:
    """ε_d, ε_i, false alarms and wrong isolations for every point × variant × fault × method
    × seed, through the sweep engine (same chunks, --jobs, Dask, --resume, bytes)."""
    from pumpdiag_cli.experiments import limits

    started = manifests.now()
    variants = ["uncalibrated"] + (["calibrated"] if calibrate else []) + (["matched"] if matched else [])
    check_keys(params, faults, config, variants)
    limits.check_run(config, "sweep", seeds, "--seeds", points=point_count(params), variants=len(variants), faults=len(faults),
                     alphas=len(method_alphas(config)), jobs=jobs)   # before any point is built
    points = grid(config, params)
    plan = sweep_plan(config, params, faults, seeds, variants)
    keys = [p.key for p in params]
    with backends.Backend(backend, jobs, scheduler, warm=WORKER_MODULES) as pool:
        if resume:
            chunks.resume_settings(out, {})
        # the SVM depends on the config the filters assume: train each distinct one once,
        # here in the parent, and hand the models to every chunk through `shared`
        models: dict[str, Any] = {}
        tasks: list[chunks.Task] = []
        configs: list[tuple[int, str, Config, dict[str, Any]]] = []
        for vi, (values, cfg) in enumerate(points):
            for variant in variants:
                if variant == "calibrated":
                    log(f"calibrating point {vi + 1}/{len(points)} on {cfg.calibration.healthy_steps} healthy steps")
                    use = calibrated_on_plant(cfg)
                elif variant == "matched":
                    use = matched_config(cfg)
                else:
                    use = cfg
                configs.append((vi, variant, use, values))
        for vi, variant, use, values in configs:
            svm_key = modelfiles.config_fingerprint(use)
            if svm_key not in models:
                models[svm_key] = _point_svm(use, f"point {vi + 1} ({variant})", log)
            for fault in faults:
                name = f"v{vi:03d}-{variant[:3]}-{fault}"
                for start in range(0, seeds, config.sweep.chunk_seeds):
                    tasks.append(chunks.Task(name, tuple(range(start, min(start + config.sweep.chunk_seeds, seeds))),
                                             (vi, variant, use, svm_key, values, fault)))
        log(f"sweep: {len(points)} point(s) × {len(variants)} variant(s) × {len(faults)} fault(s) × {seeds} seeds")
        path = chunks.run_chunked(sweep_worker, tasks, out=out, plan=plan, backend=pool, shared=models,
                                  resume=resume, keep_chunks=keep_chunks, result="sweep.csv", log=log, label="sweep")
    sweep = pd.read_csv(path, dtype={"scenario": str, "variant": str, "method": str})
    summary = summarise(sweep, keys)
    tablefiles.write_csv(out / "sweep_summary.csv", summary)
    runfolder.write_text(out / "sweep_summary.md", "# Sweep\n\n" + f"{seeds} seeds per point × fault; ε medians with the "
                  "central 90 % interval over the seeds that reached it; false-alarm and wrong-isolation steps as means "
                  "with the central 90 % interval over seeds. \"calibrated\": the filters and the SVM calibrated on "
                  f"{config.calibration.healthy_steps} healthy steps of the point's own plant; \"matched\": told the "
                  "plant's true pump and noise.\n\n" + summary_md(summary, keys))
    figurefiles.draw_figures(out, [(lambda: sweep_figure(summary, keys[0]), "sweep_points")], children=1)
    for vi, variant, use, values in configs:
        if variant != "uncalibrated":
            runfolder.write_text(runfolder.safe_child(out, f"config_v{vi:03d}_{variant}.yaml"), dump_config(use))
    if manifest:
        manifests.write_manifest(out, config, started, {"params": {p.key: list(p.values) for p in params},
                                                 "seeds": seeds, "scenarios": list(faults), "variants": variants,
                                                 "jobs": pool.jobs, "backend": backend, "resumed": resume,
                                                 "chunks": len(tasks)})
    log(f"wrote {path}")
    return summary


# ---------------------------------------------------------------- REPORT: the pump is not the model

#: The plants of REPORT's "When the pump differs from the model": (group, label, plant section).
MISMATCH_PLANTS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("matched", "plant = model", {}),
    ("geometry", "γ 15.1° (+0.1°)", {"pump": {"swash_angle_deg": 15.1}}),
    ("geometry", "γ 15.3° (+0.3°)", {"pump": {"swash_angle_deg": 15.3}}),
    ("geometry", "d 6.12 mm (+2 %)", {"pump": {"plunger_diameter_mm": 6.12}}),
    ("efficiency", "η_v = η_hm = 0.85", {"pump": {"volumetric_efficiency": 0.85, "hydromechanical_efficiency": 0.85}}),
    ("noise", "σ 2 % every channel", {"relative_sigma": 0.02}),
    ("noise", "σ (0.5, 3, 1, 2, 1.5) %", {"relative_sigma": [0.005, 0.03, 0.01, 0.02, 0.015]}),
    ("load wander", "load wander 2 %", {"profile": {"load_wander": 0.02}}),
    ("all at once", "d +2 %, γ +0.3°, η 0.85, σ (0.5, 3, 1, 2, 1.5) %, wander 2 %",
     {"pump": {"plunger_diameter_mm": 6.12, "swash_angle_deg": 15.3, "volumetric_efficiency": 0.85,
               "hydromechanical_efficiency": 0.85},
      "relative_sigma": [0.005, 0.03, 0.01, 0.02, 0.015], "profile": {"load_wander": 0.02}}),
)

#: What a usable diagnosis needs here (the issue's acceptance): mean false-alarm steps.
FA_LIMIT = {"MM": 1.0, "SVM-MM(0.98)": 2.0}
EPS_I_LIMIT = 1.25


def _passes(summary: pd.DataFrame) -> bool:
    """Few false alarms for MM and SVM-MM(0.98), and every fault isolated by median ε_i ≤ 1.25."""
    for method, limit in FA_LIMIT.items():
        part = summary[summary["method"] == method]
        if part.empty or part["false_alarm_steps_mean"].max() > limit:
            return False
        if (part["eps_i_median"].isna() | (part["eps_i_median"] > EPS_I_LIMIT)).any():
            return False
    return True


def mismatch_markdown(summary: pd.DataFrame, labels: Sequence[tuple[str, str]], seeds: int,
                      healthy_steps: int, command: str, gain_change: Sequence[tuple[float, float]]) -> str:
    """REPORT's section from a sweep over :data:`MISMATCH_PLANTS` (value = index);
    ``gain_change`` holds each plant's relative change of q/N and (p_o − p_i)/M."""
    faults = list(dict.fromkeys(summary["scenario"]))
    rows, verdict = [], {}
    matched = summary[(summary["value"] == 0) & (summary["variant"] == "uncalibrated")]
    for vi, (group, label) in enumerate(labels):
        for variant in ("uncalibrated", "calibrated"):
            part = summary[(summary["value"] == vi) & (summary["variant"] == variant)]
            if part.empty:
                continue
            mm = part[part["method"] == "MM"].set_index("scenario")
            fused = part[part["method"] == "SVM-MM(0.98)"].set_index("scenario")
            ok = _passes(part)
            verdict[vi, variant] = ok
            eps = lambda frame, col: ", ".join(  # noqa: E731
                "/" if math.isnan(frame.loc[f, col]) else f"{frame.loc[f, col]:.2f}" for f in faults)
            rows.append([label, variant, f"{mm['false_alarm_steps_mean'].mean():.2f}",
                         f"{fused['false_alarm_steps_mean'].mean():.2f}", eps(mm, "eps_d_median"),
                         eps(mm, "eps_i_median"), eps(fused, "eps_i_median"), "yes" if ok else "**no**"])
    fault_list = ", ".join(faults)
    table = tables.markdown_table(
        ["plant", "filters", "MM false-alarm steps", "SVM-MM(0.98) false-alarm steps", f"MM ε_d {fault_list}",
         f"MM ε_i {fault_list}", f"SVM-MM(0.98) ε_i {fault_list}", "usable"], rows)
    mm0 = matched[matched["method"] == "MM"].set_index("scenario")["eps_d_median"]
    lines = [
        f"Until here the data came from the filters' own model. Here a simulated plant differs from it (SPEC §10): "
        f"{seeds} seeds per plant and fault, the filters and SVM either as configured (\"uncalibrated\") or "
        f"calibrated by `pumpdiag calibrate`'s core on {healthy_steps} healthy steps of that plant "
        "(\"calibrated\"). False-alarm steps are means over the faults' 100 healthy steps; \"usable\" means mean "
        f"false-alarm steps ≤ {FA_LIMIT['MM']:g} for the MM and ≤ {FA_LIMIT['SVM-MM(0.98)']:g} for SVM-MM(0.98) and "
        f"every fault isolated with median ε_i ≤ {EPS_I_LIMIT:g} by both.", "", table.rstrip(), ""]
    bad_uncal = [labels[vi][1] for vi in range(len(labels)) if verdict.get((vi, "uncalibrated")) is False]
    good_uncal = [labels[vi][1] for vi in range(1, len(labels)) if verdict.get((vi, "uncalibrated"))]
    bad_cal = [labels[vi][1] for vi in range(len(labels)) if verdict.get((vi, "calibrated")) is False]
    lines.append("**How far off may the pump be?** Uncalibrated, the diagnosis stays usable for "
                 + ("; ".join(good_uncal) if good_uncal else "none of the mismatched plants")
                 + "; it is not for: " + ("; ".join(bad_uncal) if bad_uncal else "none") + ". "
                 "A geometry or loss error moves the healthy q/N or (p_o − p_i)/M, which the bank reads as a "
                 "fault.")
    moved = [(max(abs(a), abs(b)), labels[vi][1], verdict[vi, "uncalibrated"])
             for vi, (a, b) in enumerate(gain_change)
             if vi and max(abs(a), abs(b)) > 0 and (vi, "uncalibrated") in verdict]
    broke = sorted((size, label) for size, label, ok in moved if not ok)
    held = sorted((size, label) for size, label, ok in moved if ok)
    if broke:
        lines[-1] += (f" The smallest gain error here that breaks it is {100 * broke[0][0]:.1f} % ({broke[0][1]})"
                      + (f"; {100 * held[-1][0]:.1f} % ({held[-1][1]}) still passes" if held else "")
                      + ": a pump whose gains may be off by more than a few tenths of a percent needs calibrating.")
    lines[-1] += (" Calibration absorbs geometry and losses completely: the gains are all that healthy data "
                  "identify, and all the filters need.")
    lines.append("")
    if bad_cal:
        lines.append("After calibration the diagnosis is still not usable for: " + "; ".join(bad_cal) + ". That is "
                     "the sensors' noise, not the model (filters told the plant's true pump and noise, `sweep "
                     "--matched`, fail the same way; README). The filters' R is 5 × each channel's noise "
                     "(`calibration.noise_inflation`), so a 3 % channel gets R = 15 %, and the MM can no longer "
                     "tell S1 from S3 (their signatures are almost parallel) before the ramp ends. A smaller "
                     "inflation (`--set calibration.noise_inflation=3`) isolates sooner at a few more false "
                     "alarms; the README gives a 300-seed study of it.")
    else:
        lines.append("After calibration every plant here is usable.")
    cal_d = summary[(summary["variant"] == "calibrated") & (summary["method"] == "MM")]
    if len(cal_d) and len(mm0):
        worst = max(abs(r.eps_d_median - mm0[r.scenario]) for r in cal_d.itertuples()
                    if not math.isnan(r.eps_d_median) and r.scenario in mm0)
        lines += ["", f"Calibrated, the MM's median ε_d stays within {worst:.2f} of the plant = model row's."]
    lines += ["", "Full table with 90 % intervals: [mismatch/sweep_summary.md](mismatch/sweep_summary.md). A larger "
              f"study is one documented command (README, \"When the pump differs from the model\"): `{command}`."]
    return "\n".join(lines)


def mismatch_section(config: Config, out: Path, seeds: int | None = None, log: Log = quiet) -> str:
    """Run the small mismatch sweep into ``out`` and return REPORT's section."""
    seeds = seeds or config.monte_carlo.seeds
    params = [Param("plant", tuple(plant for _, _, plant in MISMATCH_PLANTS))]
    summary = run_general_sweep(config=config, out=out, params=params, seeds=seeds, faults=list(config.faults),
                                calibrate=True, log=log, manifest=True)
    command = ("pumpdiag sweep --param 'plant.pump.swash_angle_deg=14.7:15.3:0.1' "
               "--set 'plant.relative_sigma=[0.005,0.03,0.01,0.02,0.015]' --set plant.profile.load_wander=0.02 "
               "--seeds 1000 --calibrate --matched --jobs 2")
    from pumpdiag_cli.pump.model import effective_gains

    nominal = effective_gains(config.pump)
    changes = []
    for values, point in grid(config, params):
        gains = effective_gains(point.plant_pump)
        changes.append((gains[0] / nominal[0] - 1.0, gains[1] / nominal[1] - 1.0))
    return mismatch_markdown(summary, [(g, label) for g, label, _ in MISMATCH_PLANTS], seeds,
                             config.calibration.healthy_steps, command, changes)
