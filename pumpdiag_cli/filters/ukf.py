"""The unscented Kalman filter of every state model (SPEC §3, paper Appendix A), pure.

This is the reference implementation: arrays carry any leading batch axes
(seeds × models × …) and the algebra is numpy's broadcasting linear algebra, one call for
the whole batch. :mod:`pumpdiag_cli.filters.fastbank` is the same filter with the batch on the last
axis and the small matrix algebra written out; the tests hold the two equal.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from pumpdiag_cli.errors import NumericalError

LOG_2PI = math.log(2.0 * math.pi)
#: Relative jitter added to the diagonal when a Cholesky factorisation fails, grown ×10 up
#: to :data:`MAX_JITTER_TRIES` times. Every use is counted and reported in the manifest.
JITTER = 1e-12
MAX_JITTER_TRIES = 8


class UnscentedWeights(NamedTuple):
    """Scaled sigma-point weights (Eq. A1–A2) for an n-dimensional state."""

    wm: np.ndarray  # (2n+1,) mean weights
    wc: np.ndarray  # (2n+1,) covariance weights
    scale: float    # sqrt(n + λ), the spread of the points


class StepResult(NamedTuple):
    """One predict/update of a batch of filters; leading axes as the inputs."""

    x: np.ndarray         # (..., n) posterior mean
    P: np.ndarray         # (..., n, n) posterior covariance, symmetric
    residual: np.ndarray  # (..., m) e = y − ŷ (Eq. A11); 0 on missing channels
    S: np.ndarray         # (..., m, m) innovation covariance P_yy (Eq. A8)
    loglik: np.ndarray    # (...,) log f(y | model) of Eq. 4 over the channels present
    jitter: int           # how many matrices needed diagonal jitter in this step
    K: np.ndarray | None = None  # (..., n, m) the gain P_xy P_yy⁻¹
    L_S: np.ndarray | None = None  # (..., m, m) lower Cholesky factor of S


def unscented_weights(n: int, alpha: float, beta: float, kappa: float) -> UnscentedWeights:
    """Weights of the scaled unscented transform, λ = α²(n + κ) − n (Eq. A1–A2).

    α = 1, β = 2, κ = 0 (the defaults) put the points at ±√n σ with a zero centre weight,
    which keeps every covariance weight positive; a small α (1e-3, common in textbooks)
    makes the centre covariance weight hugely negative and costs precision for nothing here.
    """
    lam = alpha**2 * (n + kappa) - n
    if n + lam <= 0:
        raise ValueError(f"n + λ must be positive (n={n}, α={alpha}, κ={kappa})")
    wm = np.full(2 * n + 1, 1.0 / (2.0 * (n + lam)))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = lam / (n + lam) + 1.0 - alpha**2 + beta
    return UnscentedWeights(wm=wm, wc=wc, scale=math.sqrt(n + lam))


def robust_cholesky(A: np.ndarray) -> tuple[np.ndarray, int]:
    """Lower Cholesky factors of a batch of symmetric matrices, with counted repairs.

    A matrix that is not numerically positive definite gets ``JITTER × mean |diagonal|``
    added to its diagonal, grown tenfold up to :data:`MAX_JITTER_TRIES` times; one that is
    still indefinite (a covariance that rounding drove negative) has its eigenvalues raised
    to that jitter instead. The number of matrices repaired is returned. Non-finite entries
    raise :class:`NumericalError`: there is nothing sound to repair.
    """
    try:
        L = np.linalg.cholesky(A)
        if np.isfinite(L).all():
            return L, 0
    except np.linalg.LinAlgError:
        pass
    if not np.all(np.isfinite(A)):
        raise NumericalError("a covariance matrix has non-finite entries (NaN or inf in the data or the tuning?)")
    flat = A.reshape(-1, *A.shape[-2:]).copy()
    n = flat.shape[-1]
    bad = np.zeros(len(flat), dtype=bool)
    for i in range(len(flat)):  # rare path: only after a failure, one matrix at a time
        try:
            np.linalg.cholesky(flat[i])
        except np.linalg.LinAlgError:
            bad[i] = True
    scale = np.abs(np.diagonal(flat[bad], axis1=-2, axis2=-1)).mean(axis=-1)
    scale = np.where(scale > 0, scale, 1.0)
    jitter = JITTER
    for _ in range(MAX_JITTER_TRIES):
        trial = flat.copy()
        trial[bad] += (jitter * scale)[:, None, None] * np.eye(n)
        try:
            return np.linalg.cholesky(trial).reshape(A.shape), int(bad.sum())
        except np.linalg.LinAlgError:
            jitter *= 10.0
    w, v = np.linalg.eigh(flat[bad])
    w = np.maximum(w, (jitter * scale)[:, None])
    flat[bad] = (v * w[:, None, :]) @ np.swapaxes(v, -1, -2)
    flat[bad] = 0.5 * (flat[bad] + np.swapaxes(flat[bad], -1, -2))
    return np.linalg.cholesky(flat).reshape(A.shape), int(bad.sum())


def sigma_points(x: np.ndarray, P: np.ndarray, weights: UnscentedWeights) -> tuple[np.ndarray, int]:
    """The 2n+1 sigma points of (x, P) (Eq. A3): shape (..., 2n+1, n), and the jitter count."""
    L, jitter = robust_cholesky(P)
    return _points(x, L, weights), jitter


def _points(x: np.ndarray, L: np.ndarray, weights: UnscentedWeights) -> np.ndarray:
    offsets = weights.scale * np.swapaxes(L, -1, -2)  # rows are the columns of √((n+λ)P)
    centre = x[..., None, :]
    return np.concatenate([centre, centre + offsets, centre - offsets], axis=-2)


def symmetrize(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def ukf_step(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    weights: UnscentedWeights,
    h: Callable[[np.ndarray], np.ndarray],
    present: np.ndarray | None = None,
) -> StepResult:
    """Predict with the random walk x_k = x_{k−1} + w_k, then update with y (SPEC §3).

    ``x`` (..., n), ``P`` (..., n, n), ``y`` (..., m); ``Q`` and ``R`` broadcast against
    them; ``h`` maps sigma points (..., 2n+1, n) to measurements (..., 2n+1, m).
    ``present`` (..., m) marks the channels measured at this step (default: all). The update
    uses only those; with none present the step is a prediction only and loglik is 0.

    1. x̂ = x, P̂ = P + Q
    2. sigma points χ from (x̂, P̂)   (the additive-noise UKF; Appendix A draws them from P)
    3. ŷ = Σ Wm g(χ), P_yy = Σ Wc (g(χ) − ŷ)(…)ᵀ + R, P_xy = Σ Wc (χ − x̂)(g(χ) − ŷ)ᵀ
    4. K = P_xy P_yy⁻¹, e = y − ŷ, x = x̂ + K e, P = P̂ − K P_yy Kᵀ (symmetrised)
    """
    x_pred = x
    P_pred = symmetrize(P + Q)
    L, jitter = robust_cholesky(P_pred)
    if jitter:   # update against the covariance the points were actually drawn from
        P_pred = L @ np.swapaxes(L, -1, -2)
    chi = _points(x_pred, L, weights)
    gy = h(chi)
    y_hat = np.einsum("i,...im->...m", weights.wm, gy)
    dy = gy - y_hat[..., None, :]
    dx = chi - x_pred[..., None, :]
    S = np.einsum("i,...ia,...ib->...ab", weights.wc, dy, dy) + R
    Pxy = np.einsum("i,...ia,...ib->...ab", weights.wc, dx, dy)
    residual = y - y_hat
    m = y.shape[-1]
    if present is None:
        n_present = np.full(residual.shape[:-1], m)
        S_used, Pxy_used = S, Pxy
    else:
        present = np.broadcast_to(present, residual.shape)
        n_present = present.sum(axis=-1)
        residual = np.where(present, residual, 0.0)
        both = present[..., :, None] & present[..., None, :]
        # A missing channel is decoupled with unit variance and zero residual: the update
        # and the likelihood then see exactly the marginal of the channels present.
        S_used = np.where(both, S, 0.0) + np.where(~present, 1.0, 0.0)[..., None, :] * np.eye(m)
        Pxy_used = np.where(present[..., None, :], Pxy, 0.0)
        S = S_used
    L_S, jit_s = robust_cholesky(S_used)
    jitter += jit_s
    K = np.swapaxes(np.linalg.solve(S_used, np.swapaxes(Pxy_used, -1, -2)), -1, -2)
    x_post = x_pred + np.einsum("...ab,...b->...a", K, residual)
    P_post = symmetrize(P_pred - K @ S_used @ np.swapaxes(K, -1, -2))
    white = np.linalg.solve(L_S, residual[..., None])[..., 0]
    logdet = 2.0 * np.log(np.diagonal(L_S, axis1=-2, axis2=-1)).sum(axis=-1)
    loglik = -0.5 * ((white**2).sum(axis=-1) + logdet + n_present * LOG_2PI)
    return StepResult(x=x_post, P=P_post, residual=residual, S=S, loglik=loglik, jitter=jitter, K=K, L_S=L_S)
