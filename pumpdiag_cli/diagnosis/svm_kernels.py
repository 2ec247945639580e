"""The SVM posterior's RBF kernel against every support vector and its one-vs-one sums, as
compiled loops (numba), for a sweep's many samples.
"""

from __future__ import annotations

import math

import numpy as np

from pumpdiag_cli import compiled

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


def compiled_loops():
    """The compiled (distances, proba) loops, loaded once per process; the distances with
    d·d + sq as one fused multiply-add (rounded once: closer to the exact distance)."""
    return compiled.jit(_svm_distances, fastmath={"contract"}), compiled.jit(_svm_proba)
