"""Benchmark of the severity filter: 1,000 seeds × 4 faults, batched over seeds.

Run ``python benchmarks/bench_severity.py`` (``--seeds N`` to change the batch, ``--quick``
for 100 seeds). What is timed, side by side in one run, each followed by the RUL forecast
of every row and step, on measurements of each fault's own linear ramp:

1. **Compiled IMM** (the default with numba): the interacting multiple model of
   :func:`pumpdiag_cli.prognosis.severity.estimate_severity` (two augmented UKFs on x = N, M, p_i, s, ṡ
   per seed × fault, 400 steps) as one numba loop over rows and steps.
2. **numpy IMM**: the same filter as whole-array operations over every row × model (the
   reference path; the loop is over steps only).
3. **numpy single filter**: one constant-velocity UKF (``prognosis.rate_change=1``), the
   estimator before the IMM, for the before/after comparison.
4. **One filter at a time**: the numpy IMM on a handful of single rows, scaled to the
   whole batch, i.e. what a per-seed Python loop would cost.

The target (issue 10) is ≤ 10 s for 1,000 seeds × 4 faults on this project's 2-core machine.
The process's CPU time is printed beside the wall time, since on a loaded machine the
difference is time spent waiting for a shared core.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pumpdiag_cli import compiled
from pumpdiag_cli.config import Config, load_config
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.prognosis.rul import forecast
from pumpdiag_cli.prognosis.severity import estimate_severity, rows_for_faults


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=1000)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    seeds = 100 if args.quick else args.seeds
    config = Config()
    faults = tuple(config.faults)
    ys, bases, deltas = [], [], []
    for f in faults:   # each fault's own ramp; rows seed-major within the fault
        y, b, d = rows_for_faults(config, simulate(config, single_fault(config, f), range(seeds)), (f,))
        ys.append(y), bases.append(b), deltas.append(d)
    y, base, delta = np.concatenate(ys), np.concatenate(bases), np.concatenate(deltas)
    rows, steps = y.shape[:2]

    def timed(cfg, compiled):
        cpu, wall = time.process_time(), time.perf_counter()
        run = estimate_severity(cfg, y, base, delta, compiled=compiled)
        forecast(run.s, run.rate, run.cov, 1.0, cfg.prognosis.interval)
        return time.perf_counter() - wall, time.process_time() - cpu

    single = load_config(None, ["prognosis.rate_change=1.0"])
    if compiled.enabled():
        estimate_severity(config, y[:1], base[:1], delta[:1], compiled=True)     # compile (or load the cache)
        t_fast, cpu_fast = timed(config, True)
    else:
        t_fast = cpu_fast = float("nan")
    t_numpy, cpu_numpy = timed(config, False)
    t_one, cpu_one = timed(single, False)
    single_rows = 8
    t_single = best_of(lambda: [estimate_severity(config, y[i:i + 1], base[i:i + 1], delta[i:i + 1], compiled=False)
                                for i in range(single_rows)], 1) / single_rows
    print(f"machine: {platform.system()} {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, load {os.getloadavg()[0]:.1f}")
    print(f"rows: {seeds} seeds × {len(faults)} faults = {rows}, {steps} steps; target ≤ 10 s")
    for label, t, cpu in (("compiled IMM (numba)", t_fast, cpu_fast), ("numpy IMM", t_numpy, cpu_numpy),
                          ("numpy single filter (before the IMM)", t_one, cpu_one)):
        print(f"{label} + RUL forecast: {t:.2f} s wall, {cpu:.2f} s CPU "
              f"({1e6 * cpu / (rows * steps):.2f} µs CPU per row step)")
    print(f"compiled / numpy IMM: {cpu_numpy / cpu_fast:.1f}× less CPU")
    print(f"one filter at a time (numpy IMM, measured on {single_rows} rows, scaled): {t_single * rows:.1f} s "
          f"({1e6 * t_single / steps:.0f} µs per filter step)")
    t_batch = t_fast if compiled.enabled() else t_numpy
    print(f"speed-up of the batch: {t_single * rows / t_batch:.0f}×")
    return 0 if t_batch <= 10.0 or seeds != 1000 else 1


if __name__ == "__main__":
    raise SystemExit(main())
