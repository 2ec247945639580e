"""Multi-model probabilities (Eq. 4–5) in log space with the floor, fusion (Eq. 12) and
assessment (Eq. 13). Models are on the last axis; any leading axes (seeds, α_p, steps) ride
along.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pumpdiag_cli import compiled
from pumpdiag_cli.diagnosis import recursion_kernels

UNKNOWN = "unknown"


def apply_floor(p: np.ndarray, floor: float) -> np.ndarray:
    """Raise every probability to at least ``floor`` and renormalise (SPEC §4).

    "max(p, floor), renormalised" is applied to its fixed point: entries that would end
    below the floor after renormalising are held at exactly ``floor`` and the others share
    the rest in their proportions, so the result sums to 1 and every entry is ≥ floor
    (a single max-then-divide would leave the small ones at floor/(1 + …) < floor).
    Needs floor × (number of models) < 1. Models on the last axis.
    """
    return np.moveaxis(_floor_first(np.moveaxis(np.asarray(p, dtype=float), -1, 0), floor), 0, -1)


def _floor_first(p: np.ndarray, floor: float, normalised: bool = False) -> np.ndarray:
    """:func:`apply_floor` with the models on the first axis (the fast layout)."""
    if not normalised:
        p = p / p.sum(axis=0)
    if floor <= 0.0:
        return p
    clamped = p < floor
    if not clamped.any():
        return p
    free = p
    for _ in range(p.shape[0]):
        free = np.where(clamped, 0.0, p)
        free_mass = 1.0 - floor * clamped.sum(axis=0)
        free_sum = free.sum(axis=0)
        free *= free_mass / np.where(free_sum > 0, free_sum, 1.0)
        grown = clamped | (free < floor)
        if np.array_equal(grown, clamped):
            break
        clamped = grown
    return np.where(clamped, floor, free)


def bayes_update(log_prior: np.ndarray, loglik: np.ndarray) -> np.ndarray:
    """Eq. 5 in log space: p_i ∝ f_i p_i,k−1, normalised by log-sum-exp; returns p.

    The largest log-posterior is subtracted before exponentiating, so densities whose logs
    are −1e4 (which underflow as raw numbers) still give exact, finite probabilities.
    Models on the last axis.
    """
    return np.moveaxis(_bayes_first(np.moveaxis(log_prior + loglik, -1, 0)), 0, -1)


def _bayes_first(log_post: np.ndarray) -> np.ndarray:
    log_post = log_post - log_post.max(axis=0)
    p = np.exp(log_post)
    p /= p.sum(axis=0)
    return p


def initial_prior(n_models: int, floor: float) -> np.ndarray:
    """Normal = 1, the others 0, then the floor (SPEC §4); shape (n_models,)."""
    p = np.zeros(n_models)
    p[0] = 1.0
    return apply_floor(p, floor)


class Recursion(NamedTuple):
    """Probabilities over steps; shape (..., A, steps, models) with A the α_p axis."""

    p_mm: np.ndarray     # the multi-model probability of each step, after the floor
    p_fused: np.ndarray  # α_p p_mm + (1 − α_p) p_svm (Eq. 12)
    #: (..., A, models) the prior the next step would use (the fused vector with feedback,
    #: else p_mm): pass it as ``prior`` to continue with the next block of steps.
    prior: np.ndarray | None = None


def mm_recursion(
    loglik: np.ndarray,
    floor: float,
    p_svm: np.ndarray | None = None,
    alphas: np.ndarray | None = None,
    feedback: bool = True,
    prior: np.ndarray | None = None,
) -> Recursion:
    """Run Eq. 5 (with the floor) and Eq. 12 over steps for every α_p at once.

    ``loglik`` (..., steps, models) and ``p_svm`` (..., steps, models) come from the filter
    bank and the SVM, computed once; ``alphas`` (A,) adds an α_p axis before the steps, so a
    whole sweep is one pass. With ``feedback`` the fused vector is the next step's prior
    (the paper's correction effect); without it fusion is output-only and p_mm is the plain
    MM. α_p = 1 is the plain MM either way. ``prior`` (broadcastable to (..., A, models),
    e.g. the ``.prior`` of the previous block) replaces the initial prior.

    For (seeds, steps, models) inputs the compiled loop of :func:`recursion_kernels.recursion` runs
    when numba is there; :func:`fused_recursion` is the numpy reference.
    """
    loglik = np.asarray(loglik, dtype=float)
    alphas = np.array([1.0]) if alphas is None else np.asarray(alphas, dtype=float)
    if p_svm is None:
        if not np.all(alphas == 1.0):
            raise ValueError("p_svm is needed for α_p < 1")
        p_svm = np.full_like(loglik, 1.0 / loglik.shape[-1])
    p_svm = np.asarray(p_svm, dtype=float)
    if compiled.enabled() and loglik.ndim == 3 and p_svm.shape == loglik.shape:
        n_seeds, _, m = loglik.shape
        lead = (n_seeds, len(alphas))
        start = initial_prior(m, floor) if prior is None else np.asarray(prior, dtype=float)
        p_mm, p_fused, last = recursion_kernels.recursion(loglik, p_svm, np.broadcast_to(alphas, lead), floor, feedback,
                                                np.broadcast_to(start, (*lead, m)))
        return Recursion(p_mm=p_mm, p_fused=p_fused, prior=last)
    return fused_recursion(loglik[..., None, :, :], floor, np.asarray(p_svm)[..., None, :, :], alphas, feedback,
                           prior=prior)


def fused_recursion(
    loglik: np.ndarray,
    floor: float,
    p_svm: np.ndarray,
    alpha: np.ndarray,
    feedback: bool = True,
    start: np.ndarray | None = None,
    prior: np.ndarray | None = None,
) -> Recursion:
    """Eq. 5 + Eq. 12 with everything broadcast over the same leading axes.

    ``loglik`` and ``p_svm`` (..., steps, models), ``alpha`` broadcastable to (...). With
    ``start`` (...), the recursion of a row begins after step ``start`` from the initial
    prior (normal = 1, then the floor); earlier steps of that row are NaN. This is how a
    model set that takes over mid-run (SPEC §8) starts. ``prior`` (broadcastable to
    (..., models)) is the prior of the first step instead of the initial prior: a run
    processed in blocks, each started from the previous block's ``.prior``, gives the same
    probabilities as one pass.
    """
    p_mm = p_fused = None
    current = None
    for k, post, fused in iterate_recursion(loglik, floor, p_svm, alpha, feedback, start, prior):
        if p_mm is None:
            steps = np.shape(loglik)[-2]
            p_mm = np.empty((steps, *post.shape))
            p_fused = np.empty_like(p_mm)
        p_mm[k] = post
        p_fused[k] = fused
        current = fused if feedback else post
    # (steps, models, ...) back to (..., steps, models)
    p_mm = np.ascontiguousarray(np.moveaxis(p_mm, (0, 1), (-2, -1)))
    p_fused = np.ascontiguousarray(np.moveaxis(p_fused, (0, 1), (-2, -1)))
    if current is not None and start is not None:
        current = np.where(np.isnan(current), _first_prior(current.shape[0], floor, current.ndim), current)
    last = None if current is None else np.moveaxis(current, 0, -1)
    return Recursion(p_mm=p_mm, p_fused=p_fused, prior=last)


def _first_prior(m: int, floor: float, ndim: int) -> np.ndarray:
    return initial_prior(m, floor).reshape((m,) + (1,) * (ndim - 1))


def iterate_recursion(loglik, floor, p_svm, alpha, feedback=True, start=None, prior=None):
    """Yield (k, p_mm, p_fused) step by step, models on the FIRST axis: (m, ...).

    The one implementation of the recursion; :func:`fused_recursion` collects it, and a
    sweep consumes it on the fly so that no (seeds × α_p × steps × models) history is held.
    ``prior`` (broadcastable to (..., m), models LAST as everywhere else in the API)
    starts the recursion instead of the initial prior; the prior of the step after the
    last one is the last ``p_fused`` with feedback, else the last ``p_mm``.
    """
    *_, steps, m = np.broadcast_shapes(np.shape(loglik), np.shape(p_svm))
    lead = np.broadcast_shapes(np.shape(loglik)[:-2], np.shape(p_svm)[:-2], np.shape(alpha))
    # Models on the first axis and steps before them: the per-step normalisations then
    # combine m contiguous slices instead of reducing many short rows.
    ll = np.moveaxis(np.broadcast_to(loglik, (*np.shape(loglik)[:-2], steps, m)), (-2, -1), (0, 1))
    svm = np.moveaxis(np.broadcast_to(p_svm, (*np.shape(p_svm)[:-2], steps, m)), (-2, -1), (0, 1))
    a = np.broadcast_to(alpha, lead)
    prior0 = _first_prior(m, floor, 1 + len(lead))
    if prior is None:
        current = np.broadcast_to(prior0, (m, *lead))
    else:
        current = np.moveaxis(np.broadcast_to(np.asarray(prior, dtype=float), (*lead, m)), -1, 0)
    start = None if start is None else np.broadcast_to(start, lead)
    # α_p = 1 is the plain MM whatever the SVM says: 1·p + 0·NaN would be NaN; a NaN p_SVM
    # (a step where the SVM has no evidence, e.g. a channel missing) leaves the MM's update.
    plain = (a == 1.0) if not np.isfinite(p_svm).all() else None
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(steps):
            post = _floor_first(_bayes_first(np.log(current) + ll[k]), floor, normalised=True)
            fused = a * post + (1.0 - a) * svm[k]
            if plain is not None:
                fused = np.where(plain | np.isnan(svm[k]), post, fused)
            current = fused if feedback else post
            if start is not None and (k <= start).any():
                waiting = k <= start
                post = np.where(waiting, np.nan, post)
                fused = np.where(waiting, np.nan, fused)
                current = np.where(waiting, prior0, current)
            yield k, post, fused


def assess(p: np.ndarray, threshold: float) -> np.ndarray:
    """Eq. 13: the index of the state whose probability exceeds ``threshold``, else −1.

    With threshold > 0.5 at most one state can pass. Shape: p's without the last axis.
    """
    above = p > threshold
    return np.where(above.any(axis=-1), np.argmax(above, axis=-1), -1)
