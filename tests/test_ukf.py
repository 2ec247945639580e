"""The unscented filter against the closed-form Kalman filter, and the fast bank against
both. On a linear-Gaussian model the unscented transform is exact, so the UKF must equal
the Kalman filter to rounding."""

import numpy as np
import pytest
from helpers import pump_as_linear
from scipy.stats import multivariate_normal

from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import NumericalError
from pumpdiag_cli.experiments.pipeline import single_model_set
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.filters.bank import Tuning, filter_tuning, run_bank
from pumpdiag_cli.filters.fastbank import run_fast_bank
from pumpdiag_cli.filters.ukf import sigma_points, ukf_step, unscented_weights
from pumpdiag_cli.pump.model import measurement_model


def kalman_filter(x, P, ys, H, b, Q, R):
    """Textbook KF for x_k = x_{k-1} + w, y = H x + b + v, Joseph-form covariance."""
    out = []
    n = len(x)
    for y in ys:
        P = P + Q
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        e = y - (H @ x + b)
        x = x + K @ e
        A = np.eye(n) - K @ H
        P = A @ P @ A.T + K @ R @ K.T
        out.append((x, P, e, S, multivariate_normal(mean=np.zeros(len(y)), cov=S).logpdf(e)))
    return out


def random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + n * np.eye(n))


@pytest.fixture
def linear_models():
    rng = np.random.default_rng(7)
    n_models, n, m, steps = 4, 3, 5, 25
    H = rng.normal(size=(n_models, m, n))
    b = rng.normal(size=(n_models, m))
    Q = random_spd(rng, n, 0.05)           # full, non-diagonal process noise
    R = random_spd(rng, m, 0.2)
    P0 = random_spd(rng, n)
    x0 = rng.normal(size=n)
    ys = rng.normal(size=(steps, m)) * 3.0
    return H, b, Q, R, P0, x0, ys


