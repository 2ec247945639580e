"""The shared bank's mean update and log-likelihood as one compiled loop (numba), with the
numpy reference: e = y − (H x + b), x ← x + K e, w = C⁻¹ e, log f = −½(wᵀw + log|P_yy| + n log 2π),
per seed × step × model. The same results to rounding (tests hold them equal to 1e-12).
"""

from __future__ import annotations

import math
import mmap

import numpy as np

from pumpdiag_cli import compiled as compiled_loops
from pumpdiag_cli.compiled import store_fence, stream_store

LOG_2PI = math.log(2.0 * math.pi)


# ------------------------------------------------------------------ the shared bank

#: Seeds filtered side by side in the compiled loop (SIMD lanes: the innermost loop runs
#: over them, so each arithmetic operation covers this many filters). A compile-time
#: constant: the lane loop always runs over all of them (a last, partial block of seeds
#: computes on padding lanes whose results are not kept), so it compiles to whole vectors
#: with no remainder loop. 64 since the outputs are streamed and H has the pump's form: a
#: step's gain and whitening entries, broadcast from scalars, then serve 64 filters instead
#: of 16 (loop only, B = 5,000, side by side, load 3.4–4.4: 3.9–4.7 ns against 4.5–6.0 with
#: 16 lanes; 32 lanes 5.1–5.6, 128 lanes 5.1–5.8). It costs a batch of few seeds its padding
#: lanes: B = 100 (20 seeds) 11.2 ns against 8.0, one seed 174 against 60 ns, so batches of
#: fewer than :data:`WIDE_MIN_SEEDS` seeds (a recording, a monitored pump) run
#: :data:`NARROW_LANES`.
LANES = 64
NARROW_LANES, NARROW_TILE = 16, 16
WIDE_MIN_SEEDS = 128


#: Steps per tile of the compiled loop: the lane buffers hold this many steps (8 with 64
#: lanes: 4.7 ns against 5.6 with 16 steps and 6.4 with 4, B = 5,000, same runs).
TILE = 8


def pump_form(H: np.ndarray, b: np.ndarray) -> bool:
    """Whether H (models, 5, 3) and b (models, 5) have the pump's affine form
    (:func:`pumpdiag_cli.pump.model.affine_form`): ŷ = (x₀, x₁, x₂, H₃₁ x₁ + x₂ + b₃, H₄₀ x₀).

    The compiled loop reads only H₃₁, H₄₀ and b₃ and skips the products with the zeros and
    ones, which gives the same numbers, bit for bit, as the full product in the same order
    (1·x = x, x + 0·z = x for finite values); any other H runs the numpy reference.
    """
    H, b = np.asarray(H), np.asarray(b)
    if H.ndim != 3 or H.shape[1:] != (5, 3) or b.shape != (H.shape[0], 5):
        return False
    free = np.zeros((5, 3), dtype=bool)
    free[3, 1] = free[4, 0] = True
    pattern = np.zeros((5, 3))
    pattern[0, 0] = pattern[1, 1] = pattern[2, 2] = pattern[3, 2] = 1.0
    return bool(np.all((H == pattern) | free) and np.all(b[:, [0, 1, 2, 4]] == 0.0))


