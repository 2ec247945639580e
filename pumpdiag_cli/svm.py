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


def posterior(model: Pipeline, residuals: np.ndarray, n_states: int) -> np.ndarray:
    """p^SVM for residuals of any leading shape (..., 5) → (..., n_states), in one call.

    Columns follow the model-set order; a state the model never saw gets probability 0.
    """
    residuals = np.asarray(residuals, dtype=float)
    flat = residuals.reshape(-1, residuals.shape[-1])
    proba = model.predict_proba(flat)
    out = np.zeros((len(flat), n_states))
    out[:, np.asarray(model.classes_, dtype=int)] = proba
    return out.reshape(*residuals.shape[:-1], n_states)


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
