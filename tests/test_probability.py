"""Eq. 5 in log space with the floor, fusion (Eq. 12) and assessment (Eq. 13)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pumpdiag_cli.diagnosis.probability import UNKNOWN, apply_floor, assess, bayes_update, initial_prior, mm_recursion

FLOOR = 0.01


def test_probabilities_stay_finite_where_raw_densities_underflow():
    # densities exp(-1e4) are 0.0 in float64: a linear-space Bayes step would divide 0 by 0
    loglik = np.array([[-1.0e4, -1.0e4 - 3.0, -1.0e4 - 1.0, -1.2e4, -1.0e4 - 0.5]])
    assert np.all(np.exp(loglik) == 0.0)
    prior = initial_prior(5, FLOOR)
    p = bayes_update(np.log(prior), loglik)
    expected = prior * np.exp(loglik - loglik.max())
    expected /= expected.sum()
    np.testing.assert_allclose(p, expected, rtol=1e-12)
    floored = apply_floor(p, FLOOR)
    assert np.all(np.isfinite(floored)) and np.isclose(floored.sum(), 1.0) and floored.min() >= FLOOR


def test_initial_prior_is_normal_then_floor():
    p = initial_prior(5, FLOOR)
    np.testing.assert_allclose(p, [0.96, 0.01, 0.01, 0.01, 0.01])


def test_floor_is_the_fixed_point_of_clamp_and_renormalise():
    p = np.array([0.5, 0.499, 0.001, 0.0, 0.0])
    out = apply_floor(p, FLOOR)
    np.testing.assert_allclose(out[2:], FLOOR)
    # the others keep their ratio and take the rest
    np.testing.assert_allclose(out[:2], (1 - 3 * FLOOR) * p[:2] / p[:2].sum())
    # and applying it again changes nothing
    np.testing.assert_allclose(apply_floor(out, FLOOR), out, rtol=1e-15)


@settings(max_examples=300, deadline=None)
@given(
    loglik=arrays(np.float64, (3, 5), elements=st.floats(-1e300, 1e300, allow_nan=False)),
    prior=arrays(np.float64, (3, 5), elements=st.floats(1e-6, 1.0)),
    floor=st.sampled_from([0.0, 0.001, 0.01, 0.05, 0.19]),
)
def test_bayes_with_floor_sums_to_one_and_respects_the_floor(loglik, prior, floor):
    prior = prior / prior.sum(axis=-1, keepdims=True)
    p = apply_floor(bayes_update(np.log(prior), loglik), floor)
    assert np.all(np.isfinite(p))
    np.testing.assert_allclose(p.sum(axis=-1), 1.0, rtol=1e-12)
    assert np.all(p >= floor * (1 - 1e-12))


@settings(max_examples=60, deadline=None)
@given(
    loglik=arrays(np.float64, (2, 30, 4), elements=st.floats(-1e6, 1e3, allow_nan=False)),
    svm=arrays(np.float64, (2, 30, 4), elements=st.floats(0.0, 1.0)),
    alphas=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=4),
    feedback=st.booleans(),
)
def test_recursion_invariants(loglik, svm, alphas, feedback):
    svm = (svm + 1e-9) / (svm + 1e-9).sum(axis=-1, keepdims=True)
    rec = mm_recursion(loglik, FLOOR, svm, np.array(alphas), feedback)
    assert rec.p_fused.shape == (2, len(alphas), 30, 4)
    np.testing.assert_allclose(rec.p_mm.sum(-1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(rec.p_fused.sum(-1), 1.0, rtol=1e-12)
    assert rec.p_mm.min() >= FLOOR * (1 - 1e-12)
    # the fused vector mixes a floored MM vector with a probability vector
    a = np.array(alphas)[None, :, None, None]
    np.testing.assert_allclose(rec.p_fused, a * rec.p_mm + (1 - a) * svm[:, None], rtol=1e-12, atol=1e-15)


def test_alpha_one_is_the_plain_mm_whatever_the_svm_says():
    rng = np.random.default_rng(1)
    loglik = rng.normal(size=(3, 50, 5)) * 5
    svm = rng.dirichlet(np.ones(5), size=(3, 50))
    plain = mm_recursion(loglik, FLOOR)
    mixed = mm_recursion(loglik, FLOOR, svm, np.array([1.0, 0.9]))
    np.testing.assert_array_equal(mixed.p_fused[:, 0], plain.p_fused[:, 0])


def test_feedback_makes_the_fused_vector_the_next_prior():
    loglik = np.zeros((1, 3, 2))          # uninformative filters: Bayes keeps the prior
    svm = np.tile([0.0, 1.0], (1, 3, 1))
    with_fb = mm_recursion(loglik, 0.0, svm, np.array([0.5]), feedback=True)
    without = mm_recursion(loglik, 0.0, svm, np.array([0.5]), feedback=False)
    # prior (1, 0): fused 0.5/0.5, then 0.25/0.75, then 0.125/0.875 when fed back
    np.testing.assert_allclose(with_fb.p_fused[0, 0, :, 0], [0.5, 0.25, 0.125])
    np.testing.assert_allclose(without.p_fused[0, 0, :, 0], [0.5, 0.5, 0.5])


def test_assessment_picks_the_state_above_threshold_or_unknown():
    p = np.array([[0.96, 0.01, 0.01, 0.01, 0.01], [0.5, 0.46, 0.02, 0.01, 0.01], [0.01, 0.01, 0.01, 0.01, 0.96]])
    np.testing.assert_array_equal(assess(p, 0.95), [0, -1, 4])
    assert UNKNOWN == "unknown"


def test_alpha_axis_needs_svm_probabilities():
    with pytest.raises(ValueError):
        mm_recursion(np.zeros((1, 3, 2)), FLOOR, None, np.array([0.9]))
