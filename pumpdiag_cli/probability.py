"""Multi-model probabilities (Eq. 4–5) in log space with the floor, fusion (Eq. 12) and
assessment (Eq. 13). Models are on the last axis; any leading axes (seeds, α_p, steps) ride
along.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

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


def _floor_first(p: np.ndarray, floor: float) -> np.ndarray:
    """:func:`apply_floor` with the models on the first axis (the fast layout)."""
    total = p.sum(axis=0)
    if floor <= 0.0:
        return p / total
    p = p / total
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
    MM. α_p = 1 is the plain MM either way. ``prior`` (..., A, models) replaces the initial
    prior (the two-fault switch starts a new set from the floor).
    """
    loglik = np.asarray(loglik, dtype=float)
    *lead, steps, m = loglik.shape
    alphas = np.array([1.0]) if alphas is None else np.asarray(alphas, dtype=float)
    if p_svm is None:
        p_svm = np.full_like(loglik, 1.0 / m)
        if not np.all(alphas == 1.0):
            raise ValueError("p_svm is needed for α_p < 1")
    if prior is None:
        prior = np.broadcast_to(initial_prior(m, floor), (*lead, len(alphas), m))
    # Work with the models on the first axis: the per-step normalisations then combine
    # m contiguous slices instead of reducing many length-m rows.
    ll = np.moveaxis(loglik, (-2, -1), (0, 1))[..., None]   # (steps, m, ..., 1)
    svm = np.moveaxis(p_svm, (-2, -1), (0, 1))[..., None]   # (steps, m, ..., 1)
    a = alphas                                              # (A,) against (m, ..., A)
    p_mm = np.empty((steps, m, *lead, len(alphas)))
    p_fused = np.empty_like(p_mm)
    current = np.moveaxis(np.array(prior, dtype=float), -1, 0)
    with np.errstate(divide="ignore"):
        for k in range(steps):
            post = _floor_first(_bayes_first(np.log(current) + ll[k]), floor)
            fused = a * post + (1.0 - a) * svm[k]
            p_mm[k] = post
            p_fused[k] = fused
            current = fused if feedback else post
    # back to (..., A, steps, models)
    p_mm = np.ascontiguousarray(np.moveaxis(p_mm, (0, 1), (-2, -1)))
    p_fused = np.ascontiguousarray(np.moveaxis(p_fused, (0, 1), (-2, -1)))
    return Recursion(p_mm=p_mm, p_fused=p_fused)


def assess(p: np.ndarray, threshold: float) -> np.ndarray:
    """Eq. 13: the index of the state whose probability exceeds ``threshold``, else −1.

    With threshold > 0.5 at most one state can pass. Shape: p's without the last axis.
    """
    above = p > threshold
    return np.where(above.any(axis=-1), np.argmax(above, axis=-1), -1)
