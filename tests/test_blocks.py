"""Long runs in time blocks: the filter state and the probability prior carried from one
block to the next give what one pass over the whole run gives, and the steady-state
covariances of the shared path change nothing."""

import numpy as np
import pytest

from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis.probability import fused_recursion, mm_recursion
from pumpdiag_cli.experiments.pipeline import single_model_set
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.fastbank import covariances, run_fast_bank
from pumpdiag_cli.pump.model import measurement_model

# 800 steps: past the step (~720) where the default tuning's covariances become steady
CONFIG = Config.model_validate({"schedule": {"normal_steps": 100, "ramp_steps": 200, "fault_steps": 500}})
BLOCKS = (0, 1, 37, 300, 509, 716, 719, 800)   # uneven, one of a single step, across the steady point


def _setup(n_seeds=4):
    ms = single_model_set(CONFIG)
    y = simulate(CONFIG, single_fault(CONFIG, "S3"), range(n_seeds))
    return y, measurement_model(ms.thetas, CONFIG.pump), filter_tuning(CONFIG)


def _in_blocks(y, models, tuning, **kw):
    state, runs = None, []
    bounds = [b for b in BLOCKS if b < y.shape[1]] + [y.shape[1]]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        run = run_fast_bank(y[:, lo:hi], models, tuning, state=state, **kw)
        state = run.state
        runs.append(run)
    return runs


def _assert_close(a, b, tol=1e-12):
    assert np.max(np.abs(a - b)) <= tol * max(np.max(np.abs(b)), 1.0)


@pytest.mark.parametrize("shared", [True, False])
def test_filtering_block_by_block_equals_one_pass(shared):
    y, models, tuning = _setup()
    if not shared:
        y = y[:, :320]   # the general path is slow per step; its carry does not depend on the length
    whole = run_fast_bank(y, models, tuning, shared=shared, innovations=True)
    runs = _in_blocks(y, models, tuning, shared=shared, innovations=True)
    for field in ("loglik", "residual_normal", "white_normal", "sd_normal"):
        _assert_close(np.concatenate([getattr(r, field) for r in runs], axis=1), getattr(whole, field))
    assert runs[-1].state.steps == whole.state.steps == y.shape[1]
    _assert_close(runs[-1].state.x, whole.state.x)
    _assert_close(runs[-1].state.P, whole.state.P)


def test_general_path_carries_per_seed_covariances_across_missing_data():
    y, models, tuning = _setup()
    y = y[:, :320].copy()
    y[1, 36:40, 2] = np.nan          # missing channels straddling a block boundary
    y[2, 300, :] = np.nan            # a prediction-only step at the start of a block
    whole = run_fast_bank(y, models, tuning)
    runs = _in_blocks(y, models, tuning)
    _assert_close(np.concatenate([r.loglik for r in runs], axis=1), whole.loglik)
    assert runs[-1].state.P.shape == (4, 5, 3, 3)      # per seed: seed 1 differs from seed 0
    assert not np.allclose(runs[-1].state.P[1], runs[-1].state.P[0], rtol=1e-6, atol=0)
    assert sum(r.missing_steps for r in runs) == whole.missing_steps == 5


def test_steady_state_covariances_equal_the_per_seed_recursion():
    # The general path recomputes every seed's covariances every step with no steady
    # state; the shared path reuses the converged gain after ~720 steps.
    y, models, tuning = _setup(n_seeds=2)
    cov = covariances(models, tuning)
    shared = run_fast_bank(y, models, tuning, shared=True, innovations=True)
    assert cov.steady and len(cov) < y.shape[1]        # memory O(steps to converge)
    general = run_fast_bank(y, models, tuning, shared=False, innovations=True)
    _assert_close(shared.loglik, general.loglik)
    _assert_close(shared.white_normal, general.white_normal)
    _assert_close(shared.state.P, general.state.P[0])
    assert covariances(models, tuning) is cov          # computed once per process


@pytest.mark.parametrize("feedback", [True, False])
def test_probability_recursion_block_by_block_equals_one_pass(feedback):
    rng = np.random.default_rng(3)
    loglik = rng.normal(scale=4.0, size=(3, 60, 5))
    p_svm = rng.dirichlet(np.ones(5), size=(3, 60))
    alphas = np.array([1.0, 0.95, 0.5])
    whole = mm_recursion(loglik, 0.01, p_svm, alphas, feedback)
    prior, parts = None, []
    for lo, hi in ((0, 7), (7, 8), (8, 60)):
        rec = mm_recursion(loglik[:, lo:hi], 0.01, p_svm[:, lo:hi], alphas, feedback, prior=prior)
        prior = rec.prior
        parts.append(rec.p_fused)
    _assert_close(np.concatenate(parts, axis=-2), whole.p_fused)
    _assert_close(prior, whole.p_fused[..., -1, :] if feedback else whole.p_mm[..., -1, :])


def test_fused_recursion_with_a_late_start_carries_the_initial_prior():
    rng = np.random.default_rng(4)
    loglik = rng.normal(scale=4.0, size=(2, 30, 4))
    p_svm = rng.dirichlet(np.ones(4), size=(2, 30))
    alpha, start = np.array([0.9, 0.9]), np.array([5, 20])   # row 1 still waiting after step 10
    whole = fused_recursion(loglik, 0.01, p_svm, alpha, start=start)
    first = fused_recursion(loglik[:, :11], 0.01, p_svm[:, :11], alpha, start=start)
    rest = fused_recursion(loglik[:, 11:], 0.01, p_svm[:, 11:], alpha, start=start - 11, prior=first.prior)
    got = np.concatenate([first.p_fused, rest.p_fused], axis=-2)
    assert np.array_equal(np.isnan(got), np.isnan(whole.p_fused))
    _assert_close(np.nan_to_num(got), np.nan_to_num(whole.p_fused))


def test_long_run_diagnosed_in_blocks_equals_one_diagnosis():
    from helpers import default_svm

    from pumpdiag_cli.experiments.pipeline import diagnose, diagnose_blocks

    config = Config()
    ms = single_model_set(config)
    svm_model, _ = default_svm()
    y = simulate(config, single_fault(config, "S2"), range(1))
    y[0, 150:153, 4] = np.nan        # missing data in one block: the general path, then shared again
    whole = diagnose(config, y, ms, svm_model, [0.98, 0.95])
    blocks = list(diagnose_blocks(config, y, ms, svm_model, [0.98, 0.95], block_steps=97))
    assert [b.start for b in blocks] == list(range(0, 400, 97))
    for field in ("p_mm", "p_svm", "loglik"):
        _assert_close(np.concatenate([getattr(b.diagnosis, field) for b in blocks], axis=1), getattr(whole, field))
    _assert_close(np.concatenate([b.diagnosis.p_fused for b in blocks], axis=2), whole.p_fused)
    assert sum(b.diagnosis.missing_steps for b in blocks) == whole.missing_steps == 3
