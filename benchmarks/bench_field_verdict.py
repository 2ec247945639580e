"""Acceptance study of issue 24: verdicts on pumps the filters' model did not make.

Four plants (geometry a few % off, η_v and η_hm 0.85–1, 0.5–3 % noise per channel, a
wandering load), 20 runs each (S1–S4 × 5 seeds of the paper's 400-step schedule), diagnosed
uncalibrated and calibrated (on 2,000 healthy steps of the same plant) with the Python API.
Per plant and setting: the share of healthy steps (before onset) on which the verdict
method alarms, the share of runs whose model fits, whether held / first_isolated agree with
alarms on every run, whether any ε_d was scored from an alarm already on before onset, and
how many verdict lines tell the user to calibrate. Prints a Markdown table.

    PYTHONPATH=$PWD python benchmarks/bench_field_verdict.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time

import numpy as np
import pandas as pd

import pumpdiag_cli as pdg

PLANTS = {
    "A: d +2 %, η 0.88/0.90, noise 0.5–3 %": [
        "plant.pump.plunger_diameter_mm=6.12", "plant.pump.swash_angle_deg=15.3",
        "plant.pump.volumetric_efficiency=0.88", "plant.pump.hydromechanical_efficiency=0.9",
        "plant.relative_sigma=[0.005,0.03,0.01,0.02,0.015]", "plant.profile.load_wander=0.02"],
    "B: d −1.5 %, R +1 %, η 0.93/0.95, noise 1–2 %": [
        "plant.pump.plunger_diameter_mm=5.91", "plant.pump.distribution_radius_mm=10.4",
        "plant.pump.volumetric_efficiency=0.93", "plant.pump.hydromechanical_efficiency=0.95",
        "plant.relative_sigma=[0.01,0.02,0.01,0.015,0.01]", "plant.profile.load_wander=0.01"],
    "C: γ −2 %, η 0.97/0.98, noise 1 %": [
        "plant.pump.swash_angle_deg=14.7", "plant.pump.volumetric_efficiency=0.97",
        "plant.pump.hydromechanical_efficiency=0.98", "plant.relative_sigma=0.01",
        "plant.profile.load_wander=0.01", "plant.profile.speed_wander=0.003"],
    "D: d +1 %, η 0.85/0.86, noise 0.5–3 %": [
        "plant.pump.plunger_diameter_mm=6.06", "plant.pump.volumetric_efficiency=0.85",
        "plant.pump.hydromechanical_efficiency=0.86", "plant.relative_sigma=[0.03,0.005,0.02,0.01,0.025]",
        "plant.profile.load_wander=0.02"],
}
FAULTS = ("S1", "S2", "S3", "S4")


def record_agrees(result) -> bool:
    """Every run × method's held list and first_isolated equal alarms' fault episodes."""
    a = result.alarms
    faults = a[a["state"].str.match(r"^S[1-9]")]
    groups = {k: g for k, g in faults.groupby(["run", "method", "alpha_p"], sort=False)}
    for run in result.summary["runs"]:
        for m in run["methods"]:
            g = groups.get((run["run"], m["method"], m["alpha_p"]))
            record = [] if g is None else [{"state": s, "start": int(b), "end": int(e)}
                                           for s, b, e in zip(g["state"], g["start_step"], g["end_step"])]
            first = record[0] if record else None
            if m["held"] != record or m["first_isolated"] != {"state": first and first["state"],
                                                              "step": first and first["start"]}:
                return False
    return True


def study(config, data: pd.DataFrame, models, label: str) -> dict:
    result = pdg.diagnose(config, data, models, severity=False, probabilities="decisions")
    onset = config.schedule.normal_steps
    v = result.verdicts
    fused = v[v["label"] == f"SVM-MM({config.diagnosis.alpha_p[0]:g})"]
    # healthy steps alarming: the verdict method's alarm episodes clipped to [0, onset)
    a = result.alarms
    a = a[(a["method"] == "SVM-MM") & (a["alpha_p"] == config.diagnosis.alpha_p[0])]
    alarmed = (np.minimum(a["end_step"], onset - 1) - a["start_step"] + 1).clip(lower=0).sum()
    runs = result.summary["runs"]
    ok = np.array([r["model_fit"]["ok"] for r in runs])
    met = result.metrics
    scored_early = False
    for r in met.itertuples():   # an ε_d scored where the alarm was on at onset − 1 and the model does not fit
        if not r.model_fit_ok and not np.isnan(r.eps_d):
            on = result.alarms[(result.alarms["run"] == r.run) & (result.alarms["method"] == r.method)
                               & (result.alarms["alpha_p"] == r.alpha_p) & (result.alarms["start_step"] < onset)
                               & (result.alarms["end_step"] >= onset - 1)]
            scored_early |= len(on) > 0
    final_right = float((fused["final_state"].to_numpy() == fused["fault"].to_numpy()).mean())
    return {"setting": label, "runs": len(runs), "healthy steps alarming": alarmed / (len(runs) * onset),
            "model_fit.ok": ok.mean(), "record agrees": record_agrees(result),
            "ε_d from an alarm before onset": scored_early,
            "lines say calibrate": sum("pumpdiag calibrate" in line for line in result.lines),
            "final right": final_right,
            "median NIS": float(np.median([r["model_fit"]["statistic"] for r in runs]))}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--healthy-steps", type=int, default=2000)
    args = parser.parse_args()
    started = time.perf_counter()
    rows = []
    for name, plant in PLANTS.items():
        config = pdg.load_config(None, plant)
        data = pd.concat([pdg.simulate(config, f, seeds=args.seeds) for f in FAULTS], ignore_index=True)
        data.insert(0, "run", data["scenario"] + "_" + data["seed"].astype(str))
        data = data.drop(columns=["scenario", "seed", "step"])
        rows.append({"plant": name, **study(config, data, pdg.train(config), "uncalibrated")})
        cal = pdg.calibrate(config, pdg.simulate(config, "S0", seeds=1, steps=args.healthy_steps)).config
        cal_data = pd.concat([pdg.simulate(cal, f, seeds=args.seeds) for f in FAULTS], ignore_index=True)
        cal_data.insert(0, "run", cal_data["scenario"] + "_" + cal_data["seed"].astype(str))
        cal_data = cal_data.drop(columns=["scenario", "seed", "step"])
        rows.append({"plant": name, **study(cal, cal_data, pdg.train(cal), "calibrated")})
    elapsed = time.perf_counter() - started
    print(f"{datetime.date.today().isoformat()}, {platform.node()} ({os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}), {elapsed:.0f} s: "
          f"PYTHONPATH=$PWD python benchmarks/bench_field_verdict.py --seeds {args.seeds}\n")
    header = ["plant", "setting", "runs", "healthy steps alarming", "model_fit.ok", "median NIS",
              "record agrees", "ε_d from an alarm before onset", "lines say calibrate", "final right"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        cells = [r["plant"], r["setting"], str(r["runs"]), f"{100 * r['healthy steps alarming']:.1f} %",
                 f"{100 * r['model_fit.ok']:.0f} %", f"{r['median NIS']:.1f}", "yes" if r["record agrees"] else "NO",
                 "YES" if r["ε_d from an alarm before onset"] else "no", f"{r['lines say calibrate']}/{r['runs']}",
                 f"{100 * r['final right']:.0f} %"]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