@pytest.mark.parametrize("alpha,beta,kappa", [(1.0, 2.0, 0.0), (0.5, 2.0, 1.0), (1e-2, 2.0, 0.0)])
def test_ukf_equals_kalman_filter_on_linear_gaussian_models(linear_models, alpha, beta, kappa):
    H, b, Q, R, P0, x0, ys = linear_models
    n_models = len(H)
    w = unscented_weights(3, alpha, beta, kappa)
    x = np.broadcast_to(x0, (n_models, 3)).copy()
    P = np.broadcast_to(P0, (n_models, 3, 3)).copy()

    def h(chi):  # (models, 2n+1, 3) → (models, 2n+1, 5)
        return np.einsum("kmn,kin->kim", H, chi) + b[:, None, :]

    ukf = []
    for y in ys:
        res = ukf_step(x, P, y[None, :], Q, R, w, h)
        x, P = res.x, res.P
        ukf.append(res)
    for i in range(n_models):
        kf = kalman_filter(x0, P0, ys, H[i], b[i], Q, R)
        for step, (res, (kx, kP, ke, kS, kll)) in enumerate(zip(ukf, kf)):
            np.testing.assert_allclose(res.x[i], kx, rtol=1e-9, atol=1e-9, err_msg=f"model {i} step {step}")
            np.testing.assert_allclose(res.P[i], kP, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(res.residual[i], ke, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(res.S[i], kS, rtol=1e-9)
            np.testing.assert_allclose(res.loglik[i], kll, rtol=1e-10)


@pytest.mark.parametrize("alpha,beta,kappa", [(1.0, 2.0, 0.0), (0.3, 2.0, 2.0)])
def test_sigma_points_reproduce_mean_and_covariance(alpha, beta, kappa):
    rng = np.random.default_rng(3)
    x = rng.normal(size=(6, 3))
    P = np.stack([random_spd(rng, 3) for _ in range(6)])
    w = unscented_weights(3, alpha, beta, kappa)
    chi, jitter = sigma_points(x, P, w)
    assert chi.shape == (6, 7, 3) and jitter == 0
    mean = np.einsum("i,kin->kn", w.wm, chi)
    d = chi - mean[:, None, :]
    # the covariance weights differ from the mean weights only at the centre, where d = 0
    cov = np.einsum("i,kia,kib->kab", w.wc, d, d)
    np.testing.assert_allclose(mean, x, atol=1e-12)
    np.testing.assert_allclose(cov, P, rtol=1e-12)
    assert np.isclose(w.wm.sum(), 1.0)


def test_bank_on_the_pump_equals_kalman_filter():
    """Independent check of both banks on the real measurement model (exactly affine)."""
    config = Config()
    ms = single_model_set(config)
    y = simulate(config, single_fault(config, "S3"), [0, 1])[:, :120]
    tuning = filter_tuning(config)
    fast = run_fast_bank(y, measurement_model(ms.thetas, config.pump), tuning, keep_all=True)
    ref = run_bank(config, y, ms.thetas)
    H, b = pump_as_linear(config, ms.thetas)
    for seed in range(2):
        for i in range(ms.size):
            kf = kalman_filter(tuning.x0, tuning.P0, y[seed], H[i], b[i], tuning.Q, tuning.R)
            e = np.array([r[2] for r in kf])
            S = np.array([r[3] for r in kf])
            ll = np.array([r[4] for r in kf])
            sd = np.sqrt(np.diagonal(S, axis1=-2, axis2=-1))
            for run in (fast, ref):
                assert relative_to_scale(run.residual[seed, :, i], e, sd) < 1e-7
                assert relative_to_scale(run.S[seed, :, i], S, sd[:, :, None] * sd[:, None, :]) < 1e-9
                np.testing.assert_allclose(run.loglik[seed, :, i], ll, rtol=1e-8)


def relative_to_scale(a, b, scale):
    return np.max(np.abs(a - b) / scale)


def test_fast_bank_equals_reference_bank_to_1e9():
    config = Config()
    ms = single_model_set(config)
    y = simulate(config, single_fault(config, "S4"), [0, 1, 2])
    y[1, 40, 3] = np.nan      # one channel missing
    y[2, 41, :] = np.nan      # a whole step missing
    ref = run_bank(config, y, ms.thetas)
    fast = run_fast_bank(y, measurement_model(ms.thetas, config.pump), filter_tuning(config), keep_all=True)
    e_scale = np.sqrt(np.diagonal(ref.S, axis1=-2, axis2=-1))
    assert relative_to_scale(fast.residual, ref.residual, e_scale) < 1e-9
    s_scale = e_scale[..., :, None] * e_scale[..., None, :]
    assert relative_to_scale(fast.S, ref.S, s_scale) < 1e-9
    np.testing.assert_allclose(fast.loglik, ref.loglik, rtol=1e-9)
    np.testing.assert_array_equal(fast.residual_normal, fast.residual[:, :, 0])
    assert fast.missing_steps == 2


def test_prediction_only_step_keeps_the_prior_and_adds_q():
    rng = np.random.default_rng(11)
    x = rng.normal(size=(2, 3))
    P = np.stack([random_spd(rng, 3) for _ in range(2)])
    Q = random_spd(rng, 3, 0.1)
    R = random_spd(rng, 5)
    w = unscented_weights(3, 1.0, 2.0, 0.0)
    H = rng.normal(size=(5, 3))
    res = ukf_step(x, P, np.zeros((2, 5)), Q, R, w, lambda chi: chi @ H.T, np.zeros((2, 5), dtype=bool))
    np.testing.assert_allclose(res.x, x, atol=0)
    np.testing.assert_allclose(res.P, P + Q, rtol=1e-12)
    np.testing.assert_array_equal(res.loglik, 0.0)


def test_partial_update_equals_filter_on_the_channels_present():
    """Missing channels: the update is the KF on the sub-model of the channels present."""
    rng = np.random.default_rng(5)
    x, P, Q = rng.normal(size=3), random_spd(rng, 3), random_spd(rng, 3, 0.1)
    R = random_spd(rng, 5)
    H = rng.normal(size=(5, 3))
    y = rng.normal(size=5)
    present = np.array([True, False, True, True, False])
    res = ukf_step(x, P, np.where(present, y, 0.0), Q, R, unscented_weights(3, 1, 2, 0), lambda c: c @ H.T, present)
    (kx, kP, ke, kS, kll), = kalman_filter(x, P, [y[present]], H[present], np.zeros(3), Q, R[np.ix_(present, present)])
    np.testing.assert_allclose(res.x, kx, rtol=1e-10)
    np.testing.assert_allclose(res.P, kP, rtol=1e-9)
    np.testing.assert_allclose(res.loglik, kll, rtol=1e-10)
    np.testing.assert_array_equal(res.residual[~present], 0.0)


def test_fast_bank_prediction_only_and_tuning_with_full_covariances():
    """The fast bank with full (non-diagonal) Q and R, against the KF, across a gap."""
    rng = np.random.default_rng(2)
    config = Config()
    ms = single_model_set(config)
    base = filter_tuning(config)
    D = np.sqrt(np.diag(base.Q))
    C = random_spd(rng, 3)
    C = C / np.sqrt(np.outer(np.diag(C), np.diag(C)))       # a correlation matrix
    Q = 0.5 * np.outer(D, D) * C + 0.5 * base.Q
    tuning = Tuning(base.x0, base.P0, Q, base.R, base.weights)
    y = simulate(config, single_fault(config, "S2"), [0])[:, :60].copy()
    y[0, 30] = np.nan
    fast = run_fast_bank(y, measurement_model(ms.thetas, config.pump), tuning, keep_all=True)
    H, b = pump_as_linear(config, ms.thetas)
    i = 2
    kf_a = kalman_filter(tuning.x0, tuning.P0, y[0, :30], H[i], b[i], Q, tuning.R)
    x30, P30 = kf_a[-1][0], kf_a[-1][1] + Q          # the gap: prediction only
    kf_b = kalman_filter(x30, P30, y[0, 31:], H[i], b[i], Q, tuning.R)
    ll = np.array([r[4] for r in kf_a] + [0.0] + [r[4] for r in kf_b])
    np.testing.assert_allclose(fast.loglik[0, :, i], ll, rtol=1e-8, atol=1e-12)


def test_shared_covariance_bank_equals_the_general_bank():
    config = Config()
    ms = single_model_set(config)
    y = simulate(config, single_fault(config, "S1"), range(6))
    models = measurement_model(ms.thetas, config.pump)
    general = run_fast_bank(y, models, filter_tuning(config), shared=False)
    shared = run_fast_bank(y, models, filter_tuning(config), shared=True)
    ref = run_bank(config, y, ms.thetas)
    scale = np.sqrt(np.diagonal(ref.S[:, :, 0], axis1=-2, axis2=-1))
    assert relative_to_scale(shared.residual_normal, general.residual_normal, scale) < 1e-9
    np.testing.assert_allclose(shared.loglik, general.loglik, rtol=1e-9)
    np.testing.assert_allclose(shared.loglik, ref.loglik, rtol=1e-9)
    # the default takes the shared path only when it applies: with a channel missing it
    # gives the general path's results
    y[0, 10, 2] = np.nan
    auto = run_fast_bank(y, models, filter_tuning(config))
    assert auto.missing_steps == 1 and np.isfinite(auto.loglik).all()
    np.testing.assert_array_equal(auto.loglik, run_fast_bank(y, models, filter_tuning(config), shared=False).loglik)
    # a measurement that is not a number but not missing either is a typed error
    y[0, 10, 2] = np.inf
    with pytest.raises(NumericalError, match="non-finite log-likelihoods"):
        run_fast_bank(y, models, filter_tuning(config))


def test_measurement_model_is_affine_in_the_state():
    from pumpdiag_cli.pump.model import affine_form, measure

    config = Config()
    ms = single_model_set(config)
    H, b = affine_form(measurement_model(ms.thetas, config.pump))
    x = np.random.default_rng(0).normal(size=(10, 1, 3)) * [500.0, 0.3, 0.03] + [5000.0, 3.5, 0.28]
    np.testing.assert_allclose(measure(x, ms.thetas, config.pump), np.einsum("mab,kmb->kma", H, np.broadcast_to(x, (10, 5, 3))) + b, rtol=1e-13)
