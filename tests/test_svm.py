"""The SVM posterior model (Eq. 11): the written-out evaluation equals scikit-learn's, and
the model learns what it should from the normal model's residuals."""

import subprocess
import sys

import numpy as np
import pytest
from helpers import default_svm

from pumpdiag_cli import compiled
from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis.svm import posterior, posterior_model
from pumpdiag_cli.experiments.pipeline import filter_model_set, single_model_set, training_set
from pumpdiag_cli.experiments.simulate import simulate, single_fault


def test_fast_posterior_equals_predict_proba():
    config = Config()
    model, _ = default_svm()
    ms = single_model_set(config)
    y = simulate(config, single_fault(config, "S3"), range(12))
    residuals = filter_model_set(config, y, ms).residual_normal
    # and points far outside the training data, where the kernel underflows
    far = np.random.default_rng(0).normal(scale=50.0, size=(500, 5))
    for X in (residuals.reshape(-1, 5), far):
        np.testing.assert_allclose(posterior(model, X, ms.size, block=777), model.predict_proba(X), atol=1e-12)
    p = posterior(model, residuals, ms.size)
    assert p.shape == (12, 400, 5)
    np.testing.assert_allclose(p.sum(axis=-1), 1.0, rtol=1e-12)


@pytest.mark.skipif(not compiled.enabled(), reason="numba is not installed (or PUMPDIAG_NUMBA=0)")
def test_compiled_posterior_equals_the_numpy_posterior(monkeypatch):
    config = Config()
    model, _ = default_svm()
    arrays = posterior_model(model)
    ms = single_model_set(config)
    y = simulate(config, single_fault(config, "S2"), range(3))
    X = filter_model_set(config, y, ms).residual_normal.reshape(-1, 5)
    far = np.random.default_rng(1).normal(scale=50.0, size=(300, 5))
    X = np.concatenate([X, far, np.full((2, 5), np.nan)])   # a missing sample stays missing
    compiled = posterior(arrays, X, ms.size, block=100)      # 100: blocks and a rest
    monkeypatch.setenv("PUMPDIAG_NUMBA", "0")
    reference = posterior(arrays, X, ms.size)
    np.testing.assert_array_equal(np.isnan(compiled), np.isnan(reference))
    assert np.isnan(compiled[-2:]).all() and not np.isnan(compiled[:-2]).any()
    np.testing.assert_allclose(compiled[:-2], reference[:-2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(compiled[:-2], model.predict_proba(X[:-2]), rtol=0, atol=1e-12)


def test_evaluating_a_posterior_model_does_not_import_scikit_learn():
    code = ("import sys, pickle, numpy as np; from pumpdiag_cli.diagnosis import svm; "
            "m = pickle.loads(sys.stdin.buffer.read()); p = svm.posterior(m, np.zeros((4, 5)), 5); "
            "assert abs(p.sum() - 4) < 1e-12; print(sorted(k for k in sys.modules if k.startswith('sklearn')))")
    import pickle
    model, _ = default_svm()
    run = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(posterior_model(model)),
                         capture_output=True, check=True)
    assert run.stdout.decode().strip() == "[]"


def test_calibration_is_one_sigmoid_per_class_on_ovr_decision_values():
    model, _ = default_svm()
    calibrated = model.named_steps["svm"]
    assert len(calibrated.calibrated_classifiers_) == 1          # ensemble=False: one SVC on all data
    inner = calibrated.calibrated_classifiers_[0]
    assert inner.method == "sigmoid" and len(inner.calibrators) == 5
    assert inner.estimator.decision_function_shape == "ovr" and inner.estimator.kernel == "rbf"
    assert inner.estimator.probability in (False, "deprecated")   # no pairwise coupling (not Eq. 11)


def test_svm_separates_steady_states_on_held_out_noise():
    model, evaluation = default_svm()
    assert evaluation.accuracy > 0.95
    assert np.all(np.diag(evaluation.confusion) >= 0.85 * evaluation.confusion.sum(axis=1))
    assert 0.0 <= evaluation.brier < 0.1


def test_training_data_come_from_streams_no_test_run_uses():
    config = Config()
    ms = single_model_set(config)
    fit, holdout = training_set(config, ms, 0), training_set(config, ms, 1)
    assert not np.allclose(fit.features, holdout.features)
    # the S0 training residuals differ from any simulated scenario's residuals (other streams)
    y = simulate(config, single_fault(config, "S1"), [0])
    test_res = filter_model_set(config, y, ms).residual_normal[0, 20:100]
    train_s0 = fit.features[fit.labels == 0][:80]
    assert not np.isclose(test_res, train_s0).all(axis=1).any()
