"""calibration.md: what ``pumpdiag calibrate`` estimated from a healthy recording, with its 90 %
intervals, and the residual checks of the calibrated filters."""

from __future__ import annotations

import numpy as np

from pumpdiag_cli.config import Config, SeverityLimit
from pumpdiag_cli.experiments.calibration import (
    LEVEL,
    NOISY_INFLATION,
    NOISY_SIGMA,
    SETTLE_STEPS,
    Calibration,
    Estimate,
    failed_checks,
    nis_within,
    noisy_channels,
)
from pumpdiag_cli.pump.model import effective_gains
from pumpdiag_cli.report.tables import markdown_table
from pumpdiag_cli.units import CHANNELS, INTERNAL_UNITS


def _fmt(e: Estimate, digits: int = 4) -> str:
    return f"{e.value:.{digits}g} [{e.lo:.{digits}g}, {e.hi:.{digits}g}]"


def calibration_markdown(base: Config, cal: Calibration, source: str, config_path: str = "config.yaml") -> str:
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
        "![healthy residuals](calibration_residuals.png)", "",
        *_detector_section(cal),
        "## What to do next", "",
        *[f"- {line}" for line in next_steps(base, cal, config_path)], ""])


def _detector_section(cal: Calibration) -> list[str]:
    if not cal.detectors:
        return []
    d = cal.config.diagnosis
    rows = [[name, f"{fit.threshold:.4g}", f"{fit.healthy_rate:.2g}", fit.how] for name, fit in cal.detectors.items()]
    return ["## Detector thresholds", "",
            f"`diagnose --method` runs the detectors of `compare` (chi2, CUSUM, GLR-mean, GLR-ramp) with the "
            f"thresholds below, written to `diagnosis.detectors.<name>.threshold`, each for a false-alarm rate of "
            f"1/ARL₀ alarmed steps per step with ARL₀ = {d.target_arl0:g} steps (`diagnosis.target_arl0`), on the "
            f"calibrated filters' innovations over this recording (after {SETTLE_STEPS} settling steps). With "
            f"{cal.steps} steps the recording holds only a few alarms at that rate, so each threshold comes from a "
            "model of what the recording holds, as the last column says (for the CUSUM and χ², long synthetic "
            "healthy series with the recording's serial correlation and tails); a load that wanders slowly makes "
            "rare long excursions that a short recording under-samples: check the false alarms on a second, "
            "longer healthy recording.", "",
            markdown_table(["detector", "threshold", "alarm rate on this recording", "how"], rows).rstrip(), ""]


def check_verdict(cal: Calibration) -> str:
    """The residual checks' overall verdict in one line (see :func:`calibration.failed_checks`)."""
    failed = failed_checks(cal.checks)
    if not failed:
        return ("residual checks passed (none outside its band at a family-wise 90 % level, each of the 11 at "
                "10 %/11, and beyond NIS 5 ± 10 % or lag-1 ± 0.1)")
    what = ", ".join(f"{check} {ch}".strip() for check, ch, _ in failed)
    return (f"residual checks failed: {what} (each of the 11 at 10 %/11, a family-wise 90 % level, and beyond "
            "NIS 5 ± 10 % or lag-1 ± 0.1)")


def advice(base: Config, cal: Calibration) -> list[str]:
    """What to change where a residual check fails or a channel's noise is high."""
    out = []
    for check, channel, value in failed_checks(cal.checks):
        if check == "NIS":
            out.append(f"NIS {value:.2f} outside its band around 5: the residuals are "
                       f"{'larger' if value > 5 else 'smaller'} than the noise σ̂ explains (a load or speed that "
                       "wanders faster than the filters follow, or a pump that was not steady); diagnose a second "
                       "healthy recording with this config and count its false alarms before trusting an alarm")
        elif check == "lag-1":
            why = ("a slow wander the filters do not follow" if value > 0 else
                   "the filters follow more of the noise than the pump's own changes")
            out.append(f"the {channel} residual is not white (lag-1 {value:+.2f}: {why}); expect a false-alarm "
                       "rate off the detectors' target on other recordings and check it on a longer healthy one")
        else:
            out.append(f"the {channel} residual trends (t = {value:+.1f}): the operating point moved during the "
                       "recording (a warm-up?); calibrate on a steady stretch")
    inflation = base.calibration.noise_inflation
    for name, sigma in noisy_channels(cal, inflation):
        out.append(f"{name} noise {100 * sigma:.1f} %: consider `--set calibration.noise_inflation="
                   f"{NOISY_INFLATION:g}` (sensors noisier than about {100 * NOISY_SIGMA:g} % isolate better with a "
                   f"smaller inflation than {inflation:g}; see the calibration study in the docs)")
    return out


def next_steps(base: Config, cal: Calibration, config_path: str) -> list[str]:
    """The next command, the checks' verdict with advice, and what the user must still set."""
    lines = [f"next: `pumpdiag diagnose --config {config_path} --measurements <your recording>` "
             "(add `--method CUSUM` for the detector with the thresholds above)",
             check_verdict(cal), *advice(base, cal)]
    if isinstance(base.prognosis.limit, SeverityLimit) and base.prognosis.limit == SeverityLimit():
        lines.append("still to set: `prognosis.limit`, your failure criterion (the default, severity s = 1, is the "
                     "catalogued fault size, not a failure), e.g. "
                     "`--set 'prognosis.limit={channel: q, relative_change: -0.1}'` for a flow 10 % below nominal")
    return lines
