"""The SVM posterior model (Eq. 11): the written-out evaluation equals scikit-learn's, and
the model learns what it should from the normal model's residuals."""

import numpy as np
from helpers import default_svm

from pumpdiag_cli.config import Config
from pumpdiag_cli.experiment import filter_model_set, single_model_set, training_set
from pumpdiag_cli.simulate import single_fault, simulate
from pumpdiag_cli.svm import posterior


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
