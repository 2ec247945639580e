"""The severity IMM of :mod:`pumpdiag_cli.prognosis.severity` as one compiled (numba) loop over rows
and steps: the same filter as its numpy batch, step for step (``tests/test_severity.py``
holds the two equal to 1e-12), with every small matrix in local arrays, so that a row's
models, sigma points and Cholesky factors never leave the cache. Used when
:func:`pumpdiag_cli.compiled.enabled`; numpy stays the reference.
"""

from __future__ import annotations

import math

import numpy as np

from pumpdiag_cli.filters.ukf import JITTER
from pumpdiag_cli.prognosis.severity_state import N_AUG, SeverityRun
from pumpdiag_cli.units import M3S_TO_LMIN, MM_TO_M, MPA_TO_PA, RPM_TO_REV_PER_S

_KERNEL: dict = {}


def _cholesky_into(A, L, n):     # pragma: no cover (compiled)
    """:func:`_cholesky` of one matrix, A[:n, :n] → L (lower, zeros above), in the compiled
    loop; returns the number of pivots raised to the floor."""
    jitter = 0
    for a in range(n):
        for b in range(n):
            L[a, b] = 0.0
    for j in range(n):
        d = A[j, j]
        for t in range(j):
            d -= L[j, t] * L[j, t]
        floor = JITTER * abs(A[j, j])
        if not d > floor:
            jitter += 1
            d = max(floor, 2.2250738585072014e-308)
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            v = A[i, j]
            for t in range(j):
                v -= L[i, t] * L[j, t]
            L[i, j] = v / L[j, j]
    return jitter


