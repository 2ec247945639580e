"""The compiled loops (numba) against their numpy references: the shared bank's mean
update and log-likelihood, the α_p recursion with the floor, and the sweep's metrics.
Skipped where numba is not installed (the numpy path is then the only one, and every other
test exercises it)."""

import numpy as np
import pytest

from pumpdiag_cli import compiled as compiled_loops
from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis import recursion_kernels
from pumpdiag_cli.diagnosis.metrics import single_fault_metrics
from pumpdiag_cli.diagnosis.probability import fused_recursion, mm_recursion
from pumpdiag_cli.experiments.pipeline import single_model_set, sweep_metrics
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.filters import bank_kernels
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.fastbank import covariances, run_fast_bank
from pumpdiag_cli.pump.model import affine_form, measurement_model

pytestmark = pytest.mark.skipif(not compiled_loops.enabled(), reason="numba is not installed (or PUMPDIAG_NUMBA=0)")
CONFIG = Config()


def _assert_close(a, b, tol=1e-12):
    assert a.shape == b.shape
    assert np.max(np.abs(a - b)) <= tol * max(np.max(np.abs(b)), 1.0)


@pytest.mark.parametrize("n_seeds, steps, n_models", [(150, 400, 5), (37, 400, 5), (5, 123, 1)],
                         ids=["64 lanes: two full lane blocks and a rest", "16 lanes: two full lane blocks and a rest",
                              "fewer seeds than lanes, a partial tile, one model"])
def test_compiled_bank_loop_equals_the_numpy_loop(n_seeds, steps, n_models):
    ms = single_model_set(CONFIG)
    models = measurement_model(ms.thetas[:n_models], CONFIG.pump)
    tuning = filter_tuning(CONFIG)
    y = simulate(CONFIG, single_fault(CONFIG, "S2"), range(n_seeds))[:, :steps].copy()
    H, b = affine_form(models)
    row, rec = covariances(models, tuning).rows(0, y.shape[1])
    outs = {}
    for compiled in (True, False):
        x = np.broadcast_to(tuning.x0, (n_seeds, n_models, 3)).copy()
        *arrays, finite = bank_kernels.shared_means(y, H, b, rec["K"], rec["whiten"], rec["logdet"], row, x, True,
                                               compiled=compiled)
        assert finite
        outs[compiled] = (*arrays, x)
    for got, ref in zip(outs[True], outs[False]):
        _assert_close(got, ref)


def test_the_wide_and_the_narrow_loop_give_the_same_bits():
    """Batches of many seeds run 64 lanes in tiles of 8 steps, smaller ones 16 in tiles of 16
    (bank_kernels.means_loop): the arithmetic of each filter is the same, so the bits are."""
    assert bank_kernels.means_loop(bank_kernels.WIDE_MIN_SEEDS) is not bank_kernels.means_loop(5)
    ms = single_model_set(CONFIG)
    models = measurement_model(ms.thetas, CONFIG.pump)
    tuning = filter_tuning(CONFIG)
    y = simulate(CONFIG, single_fault(CONFIG, "S3"), range(150))[:, :397].copy()
    H, b = affine_form(models)
    row, rec = covariances(models, tuning).rows(0, y.shape[1])
    outs = []
    for loop in (bank_kernels._shared_means, bank_kernels._shared_means_narrow):
        x = np.broadcast_to(tuning.x0, (150, 5, 3)).copy()
        ll, e, w = np.empty((150, 397, 5)), np.empty((150, 397, 5)), np.empty((150, 397, 5))
        total = compiled_loops.jit(loop)(y, H, b, rec["K"], rec["whiten"], rec["logdet"], row, x, ll, e, w, True)
        outs.append((ll, e, w, x, total))
    for got, ref in zip(outs[0][:4], outs[1][:4]):
        assert np.array_equal(got, ref)
    # the sum (the callers' finiteness check) is added up lane by lane: equal to rounding
    assert outs[0][4] == pytest.approx(outs[1][4], rel=1e-12)
    assert outs[0][4] == pytest.approx(float(outs[0][0].sum()), rel=1e-12)


