"""How reading a measurement file scales with the number of runs in it (issue 12, D7).

Runs ``ingest.validate_measurements`` on files of 1,000 and 10,000 interleaved runs of 30
steps and prints the time of each and their ratio; a one-pass split scales linearly
(ratio ≈ 10), the old per-run scan was quadratic (185 s for 10,000 runs).

    python benchmarks/bench_ingest.py
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from pumpdiag_cli.io.ingest import validate_measurements
from pumpdiag_cli.units import CHANNELS


def frame(runs: int, steps: int = 30) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    y = np.array([5000.0, 3.51, 0.28, 16.0, 7.02]) * (1 + 0.01 * rng.standard_normal((runs * steps, 5)))
    f = pd.DataFrame(y, columns=list(CHANNELS))
    f.insert(0, "run", np.tile([f"r{i:05d}" for i in range(runs)], steps))   # interleaved rows
    f.insert(1, "time", np.repeat(np.arange(steps) * 0.1, runs))
    return f


def main() -> None:
    seconds = {}
    for runs in (1_000, 10_000):
        f = frame(runs)
        start = time.perf_counter()
        out = validate_measurements(f, f"{runs} runs")
        seconds[runs] = time.perf_counter() - start
        assert len(out) == runs
        print(f"{runs:>6,} runs × 30 steps: {seconds[runs]:.3f} s")
    print(f"ratio 10,000 / 1,000 runs: {seconds[10_000] / seconds[1_000]:.1f} (linear: 10)")


if __name__ == "__main__":
    main()
