"""Issue 25, Deliver 3 for the diagnosis bank: irregular sampling, in time units.

Each fault S1–S4 is simulated at half-steps (0.5 time units; the paper's schedule, onset
at t = 100, ramp to t = 300) on a plant whose load and speed wander (the filters' model
does not make it), then recorded three ways:

* regular: every second sample (Δt = 1);
* jittered: gaps of 1, 2 or 4 half-steps (Δt ∈ {0.5, 1, 2}, median 1), per seed;
* gaps: the regular recording with four gaps of 5 units before onset (t 20, 45, 70, 90).

Each recording is diagnosed with the bank told the time (Q_k = Δt_k Q) and counting steps
(the time ignored). Per recording × fault × method: the median detection and isolation
time after onset (time units), seeds whose final held state (argmax p at the last
sample) is the true fault, seeds with a false alarm before onset (p_S0 < threshold
after the first 20 samples), and the largest difference of any probability between the
bank told the time and counting steps (max_dp). Then the cost: `diagnose` (the API, no files) of a 20-run ×
400-step recording, regular vs jittered, alternating.

    PYTHONPATH=$PWD python benchmarks/bench_bank_dt.py [--seeds 50]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import pandas as pd

import pumpdiag_cli as pdg
from pumpdiag_cli.experiments.pipeline import diagnose, single_model_set
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.filters.timestep import relative_dt

PLANT = ["plant.profile.load_wander=0.02", "plant.profile.speed_wander=0.003"]
FAULTS = ("S1", "S2", "S3", "S4")
ONSET, SETTLE = 100.0, 20


def fine_config():
    """The paper's schedule in half-steps (and the wander's correlation time with it)."""
    base = pdg.load_config(None, PLANT)
    s = base.schedule
    return pdg.load_config(None, [*PLANT, f"schedule.normal_steps={2 * s.normal_steps}",
                                  f"schedule.ramp_steps={2 * s.ramp_steps}",
                                  f"schedule.fault_steps={2 * s.fault_steps}",
                                  f"plant.profile.wander_steps={2 * base.plant.profile.wander_steps}"])


def recordings(fine: np.ndarray, rng: np.random.Generator) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(y (seeds, samples, 5), time (seeds, samples)) of each recording of the half-step runs."""
    seeds, n_fine, _ = fine.shape
    t_fine = 0.5 * np.arange(n_fine)
    out = {"regular": (fine[:, ::2], np.broadcast_to(t_fine[::2], (seeds, n_fine // 2)))}
    gaps = rng.choice([1, 2, 4], size=(seeds, n_fine), p=[0.25, 0.5, 0.25])
    at = np.cumsum(gaps, axis=1) - gaps[:, :1]
    n = int((at < n_fine).sum(axis=1).min())
    at = at[:, :n]
    out["jittered"] = (np.take_along_axis(fine, at[..., None], axis=1), t_fine[at])
    t = t_fine[::2]
    keep = np.ones(len(t), dtype=bool)
    for start in (20, 45, 70, 90):                     # drop 4 of every 5 samples: a 5-unit gap
        keep[(t > start) & (t < start + 5)] = False
    out["gaps"] = (fine[:, ::2][:, keep], np.broadcast_to(t[keep], (seeds, int(keep.sum()))))
    return out


def first_time(mask: np.ndarray, time: np.ndarray) -> np.ndarray:
    """The time of each row's first True (NaN: never)."""
    hit = mask.any(axis=-1)
    return np.where(hit, np.take_along_axis(time, mask.argmax(axis=-1)[..., None], axis=-1)[..., 0], np.nan)


def study(config, svm, seeds: int) -> pd.DataFrame:
    fc = fine_config()
    model_set = single_model_set(config)
    thr = config.diagnosis.threshold
    rng = np.random.default_rng(np.random.SeedSequence(2025))
    rows = []
    for fault in FAULTS:
        fine = simulate(fc, single_fault(fc, fault), range(seeds))
        f = model_set.states.index(fault)
        for name, (y, t) in recordings(fine, rng).items():
            dt = relative_dt(t)[0]
            both = {told: diagnose(config, np.ascontiguousarray(y), model_set, svm, [0.98], dt=dt if told else None)
                    for told in (True, False)}
            for told, d in both.items():
                for method, p in (("MM", d.p_mm), ("SVM-MM(0.98)", d.p_fused[:, 0])):
                    other = both[not told].p_mm if method == "MM" else both[not told].p_fused[:, 0]
                    after = t >= ONSET
                    det = first_time(after & (p[..., 0] < thr), t) - ONSET
                    iso = first_time(after & (p[..., f] >= thr), t) - ONSET
                    before = (t < ONSET) & (np.arange(t.shape[1]) >= SETTLE)
                    rows.append({"recording": name, "time": "Δt" if told else "steps", "fault": fault,
                                 "method": method, "det": np.nanmedian(det), "iso": np.nanmedian(iso),
                                 "never_iso": int(np.isnan(iso).sum()),
                                 "held_true": int((p[:, -1].argmax(axis=-1) == f).sum()),
                                 "false_alarm_seeds": int((before & (p[..., 0] < thr)).any(axis=1).sum()),
                                 "false_alarm_samples": int((before & (p[..., 0] < thr)).sum()),
                                 "max_dp": float(np.abs(p - other).max()), "seeds": seeds})
    return pd.DataFrame(rows)


def frame(y: np.ndarray, t: np.ndarray) -> pd.DataFrame:
    seeds, steps, _ = y.shape
    return pd.DataFrame({"run": np.repeat([f"r{i}" for i in range(seeds)], steps), "time": t.reshape(-1),
                         **{c: y[..., j].reshape(-1) for j, c in enumerate(("N", "M", "p_i", "p_o", "q"))}})


def cost(config, models, repeats: int) -> list[tuple[str, float, str]]:
    """diagnose of 20 runs × 400 samples, regular vs jittered time (same samples), alternating."""
    y = simulate(config, single_fault(config, "S2"), range(20))
    rng = np.random.default_rng(5)
    regular = np.broadcast_to(np.arange(400.0), (20, 400))
    jitter = np.cumsum(rng.choice([0.5, 1.0, 2.0], size=(20, 400), p=[0.25, 0.5, 0.25]), axis=1)
    frames = {"regular": frame(y, regular), "jittered": frame(y, jitter)}
    times: dict[str, list[float]] = {k: [] for k in frames}
    pdg.diagnose(config, frames["regular"], models)          # warm: imports, compiled loops
    for _ in range(repeats):
        for k, f in frames.items():
            t0 = time.perf_counter()
            pdg.diagnose(config, f, models)
            times[k].append(time.perf_counter() - t0)
    return [(k, float(np.median(v)), f"{os.getloadavg()[0]:.2f}") for k, v in times.items()]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    config = pdg.load_config(None, PLANT)
    models = pdg.train(config)
    print(f"load before: {os.getloadavg()[0]:.2f}")
    table = study(config, models["S0"], args.seeds)
    pd.set_option("display.width", 200)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.1f}", formatters={"max_dp": "{:.1e}".format}))
    print(f"load after the study: {os.getloadavg()[0]:.2f}")
    for k, seconds, load in cost(config, models, args.repeats):
        print(f"diagnose 20 runs × 400 samples, {k} time: {seconds:.2f} s (median of {args.repeats}; load {load})")


if __name__ == "__main__":
    main()
