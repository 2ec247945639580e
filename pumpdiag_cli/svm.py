"""The SVM posterior model (SPEC §5; paper Eq. 6–11).

An RBF-kernel SVC classifies the (standardised) residual of the normal state model; a
per-class Platt sigmoid on its one-vs-rest decision values, fitted on held-out folds and
normalised (Eq. 11), turns it into p^SVM. Training data are residuals of the normal model
run on steady data of every state of the model set, from noise streams keyed
``svm-train:…`` that no test run uses.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from sklearn.calibration import CalibratedClassifierCV
from sklearn.model_selection import StratifiedKFold
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from .config import Config, SvmConfig

#: Noise-stream index of the fitting data and of the held-out data of each state.
FIT_STREAM, HOLDOUT_STREAM = 0, 1


def make_svm(svm: SvmConfig, random_state: int) -> Pipeline:
    """Scaler, RBF SVC and per-class sigmoid calibration (Eq. 11) as one estimator."""
    svc = SVC(kernel="rbf", C=svm.C, gamma=svm.gamma, decision_function_shape="ovr")
    folds = StratifiedKFold(n_splits=svm.calibration_folds, shuffle=True, random_state=random_state)
    return Pipeline([
        ("scale", StandardScaler()),
        ("svm", CalibratedClassifierCV(svc, method="sigmoid", cv=folds, ensemble=False)),
    ])


class TrainingSet(NamedTuple):
    features: np.ndarray  # (samples, 5) residuals of the normal model
    labels: np.ndarray    # (samples,) index of the true state in the model set


def fit_svm(config: Config, training: TrainingSet, random_state: int) -> Pipeline:
    """Fit the posterior model; ``classes_`` are the state indices 0..m−1."""
    return make_svm(config.svm, random_state).fit(training.features, training.labels)


def posterior(model: Pipeline, residuals: np.ndarray, n_states: int, block: int = 4096) -> np.ndarray:
    """p^SVM for residuals of any leading shape (..., 5) → (..., n_states), in one call.

    Columns follow the model-set order; a state the model never saw gets probability 0.
    The fitted model is evaluated with matrix products (RBF kernel against the support
    vectors, one-vs-one sums, scikit-learn's one-vs-rest transform, the per-class sigmoids,
    normalisation) in blocks of ``block`` samples, which is the arithmetic of
    ``model.predict_proba`` at a fraction of its cost; the tests hold the two equal.
    """
    residuals = np.asarray(residuals, dtype=float)
    flat = residuals.reshape(-1, residuals.shape[-1])
    parts = [_predict_proba(model, flat[i:i + block]) for i in range(0, len(flat), block)]
    proba = np.concatenate(parts) if parts else np.zeros((0, len(model.classes_)))
    out = np.zeros((len(flat), n_states))
    out[:, np.asarray(model.classes_, dtype=int)] = proba
    return out.reshape(*residuals.shape[:-1], n_states)


def _ovo_coefficients(svc: SVC) -> np.ndarray:
    """(n_sv, n_pairs): libsvm's one-vs-one dual coefficients as one matrix, so that the
    decision value of pair (i, j) is K @ column + intercept."""
    n_classes = len(svc.classes_)
    bounds = np.concatenate([[0], np.cumsum(svc.n_support_)])
    C = np.zeros((svc.dual_coef_.shape[1], n_classes * (n_classes - 1) // 2))
    k = 0
    for i in range(n_classes):
        for j in range(i + 1, n_classes):
            C[bounds[i]:bounds[i + 1], k] = svc.dual_coef_[j - 1, bounds[i]:bounds[i + 1]]
            C[bounds[j]:bounds[j + 1], k] = svc.dual_coef_[i, bounds[j]:bounds[j + 1]]
            k += 1
    return C


def _predict_proba(model: Pipeline, X: np.ndarray) -> np.ndarray:
    """``model.predict_proba(X)`` for the pipeline of :func:`make_svm`, written out."""
    scaler = model.named_steps["scale"]
    calibrated = model.named_steps["svm"]
    if len(calibrated.calibrated_classifiers_) != 1 or len(calibrated.classes_) < 3:
        return model.predict_proba(X)
    inner = calibrated.calibrated_classifiers_[0]
    svc = inner.estimator
    Z = scaler.transform(X)
    sv = svc.support_vectors_
    K = Z @ sv.T                                                   # (n, n_sv): exp(−γ‖z − s‖²)
    K *= -2.0
    K += (Z**2).sum(axis=1)[:, None]
    K += (sv**2).sum(axis=1)[None, :]
    np.maximum(K, 0.0, out=K)
    K *= -svc._gamma
    np.exp(K, out=K)
    n_classes = len(svc.classes_)
    dec = K @ _ovo_coefficients(svc) + svc.intercept_             # (n, n_pairs), libsvm's values
    votes = np.zeros((len(Z), n_classes))
    conf = np.zeros((len(Z), n_classes))
    k = 0
    for i in range(n_classes):          # scikit-learn's _ovr_decision_function(dec < 0, -dec)
        for j in range(i + 1, n_classes):
            conf[:, i] += dec[:, k]
            conf[:, j] -= dec[:, k]
            votes[:, i] += dec[:, k] >= 0
            votes[:, j] += dec[:, k] < 0
            k += 1
    h = votes + conf / (3.0 * (np.abs(conf) + 1.0))
    proba = np.empty_like(h)
    for c, calibrator in enumerate(inner.calibrators):             # Eq. 11, per class
        proba[:, c] = 1.0 / (1.0 + np.exp(calibrator.a_ * h[:, c] + calibrator.b_))
    total = proba.sum(axis=1, keepdims=True)
    proba = np.divide(proba, total, out=np.full_like(proba, 1.0 / n_classes), where=total != 0)
    proba[(1.0 < proba) & (proba <= 1.0 + 1e-5)] = 1.0
    return proba


class Evaluation(NamedTuple):
    confusion: np.ndarray  # (m, m) rows: true state, columns: predicted
    accuracy: float
    brier: float           # mean over samples of Σ_i (p_i − 1[i = true])²


def evaluate(model: Pipeline, holdout: TrainingSet, n_states: int) -> Evaluation:
    """Held-out confusion matrix, accuracy and multi-class Brier score."""
    p = posterior(model, holdout.features, n_states)
    predicted = np.argmax(p, axis=-1)
    confusion = np.zeros((n_states, n_states), dtype=int)
    np.add.at(confusion, (holdout.labels, predicted), 1)
    onehot = np.eye(n_states)[holdout.labels]
    return Evaluation(confusion, float(np.mean(predicted == holdout.labels)),
                      float(np.mean(np.sum((p - onehot) ** 2, axis=-1))))
