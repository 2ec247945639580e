"""The filter bank the pipeline runs: the UKF of :mod:`pumpdiag_cli.filters.ukf` with the batch on
the trailing axes (structure of arrays) and the 3×3 and 5×5 algebra written out.

Every quantity is a list of component arrays of the batch shape (seeds, models), so each
numpy call works on all filters at once and no (…, 5, 5) matrices or LAPACK calls for
tiny matrices are made. The algebra is arranged to touch each number once:

* P_xy = √(n+λ) W Σᵢ Lᵢ (ΔYᵢ − ΔYₙ₊ᵢ)ᵀ, because χᵢ − x̂ = ±√(n+λ) Lᵢ and the outer
  weights are equal;
* with S = P_yy = C Cᵀ (Cholesky) and U = C⁻¹ P_xyᵀ, w = C⁻¹ e:
  x = x̂ + Uᵀ w, P = P̂ − Uᵀ U (= P̂ − K S Kᵀ), and log f = −½(wᵀw + 2 Σ log C_jj + n log 2π),
  so the gain K is never formed.

Only what the probabilities and the SVM need is kept per step: every model's
log-likelihood, and the residual of the model set's normal model (model 0). No covariance
history is stored. A non-positive Cholesky pivot is raised to ``JITTER ×`` the diagonal
entry (a counted, modified Cholesky) instead of failing.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import NamedTuple

import numpy as np

from pumpdiag_cli.errors import NumericalError
from pumpdiag_cli.filters import bank_kernels
from pumpdiag_cli.filters.bank import Tuning
from pumpdiag_cli.filters.timestep import BANK_JITTER, irregular_rows
from pumpdiag_cli.filters.ukf import JITTER, LOG_2PI, ukf_step
from pumpdiag_cli.pump.model import MeasurementModel, affine_form, measure_components

N_X, N_Y = 3, 5
_TRI_X = [(a, b) for a in range(N_X) for b in range(a + 1)]
_TRI_Y = [(a, b) for a in range(N_Y) for b in range(a + 1)]


class FastBankRun(NamedTuple):
    """Output of :func:`run_fast_bank`."""

    loglik: np.ndarray           # (seeds, steps, models)
    residual_normal: np.ndarray  # (seeds, steps, 5) residual of model 0; 0 where missing
    jitter: int                  # pivots raised by the modified Cholesky
    missing_steps: int           # (seed, step) pairs with at least one channel missing
    residual: np.ndarray | None = None  # (seeds, steps, models, 5) if asked for
    S: np.ndarray | None = None         # (seeds, steps, models, 5, 5) if asked for
    x: np.ndarray | None = None         # (seeds, steps, 3) posterior mean of model ``track``
    P: np.ndarray | None = None         # (seeds, steps, 3, 3) its posterior covariance
    #: With ``innovations``: model 0's whitened innovation w = C⁻¹ e (S = C Cᵀ), which is
    #: N(0, I) while model 0 is right (so wᵀw is its NIS, χ² with 5 degrees of freedom),
    #: and √diag S, so e / √S_cc is each channel's own normalised residual. (seeds, steps, 5).
    white_normal: np.ndarray | None = None
    sd_normal: np.ndarray | None = None
    #: Where the filters stopped: pass it as ``state`` to filter the next block of steps.
    state: BankState | None = None


class BankState(NamedTuple):
    """The filters after the last step of a block, to continue with the next block.

    Filtering a run block by block, each block started from the previous block's state,
    gives the same outputs as one pass over the whole run (to rounding), with memory that
    depends on the block length only.
    """

    x: np.ndarray  # (seeds, models, 3) posterior means
    #: Posterior covariances: (models, 3, 3) when every seed shares them (the shared path),
    #: else (seeds, models, 3, 3).
    P: np.ndarray
    steps: int     # steps filtered so far (from the run's first step)


class Restart(NamedTuple):
    """Start every model of a row afresh after step ``after`` from a given posterior.

    Used when the model set is updated (SPEC §8): the new set's filters take over from the
    isolated fault's filter. Rows with ``after`` = −1 start at step 0 from the tuning's x₀, P₀.
    """

    after: np.ndarray  # (seeds,) int
    x: np.ndarray      # (seeds, 3)
    P: np.ndarray      # (seeds, 3, 3)


def _cholesky(A: dict[tuple[int, int], np.ndarray], n: int) -> tuple[dict, list[np.ndarray], int]:
    """Lower factor C of a symmetric matrix given by its lower triangle; with 1/C_jj."""
    C: dict[tuple[int, int], np.ndarray] = {}
    inv_diag: list[np.ndarray] = []
    jitter = 0
    for j in range(n):
        d = A[j, j] - sum(C[j, k] ** 2 for k in range(j)) if j else A[j, j]
        floor = JITTER * np.abs(A[j, j])
        bad = ~(d > floor)
        if bad.any():
            jitter += int(bad.sum())
            d = np.where(bad, np.maximum(floor, np.finfo(float).tiny), d)
        c = np.sqrt(d)
        C[j, j] = c
        inv = 1.0 / c
        inv_diag.append(inv)
        for i in range(j + 1, n):
            s = A[i, j] - sum(C[i, k] * C[j, k] for k in range(j)) if j else A[i, j]
            C[i, j] = s * inv
    return C, inv_diag, jitter


def _forward(C: dict, inv_diag: list[np.ndarray], b: list[np.ndarray]) -> list[np.ndarray]:
    """Solve C z = b by forward substitution (C lower triangular)."""
    z: list[np.ndarray] = []
    for i in range(len(b)):
        s = b[i] - sum(C[i, k] * z[k] for k in range(i)) if i else b[i]
        z.append(s * inv_diag[i])
    return z


def run_fast_bank(
    y: np.ndarray,
    models: MeasurementModel,
    tuning: Tuning,
    keep_all: bool = False,
    track: int | None = None,
    restart: Restart | None = None,
    shared: bool | None = None,
    innovations: bool = False,
    state: BankState | None = None,
    dt: np.ndarray | None = None,
    out: bank_kernels.OutputBuffers | None = None,
) -> FastBankRun:
    """Filter ``y`` (seeds, steps, 5) with every model of ``models`` (arrays of shape (models,)).

    NaN channels in ``y`` are missing: the update uses the channels present, and a step with
    none is a prediction only (log-likelihood 0 for every model). ``keep_all`` also returns
    every model's residual and innovation covariance (for tests); ``track`` returns the
    posterior mean and covariance history of that one model; ``restart`` re-initialises
    each row's filters after its own step (outputs up to that step are then meaningless).

    ``shared`` (default: whenever it applies) takes the shared-covariance path of
    :func:`_run_shared`: with no missing data, no restarts and nothing else asked for, every
    seed of a model has the same covariances, computed once. ``innovations`` also returns
    model 0's whitened innovations and innovation standard deviations (see
    :class:`FastBankRun`).

    ``state`` (the ``.state`` of the previous block's result) continues a run: the filters
    start from its means and covariances instead of the tuning's x₀, P₀, and step indices
    (``restart.after``, the outputs) count from this block's first step. Per-seed
    covariances in ``state`` (from the general path) that differ between seeds make the
    general path run; where they are the same (one seed), the shared path takes over again.

    ``dt`` (seeds, steps): each step's Δt in nominal steps (:func:`timestep.relative_dt`);
    step k predicts P̂ = P + Δt_k Q. Rows whose every Δt is within
    :data:`timestep.BANK_JITTER` of 1 run exactly as without ``dt`` (a logger's jitter
    moves the probabilities by less than it costs); the others take the general path.

    ``out`` (:class:`bank_kernels.OutputBuffers`, the caller's): the shared path writes its
    outputs into that memory, over the previous call's, instead of fresh memory, so that a
    caller filtering batch after batch of the same size (a sweep's chunks) pays the fresh
    pages' first touch once; the caller keeps nothing of one result when it makes the next
    call. The general path ignores it.
    """
    irregular = irregular_rows(dt, BANK_JITTER)
    dt = np.asarray(dt, dtype=float) if irregular is not None and irregular.any() else None
    plain = not (keep_all or track is not None or restart is not None or state is not None)
    if dt is not None and plain and not irregular.all():   # the regular rows as without dt, then merged
        return _merge_rows(run_fast_bank(y[~irregular], models, tuning, innovations=innovations),
                           run_fast_bank(y[irregular], models, tuning, innovations=innovations, dt=dt[irregular]),
                           irregular)
    chosen = shared is None and dt is None
    if dt is not None:   # per-step Q: every seed's covariances differ
        shared = False
    if chosen:
        shared = not (keep_all or track is not None or restart is not None
                      or (state is not None and not _same_for_every_seed(state.P)))
    if shared:
        run, finite = _run_shared(np.asarray(y, dtype=float), models, tuning, innovations, state, out)
        if not finite and chosen and np.isnan(y).any():
            # missing channels make the covariances differ between seeds: the general path.
            # Looked for only now: a NaN shows as a NaN log-likelihood, so complete data
            # (the usual case) costs no pass over y.
            run = _run_general(y, models, tuning, keep_all, track, restart, innovations, state)
            finite = bool(np.isfinite(run.loglik).all())
    else:
        run = _run_general(y, models, tuning, keep_all, track, restart, innovations, state, dt)
        finite = bool(np.isfinite(run.loglik).all())
    if not finite:
        raise NumericalError("the filter bank produced non-finite log-likelihoods; check the filter tuning "
                             "(Q, R, initial covariance) and the measurement scale")
    return run


def _same_for_every_seed(P: np.ndarray) -> bool:
    P = np.asarray(P)
    return P.ndim == 3 or bool(np.all(P == P[:1]))


def _merge_rows(regular: FastBankRun, irregular: FastBankRun, rows: np.ndarray) -> FastBankRun:
    """One run of the rows of two (their outputs and end states; ``rows`` marks the second's)."""
    def merge(a, b):
        if a is None:
            return None
        if isinstance(a, int):   # counts (jitter, missing steps): the two runs' sum
            return a + b
        out = np.empty((len(rows), *np.shape(b)[1:]), dtype=np.result_type(a, b))
        out[~rows], out[rows] = a, b
        return out
    P_regular = regular.state.P   # (models, 3, 3) from the shared path: the same for each of its rows
    if P_regular.ndim == 3:
        P_regular = np.broadcast_to(P_regular, (int((~rows).sum()), *P_regular.shape))
    end = BankState(merge(regular.state.x, irregular.state.x), merge(P_regular, irregular.state.P),
                    irregular.state.steps)
    return FastBankRun(*(merge(a, b) for a, b in zip(regular[:-1], irregular[:-1], strict=True)), end)


def _run_general(y, models, tuning, keep_all, track, restart, innovations=False, state=None, dt=None) -> FastBankRun:
    """The structure-of-arrays UKF (see the module docstring); ``dt`` (seeds, steps) scales
    each step's Q (None: Q each step)."""
    y = np.asarray(y, dtype=float)
    n_seeds, steps, _ = y.shape
    n_models = np.shape(models.flow_gain)[0]
    batch = (n_seeds, n_models)
    model = MeasurementModel(*(np.asarray(a, dtype=float)[None, :] for a in models))
    w = tuning.weights
    wm0, wm1 = float(w.wm[0]), float(w.wm[1])
    wc0, wc1 = float(w.wc[0]), float(w.wc[1])
    scale = w.scale

    if state is None:
        x = [np.full(batch, tuning.x0[a]) for a in range(N_X)]
        P = {ab: np.full(batch, tuning.P0[ab]) for ab in _TRI_X}
    else:
        P_start = np.asarray(state.P, dtype=float)
        if P_start.ndim == 3:   # shared covariances: the same for every seed
            P_start = P_start[None]
        x = [np.broadcast_to(np.asarray(state.x, dtype=float)[..., a], batch).copy() for a in range(N_X)]
        P = {ab: np.broadcast_to(P_start[..., ab[0], ab[1]], batch).copy() for ab in _TRI_X}
    Q = {ab: tuning.Q[ab] for ab in _TRI_X}
    R = {ab: tuning.R[ab] for ab in _TRI_Y}

    loglik = np.empty((n_seeds, steps, n_models))
    res0 = np.empty((n_seeds, steps, N_Y))
    all_res = np.empty((n_seeds, steps, n_models, N_Y)) if keep_all else None
    all_S = np.empty((n_seeds, steps, n_models, N_Y, N_Y)) if keep_all else None
    present_all = ~np.isnan(y)
    missing_steps = int((~present_all.all(axis=-1)).sum())
    y_obs = np.where(present_all, y, 0.0)
    jitter = 0
    track_x = np.empty((n_seeds, steps, N_X)) if track is not None else None
    track_P = np.empty((n_seeds, steps, N_X, N_X)) if track is not None else None
    white0 = np.empty((n_seeds, steps, N_Y)) if innovations else None
    sd0 = np.empty((n_seeds, steps, N_Y)) if innovations else None
    if restart is not None:
        after = np.asarray(restart.after)[:, None]
        restart_steps = set(int(a) for a in np.unique(restart.after) if a >= 0)

    for k in range(steps):
        if restart is not None and (k - 1) in restart_steps:
            now = after == k - 1     # rows whose new filters start with this step
            x = [np.where(now, restart.x[:, a, None], x[a]) for a in range(N_X)]
            P = {ab: np.where(now, restart.P[:, ab[0], ab[1], None], P[ab]) for ab in _TRI_X}
        # 1. predict: the random walk leaves the mean, adds Q (Δt Q with a time column)
        if dt is None:
            Pp = {ab: P[ab] + Q[ab] if Q[ab] != 0.0 else P[ab] for ab in _TRI_X}
        else:
            Pp = {ab: P[ab] + dt[:, k, None] * Q[ab] if Q[ab] != 0.0 else P[ab] for ab in _TRI_X}
        # 2. sigma points from (x̂, P̂): offsets are the columns of √(n+λ) chol(P̂)
        L, _, jit = _cholesky(Pp, N_X)
        jitter += jit
        off = [[scale * L[a, i] if a >= i else None for a in range(N_X)] for i in range(N_X)]
        pts = [x]
        for sign in (1.0, -1.0):
            for i in range(N_X):
                pts.append([x[a] + sign * off[i][a] if off[i][a] is not None else x[a] for a in range(N_X)])
        # 3. through g, then the weighted mean and spread
        Y = [measure_components(p[0], p[1], p[2], model) for p in pts]
        y_hat = [wm0 * Y[0][c] + wm1 * sum(Y[i][c] for i in range(1, 2 * N_X + 1)) for c in range(N_Y)]
        dY = [[Y[i][c] - y_hat[c] for c in range(N_Y)] for i in range(2 * N_X + 1)]
        S = {}
        for a, b in _TRI_Y:
            outer = sum(dY[i][a] * dY[i][b] for i in range(1, 2 * N_X + 1))
            S[a, b] = wc0 * dY[0][a] * dY[0][b] + wc1 * outer + R[a, b] if wc0 else wc1 * outer + R[a, b]
        D = [[dY[1 + i][c] - dY[1 + N_X + i][c] for c in range(N_Y)] for i in range(N_X)]
        cw = scale * wc1
        Pxy = [[cw * sum(L[a, i] * D[i][c] for i in range(a + 1)) for c in range(N_Y)] for a in range(N_X)]
        yk = y_obs[:, k, :]
        e = [yk[:, c, None] - y_hat[c] for c in range(N_Y)]
        present = present_all[:, k, :]
        n_present = float(N_Y)
        if not present.all():
            # Decouple missing channels (unit variance, zero residual, no cross terms): the
            # update and the likelihood then see the marginal of the channels present.
            pc = [present[:, c, None] for c in range(N_Y)]
            for a, b in _TRI_Y:
                S[a, b] = np.where(pc[a] & pc[b], S[a, b], 1.0 if a == b else 0.0)
            Pxy = [[np.where(pc[c], Pxy[a][c], 0.0) for c in range(N_Y)] for a in range(N_X)]
            e = [np.where(pc[c], e[c], 0.0) for c in range(N_Y)]
            n_present = present.sum(axis=-1)[:, None].astype(float)
        # 4. update through the Cholesky factor of S, without forming K
        C, inv_c, jit = _cholesky(S, N_Y)
        jitter += jit
        wv = _forward(C, inv_c, e)
        U = [_forward(C, inv_c, [Pxy[a][c] for c in range(N_Y)]) for a in range(N_X)]
        x = [x[a] + sum(U[a][c] * wv[c] for c in range(N_Y)) for a in range(N_X)]
        P = {(a, b): Pp[a, b] - sum(U[a][c] * U[b][c] for c in range(N_Y)) for a, b in _TRI_X}
        maha = sum(v * v for v in wv)
        logdet = 2.0 * sum(np.log(c) for c in (C[j, j] for j in range(N_Y)))
        loglik[:, k, :] = -0.5 * (maha + logdet + n_present * LOG_2PI)
        for c in range(N_Y):
            res0[:, k, c] = e[c][:, 0]
        if innovations:
            for c in range(N_Y):
                white0[:, k, c] = np.broadcast_to(wv[c][:, 0], n_seeds)
                sd0[:, k, c] = np.broadcast_to(np.sqrt(S[c, c][:, 0]), n_seeds)
        if track is not None:
            for a in range(N_X):
                track_x[:, k, a] = x[a][:, track]
            for a, b in _TRI_X:
                track_P[:, k, a, b] = track_P[:, k, b, a] = P[a, b][:, track]
        if keep_all:
            for c in range(N_Y):
                all_res[:, k, :, c] = e[c]
            for a, b in _TRI_Y:
                all_S[:, k, :, a, b] = S[a, b]
                all_S[:, k, :, b, a] = S[a, b]
    P_end = np.empty((*batch, N_X, N_X))
    for a, b in _TRI_X:
        P_end[..., a, b] = P_end[..., b, a] = P[a, b]
    done = steps + (state.steps if state is not None else 0)
    end = BankState(np.stack(np.broadcast_arrays(*x), axis=-1), P_end, done)
    return FastBankRun(loglik, res0, jitter, missing_steps, all_res, all_S, track_x, track_P, white0, sd0, end)


#: The covariance recursion has converged once no entry of any model's P changes by more
#: than this in one step, relative to √(P_aa P_bb); from then on its gain, whitening and
#: log-determinant are reused. The recursion contracts by only ~0.94 a step with the
#: default tuning, so what is left to converge is ~17× the last change: 1e-14 keeps the
#: log-likelihoods within 1e-12 of the full recursion (rounding stalls it at ~1e-15).
STEADY_TOLERANCE = 1e-14
STALL_TOLERANCE, STALL_STEPS = 1e-12, 50
_COVARIANCE_CACHE: OrderedDict = OrderedDict()
_CACHE_LOCK = threading.Lock()
_CACHE_SIZE = 32


class Covariances:
    """The data-independent covariance recursion of the shared path, up to its steady state.

    Row k holds what step k of the recursion uses (gain K, whitening C⁻¹ of P_yy = C Cᵀ,
    log|P_yy|, √diag P_yy) and the posterior P after it. Rows are computed on demand with
    :func:`ukf.ukf_step` on the model axis; once every model's P has stopped changing
    (:data:`STEADY_TOLERANCE`), the last row stands for every later step, so the memory is
    O(steps to converge), not O(steps).
    """

    def __init__(self, models: MeasurementModel, tuning: Tuning, P_start: np.ndarray):
        self._column = MeasurementModel(*(np.asarray(a, dtype=float)[:, None] for a in models))
        self._tuning = tuning
        self.n_models = np.shape(models.flow_gain)[0]
        self._x = np.broadcast_to(tuning.x0, (self.n_models, N_X)).copy()
        self._P = np.array(P_start, dtype=float)
        self._rows: dict[str, list] = {key: [] for key in ("K", "whiten", "logdet", "sd", "P", "jitter")}
        self.steady = False
        self._lock = threading.Lock()
        self._best, self._stalled = np.inf, 0
        self._frozen: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self._rows["P"])

    def _h(self, chi):
        return np.stack(measure_components(chi[..., 0], chi[..., 1], chi[..., 2], self._column), axis=-1)

    def extend(self, steps: int) -> None:
        """Compute rows until there are ``steps`` of them or the recursion is steady.

        Under a lock: a Dask worker may run chunks in threads that share the cache.
        """
        with self._lock:
            self._extend(steps)

    def _extend(self, steps: int) -> None:
        t = self._tuning
        zeros = np.zeros((self.n_models, N_Y))
        rows = self._rows
        if self.steady or len(self) >= steps:
            return
        while not self.steady and len(self) < steps:
            step = ukf_step(self._x, self._P, zeros, t.Q, t.R, t.weights, self._h)
            sd = np.sqrt(np.diagonal(step.P, axis1=-2, axis2=-1))
            change = (np.abs(step.P - self._P) / (sd[..., :, None] * sd[..., None, :])).max(axis=(-2, -1))
            self._P = step.P
            rows["K"].append(step.K)
            rows["whiten"].append(np.linalg.inv(step.L_S))
            rows["logdet"].append(2.0 * np.log(np.diagonal(step.L_S, axis1=-2, axis2=-1)).sum(axis=-1))
            rows["sd"].append(np.sqrt(np.diagonal(step.S, axis1=-2, axis2=-1)))
            rows["P"].append(step.P)
            rows["jitter"].append(step.jitter)
            worst = float(change.max())
            if worst < self._best:
                self._best, self._stalled = worst, 0
            else:
                self._stalled += 1
            # steady, or stalled by rounding just above the tolerance (another tuning)
            self.steady = worst < STEADY_TOLERANCE or (self._best < STALL_TOLERANCE and self._stalled >= STALL_STEPS)
        # C order: the compiled loop indexes them as contiguous arrays (a strided gain array
        # makes it compute each entry's address from the strides)
        self._frozen = {key: np.ascontiguousarray(np.stack(value)) for key, value in rows.items()}
        for value in self._frozen.values():
            value.setflags(write=False)

    def rows(self, start: int, steps: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Row indices used by steps ``start … start + steps − 1`` and the stored rows."""
        self.extend(start + steps)
        frozen = self._frozen
        return np.minimum(np.arange(start, start + steps), len(frozen["P"]) - 1), frozen

    def posterior(self, step: int) -> np.ndarray:
        """P after step ``step`` (counting from 0), (models, 3, 3)."""
        self.extend(step + 1)
        P = self._frozen["P"]
        return P[min(step, len(P) - 1)]


def _key(*arrays) -> tuple:
    return tuple((np.asarray(a).shape, np.ascontiguousarray(a, dtype=float).tobytes()) for a in arrays)


def covariances(models: MeasurementModel, tuning: Tuning) -> Covariances:
    """The covariance recursion of ``models`` from P₀, computed once per process and reused.

    Keyed by the bytes of the tuning and the models, so every chunk of a sweep (and every
    block of a long run) a worker process filters shares one recursion.
    """
    w = tuning.weights
    key = _key(*models, tuning.x0, tuning.P0, tuning.Q, tuning.R, w.wm, w.wc, [w.scale])
    with _CACHE_LOCK:
        cov = _COVARIANCE_CACHE.get(key)
        if cov is None:
            cov = _COVARIANCE_CACHE[key] = Covariances(models, tuning, tuning.P0)
            while len(_COVARIANCE_CACHE) > _CACHE_SIZE:
                _COVARIANCE_CACHE.popitem(last=False)
        else:
            _COVARIANCE_CACHE.move_to_end(key)
    return cov


def _shared_start(models, tuning, state) -> tuple[Covariances, int, np.ndarray]:
    """The covariance recursion, the row to start from, and the means (seeds, models, 3)."""
    n_models = np.shape(models.flow_gain)[0]
    if state is None:
        return covariances(models, tuning), 0, None
    P = np.asarray(state.P, dtype=float)
    if P.ndim == 4:
        if not np.all(P == P[:1]):
            raise ValueError("the shared path needs the same covariances for every seed; use shared=False")
        P = P[0]
    x = np.array(state.x, dtype=float)                       # (seeds, models, 3), updated in place
    cov = covariances(models, tuning)
    if state.steps > 0 and np.array_equal(cov.posterior(state.steps - 1), P):
        return cov, state.steps, x
    return Covariances(models, tuning, np.broadcast_to(P, (n_models, N_X, N_X))), 0, x


def _run_shared(y: np.ndarray, models: MeasurementModel, tuning: Tuning, innovations: bool = False,
                state: BankState | None = None,
                out: bank_kernels.OutputBuffers | None = None) -> tuple[FastBankRun, bool]:
    """The same filters when every seed of a model shares its covariances; with whether
    every log-likelihood is finite.

    Eq. 21 is affine in the state for a fixed θ (:func:`pump.affine_form`), so the unscented
    transform is exact and P, P_yy and the gain follow a recursion that never sees the
    data. It runs once per model and tuning (:class:`Covariances`, cached, up to its steady
    state); then each filter only carries its mean: ŷ = H x + b, e = y − ŷ, x ← x + K e,
    w = C⁻¹ e and log f = −½(wᵀw + log|P_yy| + n log 2π), three small batched products a
    step for all seeds at once. Not valid with missing channels (they make the covariances
    differ between seeds), so :func:`run_fast_bank` only takes this path without them.
    """
    n_seeds, steps, _ = y.shape
    model = MeasurementModel(*(np.asarray(a, dtype=float) for a in models))
    n_models = np.shape(model.flow_gain)[0]
    H, b = affine_form(model)                                # (M, 5, 3), (M, 5)
    cov, first, x = _shared_start(model, tuning, state)
    row, rec = cov.rows(first, steps)
    gains, whiten, logdet, sd = rec["K"], rec["whiten"], rec["logdet"], rec["sd"]
    jitter = int(rec["jitter"][row].sum())

    if x is None:
        x = np.broadcast_to(tuning.x0, (n_seeds, n_models, N_X)).copy()
    loglik, res0, white0, finite = bank_kernels.shared_means(y, H, b, gains, whiten, logdet, row, x, innovations,
                                                               out=out)
    sd0 = np.broadcast_to(sd[row, 0][None], (n_seeds, steps, N_Y)) if innovations else None
    done = (state.steps if state is not None else 0) + steps
    P_end = cov.posterior(first + steps - 1) if steps else (tuning.P0 if state is None else state.P)
    end = BankState(x, P_end, done)
    return FastBankRun(loglik, res0, jitter, 0, white_normal=white0, sd_normal=sd0, state=end), finite
