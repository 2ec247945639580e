"""Fused, compiled loops for the hot paths (numba), with the numpy code as the reference.

Two loops dominate a diagnosis once the covariances are steady (:mod:`.fastbank`):

* the shared bank's mean update and log-likelihood, e = y − (H x + b), x ← x + K e,
  w = C⁻¹ e, log f = −½(wᵀw + log|P_yy| + n log 2π), per seed × step × model;
* the α_p recursion with the floor (:mod:`.probability`): Bayes' rule in log space, the
  floor's fixed point, fusion (Eq. 12), per seed × α_p × step;

and, in a sweep, the SVM posterior (:mod:`.svm`): the RBF kernel against every support
vector and the one-vs-one sums, per sample × support vector.

numpy runs each as a sequence of whole-array operations, each of which writes a
temporary of the batch's size; here each is one loop that keeps a filter's numbers in
registers and writes its outputs once, in the layout the next stage reads
((seeds, steps, models) log-likelihoods; (seeds, α_p, steps, models) probabilities).

numba is optional (the ``fast`` extra): without it, or with ``PUMPDIAG_NUMBA=0`` in the
environment, the numpy reference runs instead, with the same results to rounding (the
tests hold the two equal to 1e-12). Compiled code is cached on disk (``cache=True``), so
the compile cost (a few seconds) is paid once per installation, not per run.
"""

from __future__ import annotations

import importlib.util
import math
import os

import numpy as np

LOG_2PI = math.log(2.0 * math.pi)
_HAVE_NUMBA = importlib.util.find_spec("numba") is not None   # numba itself is imported on first use
_COMPILED: dict = {}


def enabled() -> bool:
    """Whether the compiled loops run: numba is installed and ``PUMPDIAG_NUMBA`` is not 0."""
    return _HAVE_NUMBA and os.environ.get("PUMPDIAG_NUMBA", "1").strip().lower() not in ("0", "false", "no", "off")


def _compiled(name: str):
    """The numba version of this module's loop ``name``, compiled (or loaded) once."""
    if not _COMPILED:
        import numba

        def jit(fn, **kw):
            return numba.njit(cache=True, nogil=True, error_model="numpy", **kw)(fn)

        for loop in (_shared_means, _recursion, _svm_proba):
            _COMPILED[loop.__name__] = jit(loop)
        # d·d + sq as one fused multiply-add (rounded once: closer to the exact distance)
        _COMPILED["_svm_distances"] = jit(_svm_distances, fastmath={"contract"})
    return _COMPILED[name]


# ------------------------------------------------------------------ the shared bank

#: Seeds filtered side by side in the compiled loop (SIMD lanes: the innermost loop runs
#: over them, so each arithmetic operation covers this many filters). A compile-time
#: constant: the lane loop always runs over all of them (a last, partial block of seeds
#: computes on padding lanes whose results are not kept), so it compiles to whole vectors
#: with no remainder loop.
LANES = 16


#: Steps per tile of the compiled loop: the lane buffers hold this many steps, so that
#: together they stay in the L1 cache (~40 kB).
TILE = 16


