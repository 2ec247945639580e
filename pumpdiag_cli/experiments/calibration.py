"""Calibration of the model from a healthy recording (SPEC §10). Pure: arrays and config in,
estimates, a calibrated config and residual checks out; a recording that cannot be
calibrated from raises :class:`InputError`.

At one operating point healthy data identify two effective gains, k_q = q/N and
k_p = (p_o − p_i)/M, the operating point x₀ = (N, M, p_i) with p_o, and each channel's noise
σ; not d, R, z, γ and the efficiencies separately. The calibrated config keeps the nominal
geometry and puts the gains into ``pump.volumetric_efficiency`` and
``pump.hydromechanical_efficiency`` (effective factors over the geometric gains), so each
catalogued fault stays the same change of γ, p_o, z or S applied to the calibrated pump.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy import stats

from pumpdiag_cli.config import Config, PlantConfig, PumpConfig, validate
from pumpdiag_cli.diagnosis import model_fit
from pumpdiag_cli.errors import ConfigError, InputError
from pumpdiag_cli.experiments.methods import healthy_thresholds
from pumpdiag_cli.experiments.sensors import sensor_masks, spikes
from pumpdiag_cli.pump.model import effective_gains
from pumpdiag_cli.units import CHANNELS

#: Central interval of every estimate.
LEVEL = 0.90
#: Batches of the batch-means standard errors (robust to the slow wander of a load).
BATCHES = 20
#: Steps the normal filter needs before its residuals enter the checks.
SETTLE_STEPS = 20
#: |t| above which a drift or step of a gain is more than its noise allows.
DRIFT_T = 4.0
STEP_T = 5.0
#: Effective efficiencies (over the configured geometry) a real pump can have: outside,
#: the recording's columns or units, or the config's geometry, are not this pump's.
EFFICIENCY_RANGE = (0.6, 1.05)
#: A gain sample this many robust σ off the ratio line is left out of the gain's estimate.
GAIN_TRIM_Z = 6.0


class Estimate(NamedTuple):
    """A value with its central :data:`LEVEL` interval."""

    value: float
    lo: float
    hi: float


class ResidualChecks(NamedTuple):
    """The calibrated normal filter on the recording, with R at the data's own noise."""

    nis_mean: float                 # mean normalised innovation squared over the checked steps
    nis_band: tuple[float, float]   # its central LEVEL band under the model (χ²₅ / n)
    operational_nis_mean: float     # the same with the configured R (inflated): far below 5 by design
    lag1: np.ndarray                # (5,) lag-1 autocorrelation of each normalised residual
    lag1_band: float                # ± band of a white sequence
    trend_t: np.ndarray             # (5,) t statistic of a linear trend in each normalised residual
    trend_p: np.ndarray             # (5,) its two-sided p-value
    residual: np.ndarray            # (steps, 5) normalised residuals e / √S_cc (NaN where missing)


class Calibration(NamedTuple):
    steps: int                       # complete steps used
    flow_gain: Estimate              # k_q, L/min per r/min
    pressure_gain: Estimate          # k_p, MPa per N·m
    volumetric_efficiency: Estimate  # k_q over the base geometry's (effective η_v)
    hydromechanical_efficiency: Estimate
    operating_point: dict[str, Estimate]   # N, M, p_i, p_o
    sigma: tuple[Estimate, ...]            # relative noise σ of N, M, p_i, p_o, q
    config: Config                         # the calibrated config
    checks: ResidualChecks
    #: each detector's threshold for ``diagnosis.target_arl0`` from the recording (in ``config``)
    detectors: dict | None = None
    excluded: tuple[int, ...] = (0,) * 5   # samples of each channel set aside (spikes, stuck, impossible)


def nis_within(checks: ResidualChecks) -> bool:
    """Whether the calibrated normal filter's mean NIS lies in its χ²₅ band (False for NaN)."""
    return bool(checks.nis_band[0] <= checks.nis_mean <= checks.nis_band[1])


def _t(df: int) -> float:
    return float(stats.t.ppf(0.5 + LEVEL / 2, df))


def _batch_mean(values: np.ndarray) -> Estimate:
    """Mean with a batch-means interval (valid under slow autocorrelation)."""
    n = len(values)
    batches = np.array([b.mean() for b in np.array_split(values, BATCHES)])
    mean = float(values.mean())
    half = _t(BATCHES - 1) * float(batches.std(ddof=1)) / math.sqrt(BATCHES)
    return Estimate(mean, mean - half, mean + half) if n else Estimate(math.nan, math.nan, math.nan)


