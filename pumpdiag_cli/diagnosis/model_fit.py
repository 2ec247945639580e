"""Does the normal model fit this pump? The check behind every verdict (and calibration's
residual checks). Pure: arrays and config in, arrays out, vectorised over runs.

The normal model's filter is run with R at the noise the config says the data have
(``noise.relative_sigma``; the filters' own R is inflated on purpose, so its NIS is far
below n_y by design). While the model is right and that noise is the data's, the whitened
innovations are N(0, I): the NIS wᵀw is χ² with n_y = 5 degrees of freedom, and each
channel's normalised residual e / √S_cc has mean 0. A pump that differs from the model
(geometry, efficiencies, noise) shows as a NIS mean well above 5 and as a channel whose
residual sits off zero by several σ.

The statistics are taken over the steps where the run looks healthy: from step
:data:`SETTLE_STEPS` (the filter settling) for at most :data:`FIT_STEPS` steps, before a
known onset, the steps without an alarm. An alarm on from the run's first steps (most of
them up to :data:`EARLY_ALARM_STEPS`) is itself evidence of a bad fit: the run then fails,
judged on all its first steps, alarm or not.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.special import ndtri

from pumpdiag_cli.config import Config
from pumpdiag_cli.units import CHANNELS

#: Steps the normal filter needs before its residuals enter the check.
SETTLE_STEPS = 20
#: Healthy steps the check uses at most (from SETTLE_STEPS on).
FIT_STEPS = 100
#: Fewer healthy steps than this before the first alarm: the alarm came too early to be a
#: fault developing on a pump the model fits.
EARLY_ALARM_STEPS = SETTLE_STEPS + 20
#: Steps without an alarm the check needs to leave the alarmed ones out.
MIN_STEPS = 20
#: Level of the NIS band: a run whose NIS mean is above the band's upper end fails.
LEVEL = 0.999
#: The NIS mean may exceed n_y by this factor before a run fails, however many steps it
#: has: residual autocorrelation (a wandering load, the filter's own lag) widens the band
#: beyond χ²'s, and a NIS mean of 1.25·n_y is a small misfit (an offset of ≈ 1.1 σ on one
#: channel); the mismatched pumps of the acceptance study sit at 10–50.
NIS_TOLERANCE = 1.25
#: A channel whose mean normalised residual is further than this from 0 (in its σ) fails.
OFFSET_SIGMA = 1.5


class ModelFit(NamedTuple):
    """The check of each run (runs,), channels on the last axis where there are some."""

    ok: np.ndarray             # bool: the model fits
    statistic: np.ndarray      # NIS mean over the checked steps (NaN: no step to check)
    expected: float            # its mean under the model, n_y
    limit: np.ndarray          # the largest NIS mean that passes (for that many steps)
    steps: np.ndarray          # steps checked
    offset_sigma: np.ndarray   # (runs, 5) each channel's mean normalised residual
    offset: np.ndarray         # (runs, 5) each channel's mean residual, relative to nominal
    worst_channel: np.ndarray  # index of the channel furthest off (in σ)
    early_alarm: np.ndarray    # bool: an alarm was on within EARLY_ALARM_STEPS


def nis_band(steps: np.ndarray | int, n_y: int = 5, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """The central ``level`` band of the mean of ``steps`` independent χ²(n_y) values
    (the normal approximation n_y ± z·√(2 n_y / steps))."""
    z = float(ndtri(0.5 + level / 2))   # the normal quantile (scipy.stats' own, without importing it)
    half = z * np.sqrt(2.0 * n_y / np.maximum(np.asarray(steps, dtype=float), 1.0))
    return n_y - half, n_y + half


def data_noise_innovations(config: Config, y: np.ndarray,
                           dt: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The normal model's filter on ``y`` (runs, steps, 5) with R at ``noise.relative_sigma``
    (and Δt · Q with a time column's ``dt`` (runs, steps), as the bank): whitened innovations
    w, normalised residuals e / √S_cc and residuals relative to the nominal measurement, each
    (runs, steps, 5); NaN where a channel is missing."""
    from pumpdiag_cli.filters.bank import filter_tuning
    from pumpdiag_cli.filters.fastbank import run_fast_bank
    from pumpdiag_cli.pump.model import measurement_model, nominal_measurement

    sigma = np.asarray(config.noise.relative_sigma, dtype=float) * np.ones(len(CHANNELS))
    at_noise = config.model_copy(update={"filter": config.filter.model_copy(
        update={"measurement_noise_relative": tuple(float(s) for s in sigma)})})
    run = run_fast_bank(np.asarray(y, dtype=float), measurement_model(np.zeros((1, 4)), config.pump),
                        filter_tuning(at_noise), innovations=True, dt=dt)
    absent = np.isnan(y)
    z = np.where(absent, np.nan, run.residual_normal / run.sd_normal)
    rel = np.where(absent, np.nan, run.residual_normal / nominal_measurement(config.pump))
    white = np.where(absent.any(axis=-1, keepdims=True), np.nan, run.white_normal)
    return white, z, rel


