"""Numerical guards: covariances stay symmetric positive definite through predict/update,
and a Cholesky failure is met by counted jitter, never a crash or a spreading NaN."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.pipeline import single_model_set
from pumpdiag_cli.filters.bank import Tuning, filter_tuning
from pumpdiag_cli.filters.fastbank import run_fast_bank
from pumpdiag_cli.filters.ukf import robust_cholesky, ukf_step, unscented_weights
from pumpdiag_cli.pump.model import measure, measurement_model

CONFIG = Config()
THETAS = single_model_set(CONFIG).thetas


def spd(draw, n, log_lo, log_hi):
    """A random SPD matrix with eigenvalues spread over [10^log_lo, 10^log_hi]."""
    q, _ = np.linalg.qr(draw(arrays(np.float64, (n, n), elements=st.floats(-1, 1))) + 3 * np.eye(n))
    eig = 10.0 ** np.array(draw(st.lists(st.floats(log_lo, log_hi), min_size=n, max_size=n)))
    return (q * eig) @ q.T


@st.composite
def filter_problem(draw):
    x0 = np.array([5000.0, 3.5, 0.28])
    scale = np.diag(x0)
    P = scale @ spd(draw, 3, -8, -2) @ scale
    Q = scale @ spd(draw, 3, -10, -3) @ scale
    y0 = np.array([5000.0, 3.5, 0.28, 16.0, 7.0])
    R = np.diag(y0) @ spd(draw, 5, -6, -1) @ np.diag(y0)
    x = x0 * (1 + np.array(draw(st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3))))
    ys = y0 * (1 + np.array(draw(arrays(np.float64, (6, 5), elements=st.floats(-0.3, 0.3)))))
    present = draw(arrays(np.bool_, (6, 5)))
    return x, (P + P.T) / 2, (Q + Q.T) / 2, (R + R.T) / 2, ys, present


def is_spd(P):
    return np.allclose(P, np.swapaxes(P, -1, -2), rtol=0, atol=0) and np.all(np.linalg.eigvalsh(P) > 0)


@settings(max_examples=120, deadline=None)
@given(filter_problem())
def test_reference_filter_keeps_P_symmetric_positive_definite(problem):
    x, P, Q, R, ys, present = problem
    w = unscented_weights(3, 1.0, 2.0, 0.0)
    xs, Ps = np.broadcast_to(x, (5, 3)).copy(), np.broadcast_to(P, (5, 3, 3)).copy()
    for y, pr in zip(ys, present):
        res = ukf_step(xs, Ps, np.where(pr, y, 0.0)[None], Q, R, w,
                       lambda chi: measure(chi, THETAS[:, None, :], CONFIG.pump), pr[None])
        xs, Ps = res.x, res.P
        assert np.all(np.isfinite(res.loglik)) and np.all(np.isfinite(xs))
        assert is_spd(Ps)


@settings(max_examples=80, deadline=None)
@given(filter_problem())
def test_fast_bank_keeps_P_symmetric_positive_definite(problem):
    x, P, Q, R, ys, present = problem
    tuning = Tuning(x, P, Q, R, unscented_weights(3, 1.0, 2.0, 0.0))
    y = np.where(present, ys, np.nan)[None]
    run = run_fast_bank(y, measurement_model(THETAS, CONFIG.pump), tuning, track=2)
    assert np.all(np.isfinite(run.loglik)) and np.all(np.isfinite(run.x))
    assert all(is_spd(P) for P in run.P[0])


def test_singular_covariance_gets_counted_jitter_not_a_crash():
    A = np.array([[[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]], np.eye(3)])   # the first is singular
    L, jitter = robust_cholesky(A)
    assert jitter == 1 and np.all(np.isfinite(L))
    np.testing.assert_allclose(L[1], np.eye(3))
    np.testing.assert_allclose(L[0] @ L[0].T, A[0], atol=1e-10)


def test_fast_bank_counts_jitter_for_a_degenerate_start_and_stays_finite():
    base = filter_tuning(CONFIG)
    P0 = np.zeros((3, 3))       # an exact, degenerate prior: the first Cholesky has zero pivots
    tuning = Tuning(base.x0, P0, np.zeros((3, 3)), base.R, base.weights)
    y = np.broadcast_to(measure(base.x0, np.zeros(4), CONFIG.pump), (1, 5, 5)).copy()
    run = run_fast_bank(y, measurement_model(THETAS, CONFIG.pump), tuning)
    assert run.jitter > 0
    assert np.all(np.isfinite(run.loglik)) and np.all(np.isfinite(run.residual_normal))


def test_indefinite_covariance_is_repaired_and_non_finite_is_a_typed_error():
    import pytest

    from pumpdiag_cli.errors import NumericalError

    A = np.array([[[1.0, 0.0, 0.0], [0.0, -1e-3, 0.0], [0.0, 0.0, 2.0]]])   # rounding gone wrong
    L, repaired = robust_cholesky(A)
    assert repaired == 1 and np.all(np.isfinite(L))
    B = L[0] @ L[0].T
    assert np.all(np.linalg.eigvalsh(B) > 0) and np.allclose(np.diag(B)[[0, 2]], [1.0, 2.0])
    with pytest.raises(NumericalError):
        robust_cholesky(np.array([[np.nan, 0.0], [0.0, 1.0]]))