def _shared_means(y, H, b, gains, whiten, logdet, row, x, loglik, res0, white0, keep_white):
    """Filter every seed's means through the steps of ``y`` (seeds, steps, 5), in place.

    ``x`` (seeds, models, 3) is updated; ``gains`` (rows, models, 3, 5), ``whiten`` (rows,
    models, 5, 5) lower triangular, ``logdet`` (rows, models) are indexed by ``row[k]``.
    Returns the sum of all log-likelihoods written, which is finite unless one of them is
    not (or the sum overflows): the caller's check for non-finite results, with no second
    pass over the outputs.

    Seeds go in blocks of :data:`LANES` and steps in tiles of :data:`TILE`, copied to
    (step, channel, lane) buffers, so that the innermost loop, over the lanes, is
    contiguous and vectorises. Within a tile the models are the outer loop and the steps
    the inner one, so that a model's H and b are loaded once per tile and only the gain
    and whitening of each step per step. The matrix entries are hoisted into scalars out
    of the lane loop, and it is written in place rather than as a helper: a call with array
    arguments costs reference counting on every step. The arithmetic of each filter is
    the same, operation by operation, whatever the blocking (no reassociation, no fused
    multiply-add), so the results do not depend on it.
    """
    n_seeds, steps, n_y = y.shape
    n_models = H.shape[0]
    const = n_y * LOG_2PI
    L = LANES
    T = TILE
    Y = np.zeros((T, 5, L))
    X = np.zeros((n_models, 3, L))
    LL = np.zeros((T, n_models, L))
    E0 = np.zeros((T, 5, L))
    W0 = np.zeros((T, 5, L))
    LL_rows = LL.reshape((T * n_models, L))   # row t·models + m: step t, model m
    E0_rows = E0.reshape((T * 5, L))
    W0_rows = W0.reshape((T * 5, L))
    flat_loglik = loglik.reshape(loglik.size)
    flat_res0 = res0.reshape(res0.size)
    flat_white0 = white0.reshape(white0.size)
    acc = np.zeros(L)
    total = 0.0
    for s0 in range(0, n_seeds, L):
        nl = min(L, n_seeds - s0)
        for l in range(nl, L):   # padding lanes of a last, partial block: harmless zeros
            for t in range(T):
                for c in range(5):
                    Y[t, c, l] = 0.0
            for m in range(n_models):
                for a in range(3):
                    X[m, a, l] = 0.0
        for l in range(nl):
            for m in range(n_models):
                for a in range(3):
                    X[m, a, l] = x[s0 + l, m, a]
        for k0 in range(0, steps, T):
            nt = min(T, steps - k0)
            for l in range(nl):
                for t in range(nt):
                    for c in range(5):
                        Y[t, c, l] = y[s0 + l, k0 + t, c]
            for m in range(n_models):
                store = m == 0
                h00, h01, h02 = H[m, 0, 0], H[m, 0, 1], H[m, 0, 2]
                h10, h11, h12 = H[m, 1, 0], H[m, 1, 1], H[m, 1, 2]
                h20, h21, h22 = H[m, 2, 0], H[m, 2, 1], H[m, 2, 2]
                h30, h31, h32 = H[m, 3, 0], H[m, 3, 1], H[m, 3, 2]
                h40, h41, h42 = H[m, 4, 0], H[m, 4, 1], H[m, 4, 2]
                b0, b1, b2, b3, b4 = b[m, 0], b[m, 1], b[m, 2], b[m, 3], b[m, 4]
                for t in range(nt):
                    r = row[k0 + t]
                    ld = logdet[r, m] + const
                    k00, k01, k02 = gains[r, m, 0, 0], gains[r, m, 0, 1], gains[r, m, 0, 2]
                    k03, k04 = gains[r, m, 0, 3], gains[r, m, 0, 4]
                    k10, k11, k12 = gains[r, m, 1, 0], gains[r, m, 1, 1], gains[r, m, 1, 2]
                    k13, k14 = gains[r, m, 1, 3], gains[r, m, 1, 4]
                    k20, k21, k22 = gains[r, m, 2, 0], gains[r, m, 2, 1], gains[r, m, 2, 2]
                    k23, k24 = gains[r, m, 2, 3], gains[r, m, 2, 4]
                    v00 = whiten[r, m, 0, 0]
                    v10, v11 = whiten[r, m, 1, 0], whiten[r, m, 1, 1]
                    v20, v21, v22 = whiten[r, m, 2, 0], whiten[r, m, 2, 1], whiten[r, m, 2, 2]
                    v30, v31, v32, v33 = whiten[r, m, 3, 0], whiten[r, m, 3, 1], whiten[r, m, 3, 2], whiten[r, m, 3, 3]
                    v40, v41, v42 = whiten[r, m, 4, 0], whiten[r, m, 4, 1], whiten[r, m, 4, 2]
                    v43, v44 = whiten[r, m, 4, 3], whiten[r, m, 4, 4]
                    for l in range(L):
                        x0 = X[m, 0, l]
                        x1 = X[m, 1, l]
                        x2 = X[m, 2, l]
                        e0 = Y[t, 0, l] - (h00 * x0 + h01 * x1 + h02 * x2 + b0)
                        e1 = Y[t, 1, l] - (h10 * x0 + h11 * x1 + h12 * x2 + b1)
                        e2 = Y[t, 2, l] - (h20 * x0 + h21 * x1 + h22 * x2 + b2)
                        e3 = Y[t, 3, l] - (h30 * x0 + h31 * x1 + h32 * x2 + b3)
                        e4 = Y[t, 4, l] - (h40 * x0 + h41 * x1 + h42 * x2 + b4)
                        X[m, 0, l] = x0 + (k00 * e0 + k01 * e1 + k02 * e2 + k03 * e3 + k04 * e4)
                        X[m, 1, l] = x1 + (k10 * e0 + k11 * e1 + k12 * e2 + k13 * e3 + k14 * e4)
                        X[m, 2, l] = x2 + (k20 * e0 + k21 * e1 + k22 * e2 + k23 * e3 + k24 * e4)
                        w0 = v00 * e0
                        w1 = v10 * e0 + v11 * e1
                        w2 = v20 * e0 + v21 * e1 + v22 * e2
                        w3 = v30 * e0 + v31 * e1 + v32 * e2 + v33 * e3
                        w4 = v40 * e0 + v41 * e1 + v42 * e2 + v43 * e3 + v44 * e4
                        f = -0.5 * (w0 * w0 + w1 * w1 + w2 * w2 + w3 * w3 + w4 * w4 + ld)
                        LL[t, m, l] = f
                        acc[l] += f
                        if store:  # model 0: its residual and whitened innovation
                            E0[t, 0, l] = e0
                            E0[t, 1, l] = e1
                            E0[t, 2, l] = e2
                            E0[t, 3, l] = e3
                            E0[t, 4, l] = e4
                            W0[t, 0, l] = w0
                            W0[t, 1, l] = w1
                            W0[t, 2, l] = w2
                            W0[t, 3, l] = w3
                            W0[t, 4, l] = w4
            # each lane's rows of the outputs, one contiguous run each (unsigned offsets: no
            # negative-index wraparound to compute)
            for l in range(nl):
                lane = np.uint64(l)
                q = np.uint64(((s0 + l) * steps + k0) * n_models)
                for j in range(nt * n_models):
                    flat_loglik[q + np.uint64(j)] = LL_rows[np.uint64(j), lane]
                q = np.uint64(((s0 + l) * steps + k0) * 5)
                for j in range(nt * 5):
                    flat_res0[q + np.uint64(j)] = E0_rows[np.uint64(j), lane]
                if keep_white:
                    for j in range(nt * 5):
                        flat_white0[q + np.uint64(j)] = W0_rows[np.uint64(j), lane]
        for l in range(nl):
            for m in range(n_models):
                for a in range(3):
                    x[s0 + l, m, a] = X[m, a, l]
            total += acc[l]
        for l in range(L):
            acc[l] = 0.0
    return total


