"""The α_p recursion with the floor (:mod:`.probability`) as one compiled loop (numba), with
the numpy reference: Bayes' rule in log space, the floor's fixed point, fusion (Eq. 12),
per seed × α_p × step.
"""

from __future__ import annotations

import math

import numpy as np

from pumpdiag_cli import compiled

# ------------------------------------------------------------------ the α_p recursion

#: Below this Σ c_i f_i the product form could have underflowed: the step is redone in logs.
_TINY = 1e-280


#: The compiled recursion pads a seed's α_p rows to a multiple of this many (SIMD lanes;
#: the padding rows repeat the last α_p and are dropped).
ROW_LANES = 8


def _recursion(loglik, p_svm, alphas, floor, feedback, prior, keep, p_mm, p_fused, last,
               metrics, true_index, onset, threshold, det, iso, false_alarm, wrong, unknown):
    """Eq. 5 + floor + Eq. 12 for every seed × α_p row over all steps, in one loop.

    ``alphas`` and ``prior`` per row: (seeds, A) and (seeds, A, m). With ``keep`` the
    probabilities are stored, (seeds, A, steps, m), and ``last`` gets the next prior;
    with ``metrics`` the sweep's :class:`metrics.OnlineMetrics` are folded in instead
    (detection/isolation steps, −1 never, and counts, each (seeds, A); ``true_index`` −1:
    the true fault is not in the set) and nothing per step is stored.

    The α_p rows of one seed run side by side: every per-row quantity is a small (m, lanes)
    or (lanes,) array of floats (masks as 0/1, counts as whole numbers), and the innermost
    loops run over the lanes with selects instead of jumps, so that they compile to vector
    instructions (only reductions over the lanes are boolean: ordered float reductions do
    not vectorise). Eq. 5 is p_i = c_i f_i / Σ c_j f_j with f_i = exp(ℓ_i − max_j ℓ_j)
    taken once per seed and step (the same for every α_p: the log-sum-exp of
    :func:`probability.bayes_update` with the largest log-likelihood taken out),
    normalised with one reciprocal per row; where Σ c_j f_j is so small it may have
    underflowed, that row's step is redone in log space as the reference does. The
    floor's fixed point (:func:`probability._floor_first`) runs its passes on all lanes
    until no lane's clamped set grows (a further pass gives the same numbers again); a
    row with nothing below the floor keeps its p as it is, as in the reference.
    Everything is written in place, with no helper calls: a call with array arguments
    costs reference counting on every step.
    """
    n_seeds, steps, m = loglik.shape
    n_alpha = alphas.shape[1]
    L = -(-n_alpha // ROW_LANES) * ROW_LANES
    cur = np.empty((m, L))
    work = np.empty((m, L))
    post = np.empty((m, L))
    out = np.empty((m, L))      # p_fused
    clamped = np.empty((m, L))
    total = np.empty(L)
    low = np.empty(L)
    n_clamped = np.empty(L)
    free = np.empty(L)
    alpha = np.empty(L)
    beta = np.empty(L)
    plain = np.empty(L)
    d = np.empty(L)
    t = np.empty(L)
    fa = np.empty(L)
    wr = np.empty(L)
    un = np.empty(L)
    above_any = np.empty(L)
    above_wrong = np.empty(L)
    f = np.empty((steps, m))
    use_floor = floor > 0.0
    for s in range(n_seeds):
        for k in range(steps):
            top = loglik[s, k, 0]
            for i in range(1, m):
                if loglik[s, k, i] > top:
                    top = loglik[s, k, i]
            for i in range(m):
                f[k, i] = math.exp(loglik[s, k, i] - top)
        for l in range(L):
            j = min(l, n_alpha - 1)       # padding lanes repeat the last row
            alpha[l] = alphas[s, j]
            beta[l] = 1.0 - alphas[s, j]
            plain[l] = 1.0 if alphas[s, j] == 1.0 else 0.0
            d[l] = -1.0
            t[l] = -1.0
            fa[l] = 0.0
            wr[l] = 0.0
            un[l] = 0.0
            for i in range(m):
                cur[i, l] = prior[s, j, i]
        for k in range(steps):
            # Eq. 5
            f0 = f[k, 0]
            for l in range(L):
                w = cur[0, l] * f0
                work[0, l] = w
                total[l] = w
            for i in range(1, m):
                fi = f[k, i]
                for l in range(L):
                    w = cur[i, l] * fi
                    work[i, l] = w
                    total[l] += w
            tiny = False
            for l in range(L):
                tiny |= not total[l] > _TINY
                total[l] = 1.0 / total[l]
                low[l] = 0.0
                n_clamped[l] = 0.0
                free[l] = 0.0
            if tiny:   # rare (or NaN): redo those rows in log space
                for l in range(L):
                    if not total[l] < 1.0 / _TINY:
                        top = -np.inf
                        for i in range(m):
                            work[i, l] = math.log(cur[i, l]) + loglik[s, k, i]
                            top = max(top, work[i, l])
                        sum_l = 0.0
                        for i in range(m):
                            work[i, l] = math.exp(work[i, l] - top)
                            sum_l += work[i, l]
                        total[l] = 1.0 / sum_l
            # normalise; the floor's first clamped set and its free mass
            any_low = False
            for i in range(m):
                for l in range(L):
                    w = work[i, l] * total[l]
                    work[i, l] = w
                    c = 1.0 if w < floor else 0.0
                    clamped[i, l] = c
                    low[l] = max(low[l], c)
                    n_clamped[l] += c
                    free[l] += 0.0 if c > 0.0 else w
                    any_low |= c > 0.0
            any_low &= use_floor
            # the floor's fixed point (probability._floor_first), all lanes at once; a lane
            # with nothing below the floor keeps its p as it is
            src = work
            if any_low:
                src = post
                for _ in range(m):
                    for l in range(L):
                        free[l] = (1.0 - floor * n_clamped[l]) / (free[l] if free[l] > 0 else 1.0)
                    grown = False
                    for i in range(m):
                        for l in range(L):
                            c = clamped[i, l]
                            w = work[i, l]
                            p = w * free[l]
                            held = max(c, 1.0 if p < floor else 0.0)
                            grown |= held > c
                            clamped[i, l] = held
                            post[i, l] = (floor if c > 0.0 else p) if low[l] > 0.0 else w
                    if not grown:
                        break
                    for l in range(L):
                        n_clamped[l] = 0.0
                        free[l] = 0.0
                    for i in range(m):
                        for l in range(L):
                            c = clamped[i, l]
                            n_clamped[l] += c
                            free[l] += 0.0 if c > 0.0 else work[i, l]
                else:   # the set still grew on the m-th pass: the reference holds it at the floor
                    for i in range(m):
                        for l in range(L):
                            post[i, l] = floor if clamped[i, l] > 0.0 and low[l] > 0.0 else post[i, l]
            # Eq. 12 (α_p = 1 is the plain MM whatever the SVM says: 1·p + 0·NaN is NaN;
            # a step whose p_SVM is NaN, the SVM having no evidence, is the MM's update),
            # the next prior and the metrics, in one lane loop per model
            counting = metrics and k >= onset
            for i in range(m):
                q = p_svm[s, k, i]
                first = i == 0
                true = i == true_index
                other = i > 0 and not true
                for l in range(L):
                    p = src[i, l]
                    mix = alpha[l] * p + beta[l] * q
                    fused = p if (plain[l] > 0.0 or q != q) else mix   # q NaN: no SVM evidence
                    out[i, l] = fused
                    cur[i, l] = fused if feedback else p
                if metrics and not counting:
                    if first:
                        for l in range(L):
                            fa[l] += 1.0 if out[0, l] < threshold else 0.0
                elif counting:
                    if first:
                        for l in range(L):
                            fused = out[0, l]
                            d[l] = k if (d[l] < 0.0 and fused < threshold) else d[l]
                            above_any[l] = 1.0 if fused > threshold else 0.0
                            above_wrong[l] = 0.0
                        if true:
                            for l in range(L):
                                t[l] = k if (t[l] < 0.0 and out[0, l] > threshold) else t[l]
                    elif true:
                        for l in range(L):
                            fused = out[i, l]
                            above = 1.0 if fused > threshold else 0.0
                            above_any[l] = max(above_any[l], above)
                            t[l] = k if (t[l] < 0.0 and above > 0.0) else t[l]
                    elif other:
                        for l in range(L):
                            above = 1.0 if out[i, l] > threshold else 0.0
                            above_any[l] = max(above_any[l], above)
                            above_wrong[l] = max(above_wrong[l], above)
            if counting:
                for l in range(L):
                    wr[l] += above_wrong[l]
                    un[l] += 1.0 - above_any[l]
            if keep:
                for j in range(n_alpha):
                    for i in range(m):
                        p_mm[s, j, k, i] = src[i, j]
                        p_fused[s, j, k, i] = out[i, j]
        for j in range(n_alpha):
            if keep:
                for i in range(m):
                    last[s, j, i] = cur[i, j]
            if metrics:
                det[s, j] = int(d[j])
                iso[s, j] = int(t[j])
                false_alarm[s, j] = int(fa[j])
                wrong[s, j] = int(wr[j])
                unknown[s, j] = int(un[j])


def _run_recursion(loglik, p_svm, alphas, floor, feedback, prior, keep, true_index=-1, onset=0, threshold=0.5):
    n_seeds, steps, m = loglik.shape
    n_alpha = alphas.shape[1]
    stored = (n_seeds, n_alpha, steps, m) if keep else (0, 0, 0, 0)
    p_mm, p_fused = np.empty(stored), np.empty(stored)
    last = np.empty((n_seeds, n_alpha, m) if keep else (0, 0, 0))
    counts = [np.full((n_seeds, n_alpha) if not keep else (0, 0), -1, dtype=np.int64) for _ in range(5)]
    compiled.jit(_recursion)(
        np.ascontiguousarray(loglik, dtype=float), np.ascontiguousarray(p_svm, dtype=float),
        np.ascontiguousarray(alphas, dtype=float), float(floor), bool(feedback), np.ascontiguousarray(prior, dtype=float),
        keep, p_mm, p_fused, last, not keep, int(true_index), int(onset), float(threshold), *counts)
    return p_mm, p_fused, last, counts


def recursion(loglik, p_svm, alphas, floor: float, feedback: bool, prior):
    """Compiled :func:`probability.mm_recursion` for (seeds, steps, m) inputs.

    ``alphas`` (seeds, A), ``prior`` (seeds, A, m). Returns p_mm and p_fused, both
    (seeds, A, steps, m), and the next prior (seeds, A, m).
    """
    p_mm, p_fused, last, _ = _run_recursion(loglik, p_svm, alphas, floor, feedback, prior, True)
    return p_mm, p_fused, last


def recursion_metrics(loglik, p_svm, alphas, floor: float, feedback: bool, prior, true_index: int | None, onset: int,
                      threshold: float) -> dict[str, np.ndarray]:
    """Compiled sweep recursion from ``prior`` (the initial prior, (models,)): detection/isolation steps (−1:
    never) and counts of :class:`metrics.OnlineMetrics`, each (seeds, A)."""
    n_seeds, _, m = loglik.shape
    alphas = np.broadcast_to(np.asarray(alphas, dtype=float), (n_seeds, len(alphas)))
    *_, counts = _run_recursion(loglik, p_svm, alphas, floor, feedback, np.broadcast_to(prior, (*alphas.shape, m)),
                                False, -1 if true_index is None else true_index, onset, threshold)
    return dict(zip(("det", "iso", "false_alarm", "wrong", "unknown"), counts))