def test_bank_loop_reads_every_entry_of_an_h_not_of_the_pumps_form():
    """The compiled loop reads only the pump's two gains and b₃ of H (the rest are its zeros
    and ones); an H with other entries (a cross term, an offset) must still give the full
    product's results: it takes the numpy reference, which matches a direct H x + b filter."""
    ms = single_model_set(CONFIG)
    models = measurement_model(ms.thetas, CONFIG.pump)
    tuning = filter_tuning(CONFIG)
    y = simulate(CONFIG, single_fault(CONFIG, "S3"), range(19))[:, :60].copy()
    H, b = affine_form(models)
    assert bank_kernels.pump_form(H, b)
    row, rec = covariances(models, tuning).rows(0, y.shape[1])
    H2, b2 = H.copy(), b.copy()
    H2[:, 0, 1], b2[:, 4] = 0.3, 0.05 * np.abs(y[..., 4]).mean()
    assert not bank_kernels.pump_form(H2, b2) and not bank_kernels.pump_form(H2, b) and not bank_kernels.pump_form(H, b2)
    x = np.broadcast_to(tuning.x0, (19, 5, 3)).copy()
    loglik, res0, _, finite = bank_kernels.shared_means(y, H2, b2, rec["K"], rec["whiten"], rec["logdet"], row, x, False,
                                                        compiled=True)
    # the same recursion written directly: e = y − (H x + b), x ← x + K e, w = C⁻¹ e
    xs = np.broadcast_to(tuning.x0, (19, 5, 3)).copy()
    for k in range(y.shape[1]):
        e = y[:, k, None, :] - (np.einsum("mca,sma->smc", H2, xs) + b2)
        xs = xs + np.einsum("mac,smc->sma", rec["K"][row[k]], e)
        w = np.einsum("mcd,smd->smc", rec["whiten"][row[k]], e)
        expected = -0.5 * ((w * w).sum(axis=-1) + rec["logdet"][row[k]] + 5 * bank_kernels.LOG_2PI)
        _assert_close(loglik[:, k], expected)
        _assert_close(res0[:, k], e[:, 0])
    _assert_close(x, xs)
    assert finite


def test_compiled_bank_loop_flags_non_finite_log_likelihoods_and_only_those():
    """The loop's own finiteness flag (the sum of what it wrote): a NaN measurement makes it
    False; log-likelihoods so large that their sum overflows leave it True."""
    ms = single_model_set(CONFIG)
    models = measurement_model(ms.thetas, CONFIG.pump)
    tuning = filter_tuning(CONFIG)
    y = simulate(CONFIG, single_fault(CONFIG, "S1"), range(20))[:, :40].copy()
    H, b = affine_form(models)
    row, rec = covariances(models, tuning).rows(0, y.shape[1])
    start = np.broadcast_to(tuning.x0, (20, 5, 3))
    huge = np.full_like(rec["logdet"], 1e306)    # each log-likelihood ≈ −5e305: finite, their sum is not
    loglik, *_, finite = bank_kernels.shared_means(y, H, b, rec["K"], rec["whiten"], huge, row, start.copy(), False)
    with np.errstate(over="ignore"):
        assert finite and np.isfinite(loglik).all() and not np.isfinite(loglik.sum())
    y[17, 33, 4] = np.nan
    loglik, *_, finite = bank_kernels.shared_means(y, H, b, rec["K"], rec["whiten"], rec["logdet"], row, start.copy(), False)
    assert not finite and np.isnan(loglik[17, 33]).all()


def test_bank_is_the_same_with_and_without_numba(monkeypatch):
    ms = single_model_set(CONFIG)
    models = measurement_model(ms.thetas, CONFIG.pump)
    y = simulate(CONFIG, single_fault(CONFIG, "S4"), range(3))
    fast = run_fast_bank(y, models, filter_tuning(CONFIG), innovations=True)
    monkeypatch.setenv("PUMPDIAG_NUMBA", "0")
    assert not compiled_loops.enabled()
    ref = run_fast_bank(y, models, filter_tuning(CONFIG), innovations=True)
    for field in ("loglik", "residual_normal", "white_normal"):
        _assert_close(getattr(fast, field), getattr(ref, field))
    _assert_close(fast.state.x, ref.state.x)


