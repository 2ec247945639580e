"""The detectors' thresholds from a healthy recording (diagnosis/detector_thresholds.py):
the synthetic-series thresholds against closed forms and against long direct simulations
of a known input, and their determinism."""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter
from scipy.stats import chi2

from pumpdiag_cli.diagnosis import detector_thresholds as dt
from pumpdiag_cli.diagnosis import detectors as det

ARL0 = 200.0          # a small ARL₀ keeps the synthetic series (250 × ARL₀ steps) short
DRIFT = 0.5


def _direct_rate(x: np.ndarray, h: float) -> float:
    """Alarmed steps per step of the two-sided CUSUM at h on x (seeds, steps, channels)."""
    alarms, _ = det.cusum(det.two_sided_charts(x), DRIFT, np.array([h]))
    return float(alarms.mean())


def _ar1(rng: np.random.Generator, phi: float, shape: tuple[int, int, int]) -> np.ndarray:
    """A stationary Gaussian AR(1) of unit variance along axis 1, (seeds, steps, channels)."""
    e = rng.standard_normal(shape) * np.sqrt(1 - phi * phi)
    e[:, 0] = rng.standard_normal((shape[0], shape[2]))          # start in the stationary law
    return lfilter([1.0], [1.0, -phi], e, axis=1, zi=np.zeros((shape[0], 1, shape[2])))[0]


def test_cusum_threshold_for_white_gaussian_input_is_siegmunds():
    # i.i.d. N(0, 1) residuals: the threshold is Siegmund's, 10 charts' rates added
    rng = np.random.default_rng(np.random.SeedSequence(24, spawn_key=(1,)))
    fit = dt.cusum_fit(rng.standard_normal((2000, 5)), DRIFT, ARL0)
    siegmund = dt.nominal("CUSUM", ARL0, drift=DRIFT)
    assert abs(fit.threshold / siegmund - 1) < 0.08, (fit.threshold, siegmund)
    assert "synthetic healthy steps" in fit.how and "AR(" in fit.how
    # and a long direct simulation of the white input alarms on 1/ARL₀ of its steps there
    rate = _direct_rate(rng.standard_normal((50, 4000, 5)), fit.threshold)
    assert 0.75 < rate * ARL0 < 1.33, rate * ARL0


def test_cusum_threshold_follows_serial_correlation_of_an_ar1_input():
    # AR(1) residuals, φ = 0.6: a direct simulation of the same process alarms on 1/ARL₀ of
    # its steps at the fitted h, where Siegmund's i.i.d. threshold alarms several times as often
    phi = 0.6
    rng = np.random.default_rng(np.random.SeedSequence(24, spawn_key=(2,)))
    fit = dt.cusum_fit(_ar1(rng, phi, (1, 3000, 5))[0], DRIFT, ARL0)
    long = _ar1(rng, phi, (50, 4000, 5))
    ratio = _direct_rate(long, fit.threshold) * ARL0
    assert 0.6 < ratio < 1.67, ratio
    assert _direct_rate(long, dt.nominal("CUSUM", ARL0, drift=DRIFT)) * ARL0 > 4
    assert fit.threshold > 1.5 * dt.nominal("CUSUM", ARL0, drift=DRIFT)


def test_cusum_threshold_on_short_recordings_of_a_slow_wander():
    # half the variance a slow AR(1) (φ = 0.97, like a load wander the filter half follows),
    # 2,000-step recordings at ARL₀ = 1,000, few alarms to extrapolate run lengths from (the
    # run-length line this replaced gave 1.7–1.8× the target on these three, geometric mean
    # 1.77); by a long direct simulation of the process, the synthetic series' threshold is
    # within 2× on each and within 1.5× on their geometric mean
    def wander(rng, shape):
        return np.sqrt(0.5) * _ar1(rng, 0.97, shape) + np.sqrt(0.5) * rng.standard_normal(shape)

    long = wander(np.random.default_rng(np.random.SeedSequence(24, spawn_key=(8,))), (50, 5000, 5))
    ratios = []
    for k in range(3):
        x = wander(np.random.default_rng(np.random.SeedSequence(24, spawn_key=(9, k))), (1, 2000, 5))[0]
        ratios.append(_direct_rate(long, dt.cusum_fit(x, DRIFT, 1000.0).threshold) * 1000)
    assert all(0.5 < r < 2 for r in ratios), ratios
    assert 0.67 < float(np.exp(np.mean(np.log(ratios)))) < 1.5, ratios


def test_chi2_threshold_for_white_gaussian_input_is_the_chi2_quantile():
    rng = np.random.default_rng(np.random.SeedSequence(24, spawn_key=(3,)))
    window = 5
    fit = dt.chi2_fit(rng.standard_normal((2000, 5)), window, ARL0)
    exact = float(chi2.isf(1 / ARL0, 5 * window))
    assert abs(fit.threshold / exact - 1) < 0.06, (fit.threshold, exact)


def test_chi2_threshold_follows_serial_correlation_of_an_ar1_input():
    phi, window = 0.6, 5
    rng = np.random.default_rng(np.random.SeedSequence(24, spawn_key=(4,)))
    fit = dt.chi2_fit(_ar1(rng, phi, (1, 3000, 5))[0], window, ARL0)
    long = _ar1(rng, phi, (20, 10000, 5))
    stat, _ = det.window_sum(det.nis(long), window)
    ratio = float(np.mean(stat[:, window:] > fit.threshold)) * ARL0
    assert 0.5 < ratio < 2, ratio


def test_thresholds_are_deterministic_for_the_same_recording():
    rng = np.random.default_rng(np.random.SeedSequence(24, spawn_key=(5,)))
    x = _ar1(rng, 0.5, (1, 1000, 5))[0]
    assert dt.cusum_fit(x, DRIFT, ARL0) == dt.cusum_fit(x.copy(), DRIFT, ARL0)
    assert dt.chi2_fit(x, 5, ARL0) == dt.chi2_fit(x.copy(), 5, ARL0)


def test_yule_walker_recovers_a_known_ar2():
    a1, a2 = 0.5, 0.3
    rng = np.random.default_rng(np.random.SeedSequence(24, spawn_key=(6,)))
    x = lfilter([1.0], [1.0, -a1, -a2], rng.standard_normal(40000))[1000:]
    model = dt.healthy_model(x[:, None])
    assert len(model.coefs[0]) >= 2
    np.testing.assert_allclose(model.coefs[0][:2], [a1, a2], atol=0.03)
    np.testing.assert_allclose(model.coefs[0][2:], 0.0, atol=0.03)


def test_a_short_recording_falls_back_to_siegmund():
    rng = np.random.default_rng(np.random.SeedSequence(24, spawn_key=(7,)))
    fit = dt.cusum_fit(rng.standard_normal((dt.MIN_FIT_STEPS - 1, 5)), DRIFT, ARL0)
    assert fit.how.startswith("Siegmund's ARL")
    assert abs(fit.threshold / dt.nominal("CUSUM", ARL0, drift=DRIFT) - 1) < 0.15