def _imm_rows(obs, present, start, base, delta, x_init, P_init, logmu_init, Q, log_switch, sigma, wm, wc, scale,
              consts, out_s, out_rate, out_cov, out_modes, out_x, out_loglik, out_xf, out_Pf,
              out_logmuf):     # pragma: no cover (compiled)
    """The IMM of :func:`estimate_severity`, one row at a time with the row's numbers in
    small local arrays (the numpy batch path is the reference; a test holds them equal).
    Row r starts from its models' means ``x_init[r]``, covariances ``P_init[r]`` and log
    probabilities ``logmu_init[r]`` and leaves its last ones in ``out_xf``, ``out_Pf`` and
    ``out_logmuf`` (a stream continues from them)."""
    rows, steps, m = obs.shape
    n_models = Q.shape[0]
    n = 5
    n_pts = 2 * n + 1
    gamma0, plungers, k_flow, k_press, eta_v, eta_hm = consts
    jitter = 0
    x = np.empty((n_models, n))
    P = np.empty((n_models, n, n))
    xm = np.empty((n_models, n))
    Pm = np.empty((n_models, n, n))
    log_mu = np.empty(n_models)
    log_c = np.empty(n_models)
    loglik = np.empty(n_models)
    w = np.empty((n_models, n_models))
    L = np.empty((n, n))
    chi = np.empty((n_pts, n))
    Y = np.empty((n_pts, m))
    yh = np.empty(m)
    Syy = np.empty((m, m))
    Pxy = np.empty((n, m))
    C = np.empty((m, m))
    U = np.empty((m, n))
    e = np.empty(m)
    wv = np.empty(m)
    th = np.empty(4)
    for r in range(rows):
        for j in range(n_models):
            log_mu[j] = logmu_init[r, j]
            for a in range(n):
                x[j, a] = x_init[r, j, a]
                for b in range(n):
                    P[j, a, b] = P_init[r, j, a, b]
        for k in range(max(start[r], 0), steps):
            # interaction: μ_{i|j} ∝ Π[i, j] μ_i, mixed means and covariances
            for j in range(n_models):
                top = -np.inf
                for i in range(n_models):
                    v = log_switch[i, j] + log_mu[i]
                    if v > top:
                        top = v
                acc = 0.0
                for i in range(n_models):
                    acc += math.exp(log_switch[i, j] + log_mu[i] - top)
                log_c[j] = top + math.log(acc)
                for i in range(n_models):
                    w[i, j] = math.exp(log_switch[i, j] + log_mu[i] - log_c[j])
                for a in range(n):
                    v = 0.0
                    for i in range(n_models):
                        v += w[i, j] * x[i, a]
                    xm[j, a] = v
                for a in range(n):
                    for b in range(n):
                        v = 0.0
                        for i in range(n_models):
                            v += w[i, j] * (P[i, a, b] + (x[i, a] - xm[j, a]) * (x[i, b] - xm[j, b]))
                        Pm[j, a, b] = v
            n_present = 0
            for c in range(m):
                if present[r, k, c]:
                    n_present += 1
            for j in range(n_models):
                xj = xm[j]
                Pj = Pm[j]
                # predict: s ← s + ṡ, P ← F P Fᵀ + Q
                xj[3] += xj[4]
                for b in range(n):
                    Pj[3, b] += Pj[4, b]
                for a in range(n):
                    Pj[a, 3] += Pj[a, 4]
                for a in range(n):
                    for b in range(n):
                        Pj[a, b] += Q[j, a, b]
                # sigma points from the lower Cholesky factor (counted jitter on a bad pivot)
                jitter += _cholesky_into(Pj, L, n)
                for a in range(n):
                    chi[0, a] = xj[a]
                for i in range(n):
                    for a in range(n):
                        chi[1 + i, a] = xj[a] + scale * L[a, i]
                        chi[1 + n + i, a] = xj[a] - scale * L[a, i]
                # g of the predicted mean (for R) and of every point
                for p in range(-1, n_pts):
                    s_ = xj[3] if p < 0 else chi[p, 3]
                    for t in range(4):
                        th[t] = base[r, t] + s_ * delta[r, t]
                    tan_g = math.tan(gamma0 + th[0])
                    z = plungers + th[2]
                    flow = k_flow * z * (tan_g + th[3]) * eta_v
                    press = 2.0 * (2.0 * math.pi / z) * k_press / tan_g * eta_hm
                    if p < 0:
                        src = xj
                    else:
                        src = chi[p]
                    g3 = press * src[1] + src[2] + th[1]
                    g4 = flow * src[0]
                    if p < 0:
                        e[0], e[1], e[2], e[3], e[4] = src[0], src[1], src[2], g3, g4   # y_pred, for R
                    else:
                        Y[p, 0], Y[p, 1], Y[p, 2], Y[p, 3], Y[p, 4] = src[0], src[1], src[2], g3, g4
                for c in range(m):
                    v = 0.0
                    for p in range(n_pts):
                        v += wm[p] * Y[p, c]
                    yh[c] = v
                for a in range(m):
                    for b in range(a + 1):
                        v = 0.0
                        for p in range(n_pts):
                            v += wc[p] * (Y[p, a] - yh[a]) * (Y[p, b] - yh[b])
                        Syy[a, b] = v
                        Syy[b, a] = v
                    Syy[a, a] += (sigma[a] * e[a]) ** 2
                for a in range(n):
                    for b in range(m):
                        v = 0.0
                        for i in range(n):
                            v += scale * L[a, i] * ((Y[1 + i, b] - yh[b]) - (Y[1 + n + i, b] - yh[b]))
                        Pxy[a, b] = wc[1] * v
                for c in range(m):
                    if present[r, k, c]:
                        e[c] = obs[r, k, c] - yh[c]
                    else:
                        e[c] = 0.0
                        for b in range(m):
                            Syy[c, b] = 0.0
                            Syy[b, c] = 0.0
                        Syy[c, c] = 1.0
                        for a in range(n):
                            Pxy[a, c] = 0.0
                # C = chol(Syy); U = C⁻¹ P_xyᵀ; wv = C⁻¹ e
                jitter += _cholesky_into(Syy, C, m)
                logdet = 0.0
                quad = 0.0
                for i in range(m):
                    v = e[i]
                    for t in range(i):
                        v -= C[i, t] * wv[t]
                    wv[i] = v / C[i, i]
                    quad += wv[i] * wv[i]
                    logdet += 2.0 * math.log(C[i, i])
                    for a in range(n):
                        v = Pxy[a, i]
                        for t in range(i):
                            v -= C[i, t] * U[t, a]
                        U[i, a] = v / C[i, i]
                for a in range(n):
                    v = 0.0
                    for i in range(m):
                        v += U[i, a] * wv[i]
                    x[j, a] = xj[a] + v
                for a in range(n):
                    for b in range(a + 1):
                        v = 0.0
                        for i in range(m):
                            v += U[i, a] * U[i, b]
                        pa = Pj[a, b] - v
                        pb = Pj[b, a] - v
                        P[j, a, b] = 0.5 * (pa + pb)
                        P[j, b, a] = P[j, a, b]
                loglik[j] = -0.5 * (quad + logdet + n_present * 1.8378770664093453)
            top = -np.inf
            for j in range(n_models):
                log_mu[j] = log_c[j] + loglik[j]
                if log_mu[j] > top:
                    top = log_mu[j]
            acc = 0.0
            for j in range(n_models):
                acc += math.exp(log_mu[j] - top)
            norm = top + math.log(acc)
            out_loglik[r, k] = norm          # log p(y_k | y_<k), the IMM's
            ms = 0.0
            mr = 0.0
            for j in range(n_models):
                log_mu[j] -= norm
                mu = math.exp(log_mu[j])
                out_modes[r, k, j] = mu
                ms += mu * x[j, 3]
                mr += mu * x[j, 4]
            out_s[r, k] = ms
            out_rate[r, k] = mr
            c00 = 0.0
            c01 = 0.0
            c11 = 0.0
            for j in range(n_models):
                mu = out_modes[r, k, j]
                ds = x[j, 3] - ms
                dr = x[j, 4] - mr
                c00 += mu * (P[j, 3, 3] + ds * ds)
                c01 += mu * (P[j, 3, 4] + ds * dr)
                c11 += mu * (P[j, 4, 4] + dr * dr)
            out_cov[r, k, 0, 0] = c00
            out_cov[r, k, 0, 1] = c01
            out_cov[r, k, 1, 0] = c01
            out_cov[r, k, 1, 1] = c11
        for a in range(n):
            v = 0.0
            for j in range(n_models):
                v += math.exp(log_mu[j]) * x[j, a]
            out_x[r, a] = v
        for j in range(n_models):
            out_logmuf[r, j] = log_mu[j]
            for a in range(n):
                out_xf[r, j, a] = x[j, a]
                for b in range(n):
                    out_Pf[r, j, a, b] = P[j, a, b]
    return jitter


