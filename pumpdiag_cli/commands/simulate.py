"""`pumpdiag simulate`: noisy measurements of fault scenarios → measurements.csv."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log, quiet, ramp_spans, start
from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate
from pumpdiag_cli.io import figurefiles, manifests, tablefiles
from pumpdiag_cli.report import tables


def run_simulate(*, config: Config, out: Path, faults: Sequence[str], seeds: int, log: Log = quiet) -> Path:
    """Simulate ``seeds`` noisy runs of each scenario; write measurements.csv and a plot."""
    started = start(out, config)
    frames = []
    for name in faults:
        scenario = scenario_by_name(config, name)
        y = simulate(config, scenario, range(seeds))
        frames.append(tables.measurements_frame(scenario, range(seeds), y))
        if figurefiles.current_formats():   # (--no-figures: neither drawn nor matplotlib imported)
            from pumpdiag_cli.report import plots

            fig = plots.measurement_figure(np.arange(scenario.steps), y[0], f"Measurements, scenario {name}, seed 0",
                                           ramp_spans(scenario))
            figurefiles.save_figure(fig, out, f"measurements_{name}")
            plots.close(fig)
    path = tablefiles.write_csv(out / "measurements.csv", pd.concat(frames, ignore_index=True))
    manifests.write_manifest(out, config, started, {"scenarios": list(faults), "seeds": list(range(seeds))})
    log(f"wrote {path}")
    return path

