"""`pumpdiag calibrate`: the model fitted to a healthy recording → a complete config."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log, quiet
from pumpdiag_cli.config import Config, dump_config
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.experiments.calibration import Calibration, calibrate, nis_within
from pumpdiag_cli.io import figurefiles, manifests, measurementfiles, runfolder, tablefiles
from pumpdiag_cli.io.ingest import Run
from pumpdiag_cli.pump.faults import NORMAL
from pumpdiag_cli.report.calibration_md import calibration_markdown, next_steps
from pumpdiag_cli.units import CHANNELS


def run_id(run: Run, runs: Sequence[Run]) -> str:
    """How ``--run`` names a run: its id (the file's ``run``, or ``<scenario>_<seed>``)."""
    return run.run


def select_run(runs: Sequence[Run], wanted: str | None, source: str) -> Run:
    """The one run to calibrate on: a file of several runs needs ``--run``."""
    ids = [run_id(r, runs) for r in runs]
    if wanted is None:
        if len(runs) == 1:
            return runs[0]
        shown = ", ".join(ids[:10]) + (f", … ({len(ids)} in all)" if len(ids) > 10 else "")
        raise InputError(f"{source}: the file holds {len(runs)} runs ({shown}); a pump is calibrated on one "
                         "healthy run at a time: pass --run with one of them")
    if wanted not in ids:
        raise InputError(f"--run {wanted!r}: no such run in {source}; it holds {', '.join(ids[:10])}")
    return runs[ids.index(wanted)]


def check_truth(run: Run, label: str) -> None:
    """A file that says a fault is present is not a healthy recording."""
    if run.true_state is not None and (run.true_state != NORMAL).any():
        k = int(np.argmax(run.true_state != NORMAL))
        raise InputError(f"{label}: column true_state shows {run.true_state[k]} from step {k}: not a healthy "
                         "recording; calibrate on data of the healthy pump")


def estimates_frame(cal: Calibration) -> pd.DataFrame:
    rows = [("flow_gain", "L/min per r/min", *cal.flow_gain),
            ("pressure_gain", "MPa per N·m", *cal.pressure_gain),
            ("volumetric_efficiency", "", *cal.volumetric_efficiency),
            ("hydromechanical_efficiency", "", *cal.hydromechanical_efficiency)]
    rows += [(f"operating_point_{k}", "", *e) for k, e in cal.operating_point.items()]
    rows += [(f"relative_sigma_{c}", "", *e) for c, e in zip(CHANNELS, cal.sigma)]
    return pd.DataFrame(rows, columns=["quantity", "unit", "estimate", "lo90", "hi90"])


def residual_figure(cal: Calibration, title: str):
    """The healthy run's normalised residuals e / √S_cc of the calibrated normal filter."""
    import matplotlib.pyplot as plt

    r = cal.checks.residual
    fig, axes = plt.subplots(len(CHANNELS), 1, figsize=(9, 8), sharex=True, layout="constrained")
    for c, ax in enumerate(axes):
        ax.plot(r[:, c], lw=0.6, color="C0")
        for v in (-1.645, 1.645):
            ax.axhline(v, color="0.5", lw=0.8, ls="--")
        ax.set_ylabel(f"{CHANNELS[c]}")
    axes[0].set_title(title, fontsize=10)
    axes[-1].set_xlabel("step")
    fig.supylabel("normalised residual e / √S (dashed: 90 % band)", fontsize=9)
    return fig


def run_calibrate(*, config: Config, out: Path, measurements: Path, units: dict[str, str] | None = None,
                  run: str | None = None, log: Log = quiet, echo: Log = quiet) -> Path:
    """Calibrate ``config`` on a healthy recording; write config.yaml (the calibrated config,
    for every command's --config), calibration.md/.csv, the residual figure and the manifest.
    Every refusal comes before anything is written."""
    started = manifests.now()
    # the operating-point check diagnose makes, and the damaged-sensor checks (warnings to the log)
    runs = measurementfiles.read_measurements(measurements, {**config.input_units, **(units or {})},
                                              config=config, warn=log)
    chosen = select_run(runs, run, str(measurements))
    label = f"{measurements}" + (f": run {run_id(chosen, runs)}" if len(runs) > 1 else "")
    check_truth(chosen, label)
    cal = calibrate(config, chosen.y, label)
    log(f"calibrated on {cal.steps} steps: k_q {cal.flow_gain.value:.5g}, k_p {cal.pressure_gain.value:.5g}")
    if sum(cal.excluded):
        log(f"warning: {label}: set aside before estimating (spikes, stuck or impossible samples): "
            + ", ".join(f"{c} {e}" for c, e in zip(CHANNELS, cal.excluded) if e))
    if not nis_within(cal.checks):
        lo, hi = cal.checks.nis_band
        log(f"warning: {label}: the calibrated normal filter's residual check fails: mean NIS "
            f"{cal.checks.nis_mean:.3g} outside its band [{lo:.3g}, {hi:.3g}] (χ²₅); the recording's noise is not "
            "what the calibrated config assumes (a damaged or filtered sensor, or not one operating point), so "
            "expect false alarms: see calibration.md")
    runfolder.write_text(out / "calibration.md", calibration_markdown(config, cal, label, str(out / "config.yaml")))
    tablefiles.write_csv(out / "calibration.csv", estimates_frame(cal))
    runfolder.write_text(out / "base_config.yaml", dump_config(config))
    if figurefiles.current_formats():   # (--no-figures: neither drawn nor matplotlib imported)
        from pumpdiag_cli.report import plots

        fig = residual_figure(cal, f"Healthy residuals of the calibrated normal filter ({label})")
        figurefiles.save_figure(fig, out, "calibration_residuals")
        plots.close(fig)
    manifests.write_manifest(out, cal.config, started, {"measurements": str(measurements), "run": run_id(chosen, runs),
                                                 "steps": cal.steps})
    echo(f"{out / 'config.yaml'}")
    log(f"wrote {out / 'config.yaml'} (use it with --config) and {out / 'calibration.md'}")
    for line in next_steps(config, cal, str(out / "config.yaml")):
        log(line)
    return out
