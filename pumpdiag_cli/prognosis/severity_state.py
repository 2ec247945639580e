"""The severity filter's augmented state and its result, shared by the numpy batch
(:mod:`.severity`) and its compiled loop (:mod:`.severity_kernel`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

N_AUG = 5     # (N, M, p_i, s, ṡ)


class SeverityRun(NamedTuple):
    """Severity filter outputs; NaN before each row's start. Rows as the inputs'.

    With several models (the IMM), ``s``, ``rate`` and ``cov`` are the moments of the
    mixture over the models (the moment-matched Gaussian of (s, ṡ))."""

    s: np.ndarray         # (rows, steps) posterior mean of s
    rate: np.ndarray      # (rows, steps) posterior mean of ṡ (per step)
    cov: np.ndarray       # (rows, steps, 2, 2) posterior covariance of (s, ṡ)
    modes: np.ndarray     # (rows, steps, models) posterior model probabilities
    x: np.ndarray         # (rows, 5) the last posterior mean (of the mixture)
    jitter: int
    loglik: np.ndarray | None = None   # (rows, steps) log p(y_k | y_<k) (None: the textbook reference)
    models: object = None              # the degradation models' runs and weights (prognosis.models)
    #: the filters' last state, (x (rows, models, 5), P (rows, models, 5, 5), log μ (rows, models)):
    #: where a stream's next batch starts (``estimate_severity(initial=...)``)
    final: tuple | None = None