def healthy_steps(alarmed: np.ndarray, onset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which steps of each run (runs, steps) the check uses, and whether the run's alarm
    was on from its first steps (runs,). ``alarmed`` (runs, steps): the verdict's alarm is
    on (its held state is not normal); ``onset`` (runs,) a known fault's first step (≤ 0 or
    None: unknown).

    The window is steps SETTLE_STEPS … SETTLE_STEPS + FIT_STEPS − 1, before a known onset;
    of it, the steps without an alarm (a brief false alarm does not end it). An alarm on
    for at least half of the window's first EARLY_ALARM_STEPS − SETTLE_STEPS steps is "on
    from the first steps"; then, or with fewer than MIN_STEPS steps without one, the run
    is judged on the whole window, alarm or not."""
    alarmed = np.asarray(alarmed, dtype=bool)
    runs, steps = alarmed.shape
    onset = np.full(runs, steps) if onset is None else np.where(np.asarray(onset) > 0, onset, steps)
    end = np.minimum(SETTLE_STEPS + FIT_STEPS, onset)
    k = np.arange(steps)
    window = (k >= SETTLE_STEPS) & (k < end[:, None])
    first = window & (k < EARLY_ALARM_STEPS)
    early = (alarmed & first).sum(axis=-1) * 2 >= np.maximum(first.sum(axis=-1), 1)
    early &= first.any(axis=-1)
    quiet = window & ~alarmed
    enough = quiet.sum(axis=-1) >= MIN_STEPS
    return np.where((enough & ~early)[:, None], quiet, window), early


def model_fit(white: np.ndarray, z: np.ndarray, rel: np.ndarray, use: np.ndarray,
              early_alarm: np.ndarray) -> ModelFit:
    """The check of each run from :func:`data_noise_innovations`' arrays over the steps
    ``use`` (runs, steps) (see :func:`healthy_steps`)."""
    n_y = white.shape[-1]
    nis = (white ** 2).sum(axis=-1)
    ok_step = use & ~np.isnan(nis)
    steps = ok_step.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        statistic = np.where(ok_step, nis, 0.0).sum(axis=-1) / steps
        per_channel = use[..., None] & ~np.isnan(z)
        count = per_channel.sum(axis=-2)
        offset_sigma = np.where(per_channel, z, 0.0).sum(axis=-2) / count
        offset = np.where(per_channel, rel, 0.0).sum(axis=-2) / count
    limit = np.maximum(nis_band(steps, n_y)[1], NIS_TOLERANCE * n_y)
    worst = np.argmax(np.nan_to_num(np.abs(offset_sigma), nan=-1.0), axis=-1)
    far = np.nan_to_num(np.abs(offset_sigma), nan=0.0).max(axis=-1) > OFFSET_SIGMA
    ok = (steps > 0) & ~(statistic > limit) & ~far & ~np.asarray(early_alarm)
    return ModelFit(ok, np.where(steps > 0, statistic, np.nan), float(n_y), limit, steps, offset_sigma,
                    offset, worst, np.asarray(early_alarm))


def check_runs(config: Config, y: np.ndarray, alarmed: np.ndarray, onset: np.ndarray | None = None,
               dt: np.ndarray | None = None) -> ModelFit:
    """:func:`model_fit` of runs ``y`` (runs, steps, 5) whose verdict's alarm is on at
    ``alarmed`` (runs, steps), with known onsets ``onset`` (runs,) where there are some, and
    a time column's ``dt`` (runs, steps) where there is one."""
    use, early = healthy_steps(alarmed, onset)
    return model_fit(*data_noise_innovations(config, y, dt), use, early)


def summary_text(fit: ModelFit, i: int) -> str:
    """A short reason for run ``i``: "NIS 38 ≫ 5" or "q off by −7 % (−6.9 σ)"."""
    if fit.steps[i] == 0:
        return "no healthy step to check"
    c = int(fit.worst_channel[i])
    nis = f"NIS {_g(fit.statistic[i])}"
    nis += " ≫ 5" if fit.statistic[i] > fit.limit[i] else f", expected ≤ {fit.limit[i]:.1f}"
    channel = f"{CHANNELS[c]} off by {100 * fit.offset[i, c]:+.1f} % ({fit.offset_sigma[i, c]:+.1f} σ)"
    text = f"{nis}; {channel}"
    return text + ("; an alarm in the first steps" if fit.early_alarm[i] else "")


def _g(value: float) -> str:
    return "nan" if not math.isfinite(value) else f"{value:.2g}" if value >= 10 else f"{value:.1f}"
