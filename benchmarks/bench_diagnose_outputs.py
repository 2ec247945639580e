"""diagnose's per-run outputs for many runs: the tables built once for all runs against the
per-run pandas loop they replace, and what each output format costs to write.

    python benchmarks/bench_diagnose_outputs.py              # 1,000 runs × 400 steps
    python benchmarks/bench_diagnose_outputs.py --runs 200

Ingest (reading and splitting the file) and figures are left out: this measures what
`diagnose --measurements … --no-figures` does after the file is read.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    args = parser.parse_args()

    from pumpdiag_cli.commands import diagnose as dg
    from pumpdiag_cli.commands import run_tables
    from pumpdiag_cli.config import load_config
    from pumpdiag_cli.experiments.pipeline import single_model_set, train_svm
    from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate
    from pumpdiag_cli.io.ingest import Run
    from pumpdiag_cli.report import tables

    print(f"{platform.system()} {platform.machine()}, Python {platform.python_version()}, "
          f"numpy {np.__version__}; {args.runs} runs × 400 steps (S4)")
    config = load_config(None, ["svm.train_steps_per_state=100"])
    model_set = single_model_set(config)
    models = {model_set.key: train_svm(config, model_set)[0]}
    scenario = scenario_by_name(config, "S4")
    y = simulate(config, scenario, range(args.runs))
    fields = Run.__dataclass_fields__
    runs = [Run(**{k: v for k, v in dict(run=f"r{i}", scenario=f"r{i}", seed="0" if "run" in fields else 0,
                                          y=y[i], true_state=scenario.true_state, ramp=scenario.ramp).items()
                   if k in fields}) for i in range(args.runs)]

    t0 = time.perf_counter()
    (batch,) = dg.diagnose_runs(config, models, runs, lambda _: None)
    t1 = time.perf_counter()
    verdicts = run_tables.batch_verdicts(config, batch, "all")
    t2 = time.perf_counter()
    # the loop this replaces: one probabilities and one metrics frame per run
    d = batch.d
    for i in range(min(args.runs, 200)):
        one = d._replace(p_mm=d.p_mm[i:i + 1], p_svm=d.p_svm[i:i + 1], p_fused=d.p_fused[i:i + 1])
        tables.probabilities_frame(f"r{i}", [0], one, config.diagnosis.threshold)
        tables.metrics_frame(scenario, [0], one, config.diagnosis.threshold)
    t3 = time.perf_counter()
    loop = (t3 - t2) * args.runs / min(args.runs, 200)
    print(f"diagnosis (bank, SVM, recursion):         {t1 - t0:7.2f} s")
    print(f"every per-run table, all runs at once:    {t2 - t1:7.2f} s "
          f"({len(verdicts.probabilities):,} probability rows, {len(verdicts.alarms):,} episodes)")
    print(f"the per-run pandas loop it replaces:      {loop:7.2f} s (timed on {min(args.runs, 200)} runs, scaled)"
          f"  → {loop / (t2 - t1):.0f}× slower")
    with tempfile.TemporaryDirectory() as tmp:
        for fmt, mode in (("csv", "all"), ("parquet", "all"), ("csv", "decisions"), ("csv", "none")):
            out = Path(tmp) / f"{fmt}-{mode}"
            out.mkdir()
            t = time.perf_counter()
            dg.write_verdicts(config, out, [batch], fmt=fmt, probabilities=mode)
            size = sum(f.stat().st_size for f in out.iterdir()) / 1e6
            print(f"tables + writing, --format {fmt:7s} --probabilities {mode:9s}: {time.perf_counter() - t:6.2f} s, "
                  f"{size:6.1f} MB")


if __name__ == "__main__":
    main()