def estimate_compiled(config, tuning, y_obs, present_all, base_theta, delta_theta, start, out_s, out_rate,
                      out_cov, out_modes, initial=None) -> SeverityRun:
    """:func:`pumpdiag_cli.prognosis.severity.estimate_severity`'s IMM as one compiled loop over rows and
    steps (compiled once per process; numba caches it on disk), into the ``out_*`` arrays.
    ``initial``: each row's (models' means, covariances, log probabilities) to start from
    (default the prior); the run's ``final`` holds the last ones."""
    if not _KERNEL:
        import numba

        def jit(fn):
            return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)

        # the loop calls its helper by this module's global name: compiled first, so that
        # numba finds a compiled function there
        globals()["_cholesky_into"] = jit(_cholesky_into)
        _KERNEL["imm"] = jit(_imm_rows)
    pump = config.pump
    d, r = pump.plunger_diameter_mm * MM_TO_M, pump.distribution_radius_mm * MM_TO_M
    consts = np.array([math.radians(pump.swash_angle_deg), float(pump.plungers),
                       math.pi * d ** 2 * RPM_TO_REV_PER_S * 2.0 * r / 4.0 * M3S_TO_LMIN,
                       1.0 / (math.pi * d ** 2 * r) / MPA_TO_PA,
                       pump.volumetric_efficiency, pump.hydromechanical_efficiency])
    w = tuning.weights
    rows, n_models = len(y_obs), len(tuning.Q)
    if initial is None:
        initial = prior_state(tuning, rows)
    x_init, P_init, logmu_init = (np.ascontiguousarray(a, dtype=float) for a in initial)
    out_x = np.empty((rows, N_AUG))
    out_loglik = np.full(out_s.shape, np.nan)
    final = (np.empty((rows, n_models, N_AUG)), np.empty((rows, n_models, N_AUG, N_AUG)), np.empty((rows, n_models)))
    jitter = _KERNEL["imm"](np.ascontiguousarray(y_obs), np.ascontiguousarray(present_all), start.astype(np.int64),
                            np.ascontiguousarray(base_theta, dtype=float), np.ascontiguousarray(delta_theta, dtype=float),
                            x_init, P_init, logmu_init, np.ascontiguousarray(tuning.Q), tuning.log_switch, tuning.sigma,
                            np.asarray(w.wm, dtype=float), np.asarray(w.wc, dtype=float), float(w.scale), consts,
                            out_s, out_rate, out_cov, out_modes, out_x, out_loglik, *final)
    return SeverityRun(out_s, out_rate, out_cov, out_modes, out_x, int(jitter), out_loglik, final=final)


def prior_state(tuning, rows: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every row's severity filter at its start: each model's mean x₀, covariance P₀ and
    log probability −log(models) (the IMM's state, as :func:`estimate_compiled` takes it)."""
    n_models = len(tuning.Q)
    return (np.broadcast_to(tuning.x0, (rows, n_models, N_AUG)),
            np.broadcast_to(tuning.P0, (rows, n_models, N_AUG, N_AUG)),
            np.full((rows, n_models), -math.log(n_models)))