def _ratio(num: np.ndarray, den: np.ndarray) -> Estimate:
    """Σnum/Σden with a batch-means interval from the linearised residual num − k·den; the
    pairs whose residual lies beyond :data:`GAIN_TRIM_Z` robust σ (1.4826 × MAD) of the
    median ratio's are left out first, so a few outliers do not bias the gain."""
    k0 = float(np.median(num / den))
    e = num - k0 * den
    mad = 1.4826 * float(np.median(np.abs(e - np.median(e))))
    if mad > 0:
        keep = np.abs(e - np.median(e)) <= GAIN_TRIM_Z * mad
        num, den = num[keep], den[keep]
    k = float(num.sum() / den.sum())
    spread = _batch_mean(num - k * den)
    half = (spread.hi - spread.value) / float(den.mean())
    return Estimate(k, k - half, k + half)


def _sigma(y: np.ndarray, complete: np.ndarray) -> Estimate:
    """Relative noise σ of one channel from its first differences (Var Δ = 2σ²), which a slow
    wander barely touches; differences beyond 5 robust σ (a load step) are left out."""
    pair = complete[1:] & complete[:-1]
    d = np.diff(y)[pair]
    robust = np.median(np.abs(d)) / 0.6744897501960817
    d2 = d[np.abs(d) <= 5.0 * robust] ** 2 / 2.0
    var = _batch_mean(d2)
    level = float(np.nanmean(y[complete]))
    root = lambda v: math.sqrt(max(v, 0.0)) / level  # noqa: E731
    return Estimate(root(var.value), root(var.lo), root(var.hi))


def _gain_series(y: np.ndarray) -> dict[str, np.ndarray]:
    n, m, p_i, p_o, q = y.T
    with np.errstate(divide="ignore", invalid="ignore"):   # a zero N or M: an infinite ratio, left out
        return {"q/N": q / n, "(p_o − p_i)/M": (p_o - p_i) / m}