def shared_means_numpy(y, H, b, gains, whiten, logdet, row, x, loglik, res0, white0, keep_white):
    """The numpy reference of the shared bank's loop (same arguments, same outputs)."""
    steps = y.shape[1]
    obs = np.ascontiguousarray(np.moveaxis(y, 0, -1))        # (steps, 5, seeds)
    xt = np.ascontiguousarray(np.moveaxis(x, 0, -1))         # (models, 3, seeds)
    bias = b[..., None]
    for k in range(steps):
        r = row[k]
        e = obs[k][None] - (H @ xt + bias)                   # (M, 5, seeds)
        xt += gains[r] @ e
        w = whiten[r] @ e
        loglik[:, k, :] = (-0.5 * ((w * w).sum(axis=1) + logdet[r][:, None] + y.shape[2] * LOG_2PI)).T
        res0[:, k, :] = e[0].T
        if keep_white:
            white0[:, k, :] = w[0].T
    x[...] = np.moveaxis(xt, -1, 0)


def shared_means(y, H, b, gains, whiten, logdet, row, x, innovations: bool, compiled: bool | None = None):
    """Run the shared bank's mean loop; returns (loglik, res0, white0 or None, finite),
    updates ``x``. ``finite``: every log-likelihood is finite.

    ``compiled`` (default: :func:`enabled`) picks the numba loop or the numpy reference.
    """
    n_seeds, steps, n_y = y.shape
    n_models = H.shape[0]
    loglik = np.empty((n_seeds, steps, n_models))
    res0 = np.empty((n_seeds, steps, n_y))
    white0 = np.empty((n_seeds, steps, n_y)) if innovations else np.empty((0, 0, 0))
    args = (np.ascontiguousarray(y, dtype=float), np.ascontiguousarray(H), np.ascontiguousarray(b),
            gains, whiten, logdet, np.ascontiguousarray(row, dtype=np.int64), x, loglik, res0, white0, innovations)
    if enabled() if compiled is None else compiled:
        # the loop's sum is finite iff every term is, unless it overflowed: then look
        finite = math.isfinite(_compiled("_shared_means")(*args)) or bool(np.isfinite(loglik).all())
    else:
        shared_means_numpy(*args)
        finite = bool(np.isfinite(loglik).all())
    return loglik, res0, (white0 if innovations else None), finite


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
            # Eq. 12 (α_p = 1 is the plain MM whatever the SVM says: 1·p + 0·NaN is NaN),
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
                    fused = p if plain[l] > 0.0 else mix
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
    _compiled("_recursion")(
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


def recursion_metrics(loglik, p_svm, alphas, floor: float, feedback: bool, true_index: int | None, onset: int,
                      threshold: float) -> dict[str, np.ndarray]:
    """Compiled sweep recursion from the initial prior: detection/isolation steps (−1:
    never) and counts of :class:`metrics.OnlineMetrics`, each (seeds, A)."""
    from .probability import initial_prior

    n_seeds, _, m = loglik.shape
    alphas = np.broadcast_to(np.asarray(alphas, dtype=float), (n_seeds, len(alphas)))
    prior = initial_prior(m, floor)
    *_, counts = _run_recursion(loglik, p_svm, alphas, floor, feedback, np.broadcast_to(prior, (*alphas.shape, m)),
                                False, -1 if true_index is None else true_index, onset, threshold)
    return dict(zip(("det", "iso", "false_alarm", "wrong", "unknown"), counts))


# ------------------------------------------------------------------ the SVM posterior
#
# The posterior runs in three passes over a block of samples (the SIMD lanes of every
# loop): the squared distances to the support vectors (compiled), their exp (numpy's,
# which is vectorised; numba's is a libm call per element), and the one-vs-one sums,
# votes, sigmoids and normalisation (compiled).

def _svm_distances(X, mean, scale, support_t, gamma, out):
    """−γ‖z − s‖² for the samples ``X`` (n, 5), standardised, and every support vector.

    ``support_t`` (5, n_sv); ``out`` (n_sv, n): support vectors on rows and samples
    contiguous, the layout :func:`_svm_proba` reads. The squared distance is summed from
    the differences, channel by channel, as libsvm's RBF kernel does (so it is never
    below 0, unlike the expanded ‖z‖² + ‖s‖² − 2 z·s), compiled with fused multiply-adds.
    Written for the 5 channels.
    """
    n = X.shape[0]
    n_sv = support_t.shape[1]
    z0, z1, z2, z3, z4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for l in range(n):
        z0[l] = (X[l, 0] - mean[0]) / scale[0]
        z1[l] = (X[l, 1] - mean[1]) / scale[1]
        z2[l] = (X[l, 2] - mean[2]) / scale[2]
        z3[l] = (X[l, 3] - mean[3]) / scale[3]
        z4[l] = (X[l, 4] - mean[4]) / scale[4]
    g = -gamma
    for v in range(n_sv):
        a0, a1, a2, a3, a4 = support_t[0, v], support_t[1, v], support_t[2, v], support_t[3, v], support_t[4, v]
        row = out[v]
        for l in range(n):
            d = z0[l] - a0
            sq = d * d
            d = z1[l] - a1
            sq += d * d
            d = z2[l] - a2
            sq += d * d
            d = z3[l] - a3
            sq += d * d
            d = z4[l] - a4
            sq += d * d
            row[l] = g * sq


def _svm_proba(K, ptr, pair_sv, pair_coef, first, second, intercept, slope, offset, out):
    """``predict_proba`` from the kernel values ``K`` (n_sv, n) into ``out`` (n, classes).

    Pair p's decision value sums its support vectors ``pair_sv[ptr[p]:ptr[p + 1]]``
    (class i's, then class j's, in libsvm's order) and adds its intercept; then
    scikit-learn's one-vs-rest transform (``_ovr_decision_function(dec < 0, −dec)``:
    votes + conf / (3 (|conf| + 1))), the per-class sigmoids (Eq. 11) and their
    normalisation, as :func:`svm._predict_proba` does.
    """
    n = K.shape[1]
    n_classes = slope.shape[0]
    n_pairs = intercept.shape[0]
    dec = np.empty(n)
    h = np.zeros((n_classes, n))
    conf = np.zeros((n_classes, n))
    total = np.zeros(n)
    for p in range(n_pairs):
        for l in range(n):
            dec[l] = 0.0
        lo, hi = ptr[p], ptr[p + 1]
        e = lo
        while e + 4 <= hi:   # four terms per pass over dec, added in the same order
            r0, r1, r2, r3 = K[pair_sv[e]], K[pair_sv[e + 1]], K[pair_sv[e + 2]], K[pair_sv[e + 3]]
            w0, w1, w2, w3 = pair_coef[e], pair_coef[e + 1], pair_coef[e + 2], pair_coef[e + 3]
            for l in range(n):
                dec[l] = (((dec[l] + w0 * r0[l]) + w1 * r1[l]) + w2 * r2[l]) + w3 * r3[l]
            e += 4
        for e in range(e, hi):
            row = K[pair_sv[e]]
            w = pair_coef[e]
            for l in range(n):
                dec[l] += w * row[l]
        b = intercept[p]
        i = first[p]
        j = second[p]
        for l in range(n):
            x = dec[l] + b
            conf[i, l] += x
            conf[j, l] -= x
            h[i, l] += 1.0 if x >= 0 else 0.0
            h[j, l] += 1.0 if x < 0 else 0.0
    for c in range(n_classes):
        a = slope[c]
        b = offset[c]
        for l in range(n):
            pc = 1.0 / (1.0 + math.exp(a * (h[c, l] + conf[c, l] / (3.0 * (abs(conf[c, l]) + 1.0))) + b))
            h[c, l] = pc
            total[l] += pc
    uniform = 1.0 / n_classes
    for l in range(n):
        for c in range(n_classes):
            pc = h[c, l] / total[l] if total[l] != 0 else uniform
            out[l, c] = 1.0 if 1.0 < pc <= 1.0 + 1e-5 else pc
