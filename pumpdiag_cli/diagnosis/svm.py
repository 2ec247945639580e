"""The SVM posterior model (SPEC §5; paper Eq. 6–11).

An RBF-kernel SVC classifies the (standardised) residual of the normal state model; a
per-class Platt sigmoid on its one-vs-rest decision values, fitted on held-out folds and
normalised (Eq. 11), turns it into p^SVM. Training data are residuals of the normal model
run on steady data of every state of the model set, from noise streams keyed
``svm-train:…`` that no test run uses.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from pumpdiag_cli.config import Config, SvmConfig

if TYPE_CHECKING:   # scikit-learn is imported where a model is built or fitted, not to evaluate one
    from sklearn.pipeline import Pipeline
    from sklearn.svm import SVC

#: Noise-stream index of the fitting data and of the held-out data of each state.
FIT_STREAM, HOLDOUT_STREAM = 0, 1


def make_svm(svm: SvmConfig, random_state: int) -> Pipeline:
    """Scaler, RBF SVC and per-class sigmoid calibration (Eq. 11) as one estimator."""
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.model_selection import StratifiedKFold
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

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


class PosteriorModel(NamedTuple):
    """A fitted posterior model of :func:`make_svm` as plain arrays.

    What :func:`posterior` evaluates: it pickles small and evaluates without scikit-learn
    (a sweep's workers never import it). Built by :func:`posterior_model`.
    """

    classes: np.ndarray    # (c,) the state indices the model was trained on, in its column order
    mean: np.ndarray       # (5,) the scaler's mean
    scale: np.ndarray      # (5,) and scale
    support: np.ndarray    # (n_sv, 5) support vectors (standardised residuals)
    gamma: float           # the RBF kernel's γ
    ovo: np.ndarray        # (n_sv, c(c−1)/2) libsvm's one-vs-one dual coefficients as one matrix
    intercept: np.ndarray  # (c(c−1)/2,) libsvm's intercepts
    slope: np.ndarray      # (c,) Platt sigmoids' a (Eq. 11)
    offset: np.ndarray     # (c,) and b


def posterior_model(model: Pipeline | PosteriorModel) -> PosteriorModel | Pipeline:
    """The arrays of a fitted :func:`make_svm` pipeline; a pipeline of another layout (a
    two-class model, an ensemble of calibrators) is returned as it is and evaluated by
    its own ``predict_proba``."""
    if isinstance(model, PosteriorModel):
        return model
    calibrated = model.named_steps["svm"]
    if len(calibrated.calibrated_classifiers_) != 1 or len(calibrated.classes_) < 3:
        return model
    scaler = model.named_steps["scale"]
    inner = calibrated.calibrated_classifiers_[0]
    svc = inner.estimator
    return PosteriorModel(
        classes=np.asarray(model.classes_, dtype=int), mean=np.asarray(scaler.mean_, dtype=float),
        scale=np.asarray(scaler.scale_, dtype=float), support=np.asarray(svc.support_vectors_, dtype=float),
        gamma=float(svc._gamma), ovo=_ovo_coefficients(svc), intercept=np.asarray(svc.intercept_, dtype=float),
        slope=np.array([c.a_ for c in inner.calibrators], dtype=float),
        offset=np.array([c.b_ for c in inner.calibrators], dtype=float))


def posterior(model: Pipeline | PosteriorModel, residuals: np.ndarray, n_states: int,
              block: int | None = None) -> np.ndarray:
    """p^SVM for residuals of any leading shape (..., 5) → (..., n_states), in one call.

    Columns follow the model-set order; a state the model never saw gets probability 0.
    ``model`` is a fitted pipeline or its :class:`PosteriorModel`. It is evaluated in
    blocks of ``block`` samples (default: :data:`COMPILED_BLOCK` on the compiled path,
    :data:`NUMPY_BLOCK` on numpy's) with the arithmetic of ``predict_proba`` (RBF kernel
    against the support vectors, one-vs-one sums, scikit-learn's one-vs-rest transform,
    the per-class sigmoids, normalisation) at a fraction of its cost; the tests hold the
    two equal. With numba (:func:`compiled.enabled`) the kernel's distances and the
    one-vs-one sums run in compiled loops (:func:`_predict_proba_compiled`), else in
    matrix products (:func:`_predict_proba`, the reference).
    """
    from pumpdiag_cli import compiled

    arrays = posterior_model(model)
    residuals = np.asarray(residuals, dtype=float)
    flat = residuals.reshape(-1, residuals.shape[-1])
    if isinstance(arrays, PosteriorModel):
        classes = arrays.classes
        if compiled.enabled() and arrays.support.shape[1] == 5:   # the compiled distances are written for 5 channels
            parts = [_predict_proba_compiled(arrays, flat, block or COMPILED_BLOCK)]
        else:
            block = block or NUMPY_BLOCK
            parts = [_predict_proba(arrays, flat[i:i + block]) for i in range(0, len(flat), block)]
    else:
        classes = np.asarray(arrays.classes_, dtype=int)
        block = block or NUMPY_BLOCK
        parts = [arrays.predict_proba(flat[i:i + block]) for i in range(0, len(flat), block)]
    proba = np.concatenate(parts) if parts else np.zeros((0, len(classes)))
    out = np.zeros((len(flat), n_states))
    out[:, classes] = proba
    return out.reshape(*residuals.shape[:-1], n_states)


#: Samples per block of the compiled posterior: its (support vectors × samples) kernel
#: block then stays in the L2 cache through its three passes.
COMPILED_BLOCK = 256
#: Samples per block of the numpy posterior.
NUMPY_BLOCK = 4096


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


def _predict_proba(model: PosteriorModel, X: np.ndarray) -> np.ndarray:
    """``predict_proba(X)`` of the pipeline of :func:`make_svm`, written out."""
    Z = (X - model.mean) / model.scale
    sv = model.support
    K = Z @ sv.T                                                   # (n, n_sv): exp(−γ‖z − s‖²)
    K *= -2.0
    K += (Z**2).sum(axis=1)[:, None]
    K += (sv**2).sum(axis=1)[None, :]
    np.maximum(K, 0.0, out=K)
    K *= -model.gamma
    np.exp(K, out=K)
    n_classes = len(model.classes)
    dec = K @ model.ovo + model.intercept                         # (n, n_pairs), libsvm's values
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
    proba = 1.0 / (1.0 + np.exp(model.slope * h + model.offset))  # Eq. 11, per class
    total = proba.sum(axis=1, keepdims=True)
    proba = np.divide(proba, total, out=np.full_like(proba, 1.0 / n_classes), where=total != 0)
    proba[(1.0 < proba) & (proba <= 1.0 + 1e-5)] = 1.0
    return proba


class _PairLayout(NamedTuple):
    """The one-vs-one coefficients as lists, for the compiled sums: pair p's support
    vectors are ``sv[ptr[p]:ptr[p + 1]]`` (in libsvm's order) with coefficients ``coef``."""

    support_t: np.ndarray  # (5, n_sv)
    ptr: np.ndarray        # (n_pairs + 1,)
    sv: np.ndarray
    coef: np.ndarray
    first: np.ndarray      # (n_pairs,) classes i < j of each pair
    second: np.ndarray


_LAYOUTS: dict[int, tuple[PosteriorModel, _PairLayout]] = {}


def _pair_layout(model: PosteriorModel) -> _PairLayout:
    """The one-vs-one layout of ``model``, worked out once per model object (a stream
    evaluates the same model on a few samples at a time)."""
    known = _LAYOUTS.get(id(model))
    if known is not None and known[0] is model:
        return known[1]
    layout = _new_pair_layout(model)
    if len(_LAYOUTS) > 16:
        _LAYOUTS.clear()
    _LAYOUTS[id(model)] = (model, layout)
    return layout


def _new_pair_layout(model: PosteriorModel) -> _PairLayout:
    n_classes = len(model.classes)
    first, second = np.triu_indices(n_classes, k=1)     # libsvm's pair order (0,1), (0,2), …
    nonzero = model.ovo.T != 0.0
    sv = np.nonzero(nonzero)[1]
    return _PairLayout(np.ascontiguousarray(model.support.T), np.concatenate([[0], np.cumsum(nonzero.sum(axis=1))]),
                       sv, np.ascontiguousarray(model.ovo.T[nonzero]), first, second)


def _predict_proba_compiled(model: PosteriorModel, X: np.ndarray, block: int) -> np.ndarray:
    """:func:`_predict_proba` of all of ``X`` with the kernel's distances and everything
    after its exp in compiled loops (:func:`svm_kernels._svm_distances`,
    :func:`svm_kernels._svm_proba`), ``block`` samples at a time through one reused buffer."""

    layout = _pair_layout(model)
    from pumpdiag_cli.diagnosis import svm_kernels

    distances, proba = svm_kernels.compiled_loops()
    X = np.ascontiguousarray(X)
    out = np.empty((len(X), len(model.classes)))
    buffer = np.empty(len(model.support) * min(block, len(X)))
    for start in range(0, len(X), block):
        part = X[start:start + block]
        K = buffer[:len(model.support) * len(part)].reshape(len(model.support), len(part))
        distances(part, model.mean, model.scale, layout.support_t, model.gamma, K)
        np.exp(K, out=K)
        proba(K, layout.ptr, layout.sv, layout.coef, layout.first, layout.second, model.intercept, model.slope,
              model.offset, out[start:start + block])
    return out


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