def _make_shared_means(lanes: int, tile: int):
    """The shared bank's compiled loop for blocks of ``lanes`` seeds and tiles of ``tile``
    steps (compile-time constants of the closure; numba caches each width apart)."""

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
        arguments costs reference counting on every step. Model 0's lane loop, which also keeps
        its residual and whitened innovation, is written apart from the others' (the same
        arithmetic), so that no lane loop holds a branch. The arithmetic of each filter is
        the same, operation by operation, whatever the blocking (no reassociation, no fused
        multiply-add), so the results do not depend on it.

        H must have the pump's form (:func:`pump_form`): only its two gains and b₃ are read.
        The outputs are written with non-temporal stores (:func:`compiled.stream_store`), each
        lane's steps of a tile as one contiguous run: they are not read again in the loop, and
        streaming them saves reading each output line into the cache before it is written
        (measured: 6.6 → 4.9 ns per filter step at B = 5,000, loop only).
        """
        n_seeds, steps, n_y = y.shape
        n_models = H.shape[0]
        const = n_y * LOG_2PI
        L = lanes
        T = tile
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
                    h31, h40, b3 = H[m, 3, 1], H[m, 4, 0], b[m, 3]   # the pump's H: see pump_form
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
                        if m == 0:   # model 0: its residual and whitened innovation kept too
                            for l in range(L):
                                x0 = X[0, 0, l]
                                x1 = X[0, 1, l]
                                x2 = X[0, 2, l]
                                e0 = Y[t, 0, l] - x0
                                e1 = Y[t, 1, l] - x1
                                e2 = Y[t, 2, l] - x2
                                e3 = Y[t, 3, l] - ((h31 * x1 + x2) + b3)
                                e4 = Y[t, 4, l] - h40 * x0
                                X[0, 0, l] = x0 + (k00 * e0 + k01 * e1 + k02 * e2 + k03 * e3 + k04 * e4)
                                X[0, 1, l] = x1 + (k10 * e0 + k11 * e1 + k12 * e2 + k13 * e3 + k14 * e4)
                                X[0, 2, l] = x2 + (k20 * e0 + k21 * e1 + k22 * e2 + k23 * e3 + k24 * e4)
                                w0 = v00 * e0
                                w1 = v10 * e0 + v11 * e1
                                w2 = v20 * e0 + v21 * e1 + v22 * e2
                                w3 = v30 * e0 + v31 * e1 + v32 * e2 + v33 * e3
                                w4 = v40 * e0 + v41 * e1 + v42 * e2 + v43 * e3 + v44 * e4
                                f = -0.5 * (w0 * w0 + w1 * w1 + w2 * w2 + w3 * w3 + w4 * w4 + ld)
                                LL[t, 0, l] = f
                                acc[l] += f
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
                        else:        # the same arithmetic, nothing else kept
                            for l in range(L):
                                x0 = X[m, 0, l]
                                x1 = X[m, 1, l]
                                x2 = X[m, 2, l]
                                e0 = Y[t, 0, l] - x0
                                e1 = Y[t, 1, l] - x1
                                e2 = Y[t, 2, l] - x2
                                e3 = Y[t, 3, l] - ((h31 * x1 + x2) + b3)
                                e4 = Y[t, 4, l] - h40 * x0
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
                # each lane's rows of the outputs, one contiguous run each (unsigned offsets: no
                # negative-index wraparound to compute)
                for l in range(nl):
                    lane = np.uint64(l)
                    q = np.uint64(((s0 + l) * steps + k0) * n_models)
                    for j in range(nt * n_models):
                        stream_store(flat_loglik, q + np.uint64(j), LL_rows[np.uint64(j), lane])
                    q = np.uint64(((s0 + l) * steps + k0) * 5)
                    for j in range(nt * 5):
                        stream_store(flat_res0, q + np.uint64(j), E0_rows[np.uint64(j), lane])
                    if keep_white:
                        for j in range(nt * 5):
                            stream_store(flat_white0, q + np.uint64(j), W0_rows[np.uint64(j), lane])
            for l in range(nl):
                for m in range(n_models):
                    for a in range(3):
                        x[s0 + l, m, a] = X[m, a, l]
                total += acc[l]
            for l in range(L):
                acc[l] = 0.0
        store_fence()
        return total

    return _shared_means


#: The loop for batches of at least :data:`WIDE_MIN_SEEDS` seeds (:data:`LANES` lanes) and
#: for smaller ones (:data:`NARROW_LANES`), as plain Python (``compiled.jit`` compiles them).
_shared_means = _make_shared_means(LANES, TILE)
_shared_means_narrow = _make_shared_means(NARROW_LANES, NARROW_TILE)


def means_loop(n_seeds: int):
    """The plain-Python loop :func:`shared_means` runs for a batch of ``n_seeds`` seeds."""
    return _shared_means if n_seeds >= WIDE_MIN_SEEDS else _shared_means_narrow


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


# ------------------------------------------------------------------ the outputs' memory

#: A huge page (x86-64's transparent huge pages; the size the block below is rounded to).
HUGE_PAGE = 1 << 21
#: Outputs of at least this many bytes in all get one block of whole huge pages
#: (:func:`output_block`); smaller ones one block of numpy's allocator (numpy's own
#: huge-page advice starts here too).
BLOCK_MIN_BYTES = 4 << 20


def output_block(n: int) -> np.ndarray:
    """Fresh memory for ``n`` float64 (uninitialised), for the outputs of one call.

    At :data:`BLOCK_MIN_BYTES` and more, one private anonymous mapping whose start is
    aligned to :data:`HUGE_PAGE`, advised for transparent huge pages: every page of it a
    huge page, so its first touch costs one page fault per 2 MB and the kernel's zeroing,
    whatever the process allocated before. Freed when the last array made from it is.
    Elsewhere (no ``MADV_HUGEPAGE``), or for smaller outputs, ``np.empty``.

    Why not ``np.empty``: below 32 MiB glibc serves it from its heap once its mmap
    threshold has risen, in pages that are either recycled from the call before (no first
    touch at all) or, after the heap was trimmed, faulted in again, partly in 4 kB pages
    at ~5× the cost per byte of a huge page's; which of the two depends on what the process
    did before (measured at B = 5,000: 0 to 1,137 faults a call, 5.1 to 7.6 ns a filter
    step; this block: 16 faults, 6.4 ns). Above 32 MiB glibc maps fresh memory each time,
    unaligned, so its first and last 2 MB fault in 4 kB pages (1,419 faults a call at
    B = 100,000; this block: 306). A caller that makes call after call of one size passes
    :class:`OutputBuffers` instead and touches fresh pages once.
    """
    nbytes = int(n) * 8
    if nbytes < BLOCK_MIN_BYTES or not hasattr(mmap, "MADV_HUGEPAGE"):
        return np.empty(n)
    size = -(-nbytes // HUGE_PAGE) * HUGE_PAGE
    block = mmap.mmap(-1, size + HUGE_PAGE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    block.madvise(mmap.MADV_HUGEPAGE)
    start = np.frombuffer(block, dtype=np.uint8, count=1).ctypes.data
    return np.frombuffer(block, dtype=np.float64, count=n, offset=-start % HUGE_PAGE)


class OutputBuffers:
    """Output memory that a caller reuses across calls of the shared bank, so that only the
    first call pays the fresh pages' first touch (:func:`output_block`).

    Each call given these buffers writes its outputs over the previous call's: the caller
    must be done with every array of one result (and keep none of them, nor a view of
    one) before the next call. One holder per thread. A call that needs more room than the
    buffers hold replaces them with a larger block.
    """

    def __init__(self) -> None:
        self._flat: np.ndarray | None = None

    def take(self, n: int) -> np.ndarray:
        """``n`` float64 of the buffers (contents: whatever the last call left)."""
        if self._flat is None or self._flat.size < n:
            self._flat = None   # the old block is freed before the new one is touched
            self._flat = output_block(n)
        return self._flat[:n]

    def holds(self, array: np.ndarray) -> bool:
        """Whether ``array`` shares memory with the buffers."""
        return self._flat is not None and np.shares_memory(array, self._flat)


def shared_means(y, H, b, gains, whiten, logdet, row, x, innovations: bool, compiled: bool | None = None,
                 out: OutputBuffers | None = None):
    """Run the shared bank's mean loop; returns (loglik, res0, white0 or None, finite),
    updates ``x``. ``finite``: every log-likelihood is finite.

    ``compiled`` (default: :func:`pumpdiag_cli.compiled.enabled`) picks the numba loop or the
    numpy reference; an H and b not of the pump's form (:func:`pump_form`) always take the
    reference. The outputs are views of one block of memory: fresh (:func:`output_block`),
    or ``out``'s, which this call overwrites (see :class:`OutputBuffers`).
    """
    n_seeds, steps, n_y = y.shape
    n_models = H.shape[0]
    n_ll, n_res = n_seeds * steps * n_models, n_seeds * steps * n_y
    n_white = n_res if innovations else 0
    flat = (out.take if out is not None else output_block)(n_ll + n_res + n_white)
    loglik = flat[:n_ll].reshape((n_seeds, steps, n_models))
    res0 = flat[n_ll:n_ll + n_res].reshape((n_seeds, steps, n_y))
    white0 = flat[n_ll + n_res:].reshape((n_seeds, steps, n_y)) if innovations else np.empty((0, 0, 0))
    args = (np.ascontiguousarray(y, dtype=float), np.ascontiguousarray(H), np.ascontiguousarray(b),
            gains, whiten, logdet, np.ascontiguousarray(row, dtype=np.int64), x, loglik, res0, white0, innovations)
    if (compiled_loops.enabled() if compiled is None else compiled) and pump_form(H, b):
        # the loop's sum is finite iff every term is, unless it overflowed: then look
        finite = math.isfinite(compiled_loops.jit(means_loop(n_seeds))(*args)) or bool(np.isfinite(loglik).all())
    else:
        shared_means_numpy(*args)
        finite = bool(np.isfinite(loglik).all())
    return loglik, res0, (white0 if innovations else None), finite