def check_healthy(y: np.ndarray, config: Config, label: str) -> None:
    """Refuse (InputError) a recording whose gains drift or step: not a healthy pump.

    A gain moving by more than ``calibration.max_gain_change`` and by clearly more than its
    noise allows (|t| > 4 for a linear drift, > 5 for a step) is a fault developing, a
    changed pump or a sensor problem, not something to calibrate on.
    """
    limit = config.calibration.max_gain_change
    for name, r in _gain_series(y).items():
        finite = np.isfinite(r) & (r != 0)
        r = r[finite]   # a zero N or M (a dropout) makes its ratio infinite: it carries no gain
        n = len(r)
        if n < 20:
            raise InputError(f"{label}: {name} is finite on {n} steps only: too few to check that the pump is healthy")
        rel = r / r.mean()
        t = np.linspace(0.0, 1.0, n)
        tc = t - t.mean()
        slope = float(tc @ (rel - rel.mean()) / (tc @ tc))
        resid_lin = rel - rel.mean() - slope * tc
        rss_lin = float(resid_lin @ resid_lin)
        se_slope = math.sqrt(rss_lin / (n - 2) / float(tc @ tc))
        # the best single step, on splits that leave a tenth of the file on each side
        c = np.cumsum(rel)
        k = np.arange(max(n // 10, 2), n - max(n // 10, 2))
        before = c[k - 1] / k
        after = (c[-1] - c[k - 1]) / (n - k)
        jump = after - before
        rss_step_all = float(rel @ rel) - k * before**2 - (n - k) * after**2
        best = int(np.argmin(rss_step_all))
        rss_step = float(rss_step_all[best])
        s_step = math.sqrt(rss_step / (n - 2))
        t_step = float(jump[best]) / (s_step * math.sqrt(1.0 / k[best] + 1.0 / (n - k[best])))
        if not all(math.isfinite(v) for v in (slope, se_slope, float(jump[best]), t_step)):
            # a NaN statistic is a failed check, never a pass (NaN > limit is False)
            raise InputError(f"{label}: {name}: the drift and step statistics cannot be computed; "
                             "check the recording for broken or constant channels")
        drifting = not (abs(slope) <= limit or abs(slope) <= DRIFT_T * se_slope)
        stepping = not (abs(jump[best]) <= limit or abs(t_step) <= STEP_T)
        if stepping and (rss_step < rss_lin or not drifting):
            raise InputError(f"{label}: {name} steps by {100 * jump[best]:+.1f} % at step {int(k[best])} of "
                             f"{n}: not a healthy recording (a gain may change by at most "
                             f"{100 * limit:g} %, calibration.max_gain_change); calibrate on data of the healthy pump")
        if drifting:
            raise InputError(f"{label}: {name} drifts by {100 * slope:+.1f} % over the file: not a healthy "
                             f"recording (a gain may change by at most {100 * limit:g} %, "
                             "calibration.max_gain_change); calibrate on data of the healthy pump")


def _calibrated_config(base: Config, k_q: float, k_p: float, x0: dict[str, float],
                       sigma: np.ndarray, label: str, keep_plant: bool = False) -> Config:
    """The base config with the calibrated pump, noise and R. A base whose plant differs
    from its model (or ``keep_plant``) keeps that plant, made explicit, so that it stays the
    same pump when ``pump:`` changes; otherwise the plant stays "= the model"."""
    geo_q, geo_p = effective_gains(_geometric(base.pump))
    sig = lambda v: float(f"{v:.7g}")  # noqa: E731
    data = base.model_dump(mode="json")
    data["pump"].update(speed_rpm=sig(x0["N"]), outlet_pressure_mpa=sig(x0["p_o"]),
                        inlet_pressure_mpa=sig(x0["p_i"]),
                        volumetric_efficiency=sig(k_q / geo_q), hydromechanical_efficiency=sig(k_p / geo_p))
    data["noise"]["relative_sigma"] = [sig(s) for s in sigma]
    data["filter"]["measurement_noise_relative"] = [sig(base.calibration.noise_inflation * s) for s in sigma]
    data["svm"]["residual_window"] = svm_window(sigma, base.calibration.svm_sigma)
    if keep_plant or base.plant != PlantConfig():
        plant = base.plant.model_dump(mode="json")
        plant["pump"] = base.plant_pump.model_dump(mode="json")
        plant["relative_sigma"] = base.plant_sigma if isinstance(base.plant_sigma, float) else list(base.plant_sigma)
        data["plant"] = plant
    try:
        return validate(data, "the calibrated config")
    except ConfigError as exc:
        raise InputError(f"{label}: the recording does not fit the base config's pump: {exc}") from None


def carried_uncertainty(how: str, k_q: Estimate, k_p: Estimate, x0: dict[str, Estimate],
                        sigma: tuple[Estimate, ...]) -> list[float] | None:
    """The calibration's uncertainty as the severity filter's ``prognosis.model_uncertainty``
    (relative sd per channel N, M, p_i, p_o, q), or None (``how`` = none).

    ``gains``: q = k_q N and p_o = k_p M + p_i are predicted with the estimated gains, whose
    errors are systematic: sd(k_q)/k_q on q, sd(k_p) M/p_o on p_o (sd = the 90 % half-width
    over its t quantile); N, M and p_i are the state the filter estimates (0).
    ``noise``: σ̂'s own uncertainty, as √(σ̂_hi² − σ̂²), so that R uses the upper bound."""
    if how == "none":
        return None
    sig = lambda v: float(f"{v:.4g}")  # noqa: E731
    if how == "noise":
        return [sig(math.sqrt(max(s.hi ** 2 - s.value ** 2, 0.0))) for s in sigma]
    t = _t(BATCHES - 1)
    sd_q = (k_q.hi - k_q.value) / t / k_q.value
    sd_p = (k_p.hi - k_p.value) / t * x0["M"].value / x0["p_o"].value
    return [0.0, 0.0, 0.0, sig(sd_p), sig(sd_q)]


def svm_window(sigma: np.ndarray, target: float) -> int:
    """Steps the SVM averages its residual over so that its noisiest channel's noise is
    about ``target``: (max σ / target)², rounded, at least 1 (1 at the paper's 1 %)."""
    return int(min(max(round((float(np.max(sigma)) / target) ** 2), 1), 100))


def _geometric(pump: PumpConfig) -> PumpConfig:
    return pump.model_copy(update={"volumetric_efficiency": 1.0, "hydromechanical_efficiency": 1.0})


def residual_checks(config: Config, y: np.ndarray) -> ResidualChecks:
    """The calibrated normal filter on ``y`` (steps, 5): NIS against χ²₅, each normalised
    residual's lag-1 autocorrelation and linear trend. Run with R at the data's own noise σ
    (the configured R is inflated on purpose, so its NIS is far below 5 by design)."""
    from pumpdiag_cli.filters.bank import filter_tuning
    from pumpdiag_cli.filters.fastbank import run_fast_bank
    from pumpdiag_cli.pump.model import measurement_model

    white, resid, _ = model_fit.data_noise_innovations(config, y[None])   # the model-fit check's filter
    model = measurement_model(np.zeros((1, 4)), config.pump)
    operational = run_fast_bank(y[None], model, filter_tuning(config), innovations=True)
    w = white[0, SETTLE_STEPS:]
    ok = ~np.isnan(y[SETTLE_STEPS:]).any(axis=1)
    nis = (w[ok] ** 2).sum(axis=1)
    z = float(stats.norm.ppf(0.5 + LEVEL / 2))
    band = tuple(float(b) for b in model_fit.nis_band(len(nis), 5, LEVEL))
    op = (operational.white_normal[0, SETTLE_STEPS:][ok] ** 2).sum(axis=1)
    resid = resid[0]
    r = resid[SETTLE_STEPS:][ok]
    rc = r - r.mean(axis=0)
    lag1 = (rc[1:] * rc[:-1]).sum(axis=0) / (rc * rc).sum(axis=0)
    t = np.arange(len(r), dtype=float)
    tc = t - t.mean()
    slope = tc @ rc / (tc @ tc)
    res = rc - np.outer(tc, slope)
    se = np.sqrt((res * res).sum(axis=0) / (len(r) - 2) / (tc @ tc))
    trend_t = slope / se
    trend_p = 2.0 * stats.t.sf(np.abs(trend_t), len(r) - 2)
    return ResidualChecks(float(nis.mean()), band, float(op.mean()), lag1, z / math.sqrt(len(r)),
                          trend_t, trend_p, resid)


def calibrate(base: Config, y: np.ndarray, label: str = "the recording", keep_plant: bool = False) -> Calibration:
    """Estimate the effective gains, the operating point and each channel's noise σ from a
    healthy recording ``y`` (steps, 5; NaN = missing), with 90 % intervals, and the config
    that follows: the gains as effective efficiencies, x₀, ``noise.relative_sigma`` = σ̂
    (what the SVM trains on) and the filters' R = ``calibration.noise_inflation`` × σ̂.
    ``keep_plant``: the calibrated config's plant is the base's plant, always (a simulation
    study calibrating on a plant it then diagnoses)."""
    y = np.array(y, dtype=float)
    # samples no working sensor gives, and single-sample spikes, are set aside before estimating
    damaged = sensor_masks(y, np.zeros(len(y), dtype=np.intp), None, base.diagnosis.stuck_steps).any | spikes(y)
    excluded = tuple(int(v) for v in damaged.sum(axis=0))
    y[damaged] = np.nan
    complete = ~np.isnan(y).any(axis=1)
    n = int(complete.sum())
    need = base.calibration.min_steps
    if n < need:
        extra = f" ({len(y) - n} of its {len(y)} steps miss a channel" if n < len(y) else ""
        if extra and sum(excluded):
            extra += (f"; {sum(excluded)} samples set aside as spikes, stuck or impossible: "
                      + ", ".join(f"{c} {e}" for c, e in zip(CHANNELS, excluded) if e))
        extra += ")" if extra else ""
        raise InputError(f"{label}: {n} complete steps{extra}, fewer than the {need} calibration needs "
                         "(calibration.min_steps)")
    yc = y[complete]
    check_healthy(yc, base, label)
    n_, m_, p_i, p_o, q = yc.T
    k_q = _ratio(q, n_)
    k_p = _ratio(p_o - p_i, m_)
    x0 = {name: _batch_mean(yc[:, c]) for c, name in enumerate(CHANNELS[:4])}
    sigma = tuple(_sigma(y[:, c], complete) for c in range(5))
    config = _calibrated_config(base, k_q.value, k_p.value, {k: v.value for k, v in x0.items()},
                                np.array([s.value for s in sigma]), label, keep_plant)
    fits = healthy_thresholds(config, y, SETTLE_STEPS)
    data = config.model_dump(mode="json")
    for method, fit in fits.items():
        data["diagnosis"]["detectors"][method.lower().replace("-", "_")]["threshold"] = float(f"{fit.threshold:.6g}")
    data["prognosis"]["model_uncertainty"] = carried_uncertainty(base.calibration.carry_uncertainty, k_q, k_p, x0,
                                                                 sigma)
    config = validate(data, "the calibrated config")
    geo_q, geo_p = effective_gains(_geometric(base.pump))
    per = lambda e, g: Estimate(e.value / g, e.lo / g, e.hi / g)  # noqa: E731
    eta_v, eta_hm = per(k_q, geo_q), per(k_p, geo_p)
    _check_efficiencies(eta_v.value, eta_hm.value, label)
    return Calibration(n, k_q, k_p, eta_v, eta_hm, x0, sigma, config, residual_checks(config, y), detectors=fits,
                       excluded=excluded)


#: Sensors noisier than this (relative σ̂) are better calibrated with a smaller inflation
#: (docs/studies/calibration.md: for sensors noisier than about 2 %, noise_inflation=3).
NOISY_SIGMA = 0.02
NOISY_INFLATION = 3.0


#: Practical tolerances of the overall verdict: even on data of the model itself the
#: filters' random-walk Q (the pump's state is steady) takes the NIS a few per cent below 5
#: and the lag-1 autocorrelations to about −0.05 (measured: 4.77–4.81 and −0.07…−0.01 over
#: 3,000 steps), which a long recording shows as significant.
NIS_TOLERANCE = 0.10
LAG1_TOLERANCE = 0.10


def failed_checks(checks: ResidualChecks) -> list[tuple[str, str, float]]:
    """The residual checks that fail the overall verdict: each of the 11 checks (NIS, 5
    lag-1, 5 trends) outside its band at 10 %/11 (Bonferroni: a family-wise 90 % level, so
    a model that fits passes all of them 9 times in 10, although a check or two is outside
    its own 90 % band about as often as not), and for the NIS and lag-1 also beyond
    :data:`NIS_TOLERANCE` (relative) and :data:`LAG1_TOLERANCE`. Returns (check, channel or
    "", value) of each failure: "NIS", "lag-1", "trend"."""
    alpha = (1 - LEVEL) / 11
    z90, zc = float(stats.norm.ppf(0.5 + LEVEL / 2)), float(stats.norm.ppf(1 - alpha / 2))
    out: list[tuple[str, str, float]] = []
    nis_sd = (checks.nis_band[1] - checks.nis_band[0]) / 2 / z90
    if abs(checks.nis_mean - 5.0) > max(zc * nis_sd, 5.0 * NIS_TOLERANCE):
        out.append(("NIS", "", checks.nis_mean))
    lag_sd = checks.lag1_band / z90
    for c, name in enumerate(CHANNELS):
        if abs(checks.lag1[c]) > max(zc * lag_sd, LAG1_TOLERANCE):
            out.append(("lag-1", name, float(checks.lag1[c])))
    for c, name in enumerate(CHANNELS):
        if checks.trend_p[c] < alpha:
            out.append(("trend", name, float(checks.trend_t[c])))
    return out


def noisy_channels(cal: Calibration, inflation: float) -> list[tuple[str, float]]:
    """(channel, σ̂) of the channels noisier than :data:`NOISY_SIGMA` while the inflation is
    above :data:`NOISY_INFLATION` (the docs' advice applies)."""
    if inflation <= NOISY_INFLATION:
        return []
    return [(name, e.value) for name, e in zip(CHANNELS, cal.sigma) if e.value > NOISY_SIGMA]


def _check_efficiencies(eta_v: float, eta_hm: float, label: str) -> None:
    """Refuse effective efficiencies no real pump has over the configured geometry."""
    lo, hi = EFFICIENCY_RANGE
    bad = [(name, v) for name, v in (("volumetric", eta_v), ("hydromechanical", eta_hm)) if not lo < v <= hi]
    if not bad:
        return
    shown = ", ".join(f"{name} efficiency {v:.3g}" for name, v in bad)
    raise InputError(f"{label}: an effective {shown} over the config's geometry, outside "
                     f"({lo:g}, {hi:g}] that a real pump has: are two columns swapped (does the header name M and "
                     "q the wrong way round?), is a channel in another unit (pass --units, e.g. q=gpm), or is "
                     "the config's pump geometry not this pump's?")