@pytest.mark.parametrize("feedback", [True, False])
@pytest.mark.parametrize("floor", [0.01, 0.0])
@pytest.mark.parametrize("alphas", [np.array([1.0, 0.98, 0.9, 0.0]), np.linspace(0.9, 1.0, 21)],
                         ids=["4 alphas", "21 alphas"])   # fewer than the lanes, and lanes + padding
def test_compiled_recursion_equals_the_numpy_recursion(feedback, floor, alphas):
    rng = np.random.default_rng(11)
    # large log-likelihood gaps drive probabilities onto the floor and off it again; the
    # huge ones of steps 30–39 make Σ c f underflow without the floor (the log-space redo)
    loglik = rng.normal(scale=30.0, size=(9, 80, 5))
    loglik[:, 30:40] *= 40.0
    p_svm = rng.dirichlet(np.full(5, 0.3), size=(9, 80))
    got = mm_recursion(loglik, floor, p_svm, alphas, feedback)                  # compiled
    ref = fused_recursion(loglik[:, None], floor, p_svm[:, None], alphas, feedback)  # numpy reference
    _assert_close(got.p_fused, ref.p_fused)
    _assert_close(got.p_mm, ref.p_mm)
    _assert_close(got.prior, ref.prior)
    assert np.all(got.p_mm >= floor - 1e-15)
    np.testing.assert_allclose(got.p_mm.sum(axis=-1), 1.0, rtol=1e-12)


def test_compiled_recursion_holds_a_growing_clamped_set_at_the_floor():
    """Steps where renormalising pushes a second, then a third model below the floor:
    the fixed point needs several passes, on some rows of a step and not on others."""
    floor = 0.1
    p = np.array([0.8, 0.105, 0.045, 0.03, 0.02])       # three below; renormalised, 0.105 falls below too
    loglik = np.log(np.broadcast_to(p, (2, 3, 5)))
    p_svm = np.full((2, 3, 5), 0.2)
    alphas = np.array([1.0, 0.5, 0.0])
    flat = np.full(5, 0.2)                                # a uniform prior: p itself comes out
    got = recursion_kernels.recursion(loglik, p_svm, np.broadcast_to(alphas, (2, 3)), floor, True,
                            np.broadcast_to(flat, (2, 3, 5)))
    ref = fused_recursion(loglik[:, None], floor, p_svm[:, None], alphas, True, prior=flat)
    _assert_close(got[0], ref.p_mm)
    _assert_close(got[1], ref.p_fused)
    first = got[0][0, 0, 0]
    assert np.all(first[1:] == floor) and first[0] == pytest.approx(1 - 4 * floor, rel=1e-14)


def test_compiled_sweep_metrics_equal_the_metrics_of_the_stored_probabilities(monkeypatch):
    rng = np.random.default_rng(5)
    steps, onset = 120, 40
    # normal first, then the true fault (index 2) grows, with a wrong fault (3) competing
    loglik = rng.normal(scale=2.0, size=(12, steps, 5))
    loglik[:, onset:, 2] += np.linspace(0, 6, steps - onset)
    loglik[:, onset:, 3] += np.linspace(0, 5, steps - onset)
    p_svm = rng.dirichlet(np.ones(5), size=(12, steps))
    d = CONFIG.diagnosis
    for true_index, alphas in ((2, np.array([1.0, 0.95, 0.9])), (None, np.linspace(0.9, 1.0, 21)), (2, np.ones(9))):
        got = sweep_metrics(CONFIG, loglik, p_svm, alphas, true_index, onset, 50)
        p = fused_recursion(loglik[:, None], d.floor, p_svm[:, None], alphas, d.feedback).p_fused
        ref = single_fault_metrics(p, true_index, onset, 50, d.threshold)
        for key, value in ref.items():
            np.testing.assert_array_equal(got[key], value, err_msg=key)
        assert np.isfinite(got["eps_d"]).any() and (got["wrong_isolation_steps"] > 0).any()
        monkeypatch.setenv("PUMPDIAG_NUMBA", "0")
        online = sweep_metrics(CONFIG, loglik, p_svm, alphas, true_index, onset, 50)
        monkeypatch.delenv("PUMPDIAG_NUMBA")
        for key, value in ref.items():
            np.testing.assert_array_equal(online[key], value, err_msg=key)
