"""calibration.md: what ``pumpdiag calibrate`` estimated from a healthy recording, with its 90 %
intervals, and the residual checks of the calibrated filters."""

from __future__ import annotations

import numpy as np

from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.calibration import LEVEL, SETTLE_STEPS, Calibration, Estimate, nis_within
from pumpdiag_cli.pump.model import effective_gains
from pumpdiag_cli.report.tables import markdown_table
from pumpdiag_cli.units import CHANNELS, INTERNAL_UNITS


def _fmt(e: Estimate, digits: int = 4) -> str:
    return f"{e.value:.{digits}g} [{e.lo:.{digits}g}, {e.hi:.{digits}g}]"


def calibration_markdown(base: Config, cal: Calibration, source: str) -> str:
    """calibration.md: the estimates beside the base config's values, and the residual checks."""

    b_q, b_p = effective_gains(base.pump)
    b_sigma = np.asarray(base.noise.relative_sigma, dtype=float) * np.ones(5)
    x_base = {"N": base.pump.speed_rpm, "p_i": base.pump.inlet_pressure_mpa, "p_o": base.pump.outlet_pressure_mpa}
    from pumpdiag_cli.pump.model import operating_state

    x_base["M"] = float(operating_state(base.pump)[1])
    rows = [["flow gain k_q = q/N", "L/min per r/min", f"{b_q:.5g}", _fmt(cal.flow_gain, 5),
             f"{100 * (cal.flow_gain.value / b_q - 1):+.2f} %"],
            ["pressure gain k_p = (p_o − p_i)/M", "MPa per N·m", f"{b_p:.5g}", _fmt(cal.pressure_gain, 5),
             f"{100 * (cal.pressure_gain.value / b_p - 1):+.2f} %"],
            ["pump.volumetric_efficiency (effective)", "", f"{base.pump.volumetric_efficiency:g}",
             _fmt(cal.volumetric_efficiency), ""],
            ["pump.hydromechanical_efficiency (effective)", "", f"{base.pump.hydromechanical_efficiency:g}",
             _fmt(cal.hydromechanical_efficiency), ""]]
    for name, e in cal.operating_point.items():
        rows.append([f"operating point {name}", INTERNAL_UNITS[name], f"{x_base[name]:.5g}", _fmt(e, 5),
                     f"{100 * (e.value / x_base[name] - 1):+.2f} %"])
    for c, name in enumerate(CHANNELS):
        e = cal.sigma[c]
        rows.append([f"noise σ of {name}", "relative", f"{100 * b_sigma[c]:.3g} %",
                     f"{100 * e.value:.3g} % [{100 * e.lo:.3g}, {100 * e.hi:.3g}]",
                     f"R: {100 * cal.config.filter.measurement_noise_relative[c]:.3g} %"])
    ch = cal.checks
    check_rows = [["NIS of the normal filter (R at the data's σ̂)", f"{ch.nis_mean:.3f}",
                   f"[{ch.nis_band[0]:.3f}, {ch.nis_band[1]:.3f}] (χ²₅ mean over the steps)",
                   "yes" if nis_within(ch) else "**no**"]]
    for c, name in enumerate(CHANNELS):
        check_rows.append([f"lag-1 autocorrelation of the {name} residual", f"{ch.lag1[c]:+.3f}",
                           f"± {ch.lag1_band:.3f}", "yes" if abs(ch.lag1[c]) <= ch.lag1_band else "**no**"])
    for c, name in enumerate(CHANNELS):
        check_rows.append([f"linear trend of the {name} residual", f"t = {ch.trend_t[c]:+.2f}",
                           f"p = {ch.trend_p[c]:.3f}", "yes" if ch.trend_p[c] >= 1 - LEVEL else "**no**"])
    inflation = base.calibration.noise_inflation
    aside = ", ".join(f"{c} {e}" for c, e in zip(CHANNELS, cal.excluded) if e)
    aside = (f" Set aside before estimating, as spikes (beyond 6 robust σ of a running median), stuck or "
             f"clipped stretches or impossible samples: {aside}." if aside else "")
    return "\n".join([
        "# Calibration from a healthy recording", "",
        f"{source}: {cal.steps} complete steps.{aside} Estimates with their central {LEVEL * 100:.0f} % interval "
        "(batch means over 20 batches, so a slowly wandering load does not narrow them falsely), beside "
        "the base config's values. Healthy data at one operating point identify the two effective gains, "
        "not the plunger diameter, radius, count, swash angle and efficiencies separately: the calibrated "
        "config keeps the nominal geometry and carries the gains as effective efficiencies (SPEC §10).", "",
        markdown_table(["quantity", "unit", "base config", f"estimate [{LEVEL * 100:.0f} %]", "change / filter R"],
                       rows).rstrip(), "",
        f"The filters' R is {inflation:g} × σ̂ per channel (`calibration.noise_inflation`); the SVM trains on "
        "noise σ̂ (`noise.relative_sigma`).", "",
        "## Residual checks", "",
        f"The calibrated normal filter run over the recording with R at the data's own σ̂ (after "
        f"{SETTLE_STEPS} settling steps): its normalised innovation squared should average 5 (χ² with 5 "
        "degrees of freedom), each channel's normalised residual should be white and show no trend. "
        f"With the operational R ({inflation:g} × σ̂) the mean NIS is {ch.operational_nis_mean:.3f}, far "
        "below 5 by design.", "",
        markdown_table(["check", "value", f"{LEVEL * 100:.0f} % band", "within"], check_rows).rstrip(), "",
        "![healthy residuals](calibration_residuals.png)", ""])
