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


def _imm_step(obs, present, base, delta, Q, log_switch, sigma, wm, wc, scale, consts, x, P, log_mu, mu,
              work):     # pragma: no cover (compiled)
    """One step of one row's IMM, in place: its models' means ``x`` (models, 5), covariances
    ``P`` and log probabilities ``log_mu`` from the measurement ``obs`` (m,) (``present``: its
    channels there), θ = ``base`` + s ``delta``; ``mu`` the models' probabilities after it,
    ``work`` the scratch arrays of :func:`_work`. Returns (jitter, log p(y | the past), the
    mixture's ŝ, ṡ and their covariance's (0, 0), (0, 1), (1, 1))."""
    xm, Pm, log_c, loglik, w, L, chi, Y, yh, Syy, Pxy, C, U, e, wv, th = work
    m = obs.shape[0]
    n_models = Q.shape[0]
    n = 5
    n_pts = 2 * n + 1
    gamma0, plungers, k_flow, k_press, eta_v, eta_hm = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    jitter = 0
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
        if present[c]:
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
                th[t] = base[t] + s_ * delta[t]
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
            if present[c]:
                e[c] = obs[c] - yh[c]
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
    ms = 0.0
    mr = 0.0
    for j in range(n_models):
        log_mu[j] -= norm
        m_j = math.exp(log_mu[j])
        mu[j] = m_j
        ms += m_j * x[j, 3]
        mr += m_j * x[j, 4]
    c00 = 0.0
    c01 = 0.0
    c11 = 0.0
    for j in range(n_models):
        m_j = mu[j]
        ds = x[j, 3] - ms
        dr = x[j, 4] - mr
        c00 += m_j * (P[j, 3, 3] + ds * ds)
        c01 += m_j * (P[j, 3, 4] + ds * dr)
        c11 += m_j * (P[j, 4, 4] + dr * dr)
    return jitter, norm, ms, mr, c00, c01, c11


def _work(n_models, m):     # pragma: no cover (compiled)
    """The scratch arrays of :func:`_imm_step`, made once per call of a loop."""
    n = 5
    n_pts = 2 * n + 1
    return (np.empty((n_models, n)), np.empty((n_models, n, n)), np.empty(n_models), np.empty(n_models),
            np.empty((n_models, n_models)), np.empty((n, n)), np.empty((n_pts, n)), np.empty((n_pts, m)),
            np.empty(m), np.empty((m, m)), np.empty((n, m)), np.empty((m, m)), np.empty((m, n)), np.empty(m),
            np.empty(m), np.empty(4))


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
    jitter = 0
    x = np.empty((n_models, n))
    P = np.empty((n_models, n, n))
    log_mu = np.empty(n_models)
    mu = np.empty(n_models)
    work = _work(n_models, m)
    for r in range(rows):
        for j in range(n_models):
            log_mu[j] = logmu_init[r, j]
            for a in range(n):
                x[j, a] = x_init[r, j, a]
                for b in range(n):
                    P[j, a, b] = P_init[r, j, a, b]
        for k in range(max(start[r], 0), steps):
            jit, norm, ms, mr, c00, c01, c11 = _imm_step(obs[r, k], present[r, k], base[r], delta[r], Q, log_switch,
                                                         sigma, wm, wc, scale, consts, x, P, log_mu, mu, work)
            jitter += jit
            out_loglik[r, k] = norm          # log p(y_k | y_<k), the IMM's
            for j in range(n_models):
                out_modes[r, k, j] = mu[j]
            out_s[r, k] = ms
            out_rate[r, k] = mr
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


def _stream_rows(y, assessed, slots, k0, times, methods, from_reported, every, sev_x, sev_P, sev_mu, sev_on,
                 sev_last, sev_reached, sev_t0, base, delta, limits, Q, log_switch, sigma, wm, wc, scale, consts, z,
                 out_s, out_cov, reported, ev_index, ev_value):     # pragma: no cover (compiled)
    """A stream's batch through every pump's severity filters, in place, as
    :func:`pumpdiag_cli.monitor.severity.advance_numpy` does it with numpy (the reference; a
    test holds them equal): the samples ``y`` (G, n, m) of the fleet's pumps ``slots`` from
    their steps ``k0``, ``assessed`` (G, methods, n) their Eq. 13 states; the fleet's arrays
    ``sev_*`` (indexed by slot) carried on. Each event method's reported fault (``reported``
    (event methods, n), scratch) as :func:`pumpdiag_cli.prognosis.rul.current_fault` gives it;
    a (pump, method, step) reporting one is an event when the step is a ``every``-th or ŝ
    first reaches the fault's limit there: ``ev_index[e]`` = (pump g, event method, step i,
    fault, 1 if the limit was first reached there, the step it was first reached or −1),
    ``ev_value[e]`` = (ŝ, its interval, ṡ, the RUL's median and interval (∞: not reached),
    the RUL's time (NaN at step 0)). Returns (events, jitter)."""
    G, n, m = y.shape
    F = delta.shape[0]
    Me = methods.shape[0]
    J = assessed.shape[1]
    n_models = Q.shape[0]
    work = _work(n_models, m)
    mu = np.empty(n_models)
    present = np.empty(m, np.bool_)
    jitter = 0
    count = 0
    for g in range(G):
        p = slots[g]
        for jm in range(Me):     # the fault it reports: its last definite state, held while unknown
            last = sev_last[p, methods[jm]]
            for i in range(n):
                a = assessed[g, methods[jm], i]
                if a >= 0:
                    last = a
                reported[jm, i] = last - 1 if last >= 1 else -1
        for j in range(J):
            for i in range(n):
                if assessed[g, j, i] >= 0:
                    sev_last[p, j] = assessed[g, j, i]
        if sev_t0[p] != sev_t0[p] and k0[g] == 0:
            sev_t0[p] = times[g, 0]
        for f in range(F):
            start = 0
            if from_reported and not sev_on[p, f]:   # from the step an event method first reports it
                start = n
                for i in range(n):
                    for jm in range(Me):
                        if reported[jm, i] == f and start == n:
                            start = i
                if start == n:
                    continue
            sev_on[p, f] = True
            for i in range(start, n):
                for c in range(m):
                    present[c] = y[g, i, c] == y[g, i, c]
                jit, norm, ms, mr, c00, c01, c11 = _imm_step(y[g, i], present, base, delta[f], Q, log_switch, sigma,
                                                             wm, wc, scale, consts, sev_x[p, f], sev_P[p, f],
                                                             sev_mu[p, f], mu, work)
                jitter += jit
                out_s[f, i, 0] = ms
                out_s[f, i, 1] = mr
                out_cov[f, i, 0] = c00
                out_cov[f, i, 1] = c01
                out_cov[f, i, 2] = c11
        for jm in range(Me):
            j = methods[jm]
            for i in range(n):
                f = reported[jm, i]
                if f < 0:
                    continue
                step = k0[g] + i
                s = out_s[f, i, 0]
                first = s >= limits[f] and sev_reached[p, j, f] < 0
                if first:
                    sev_reached[p, j, f] = step
                if not (first or (every > 0 and (step + 1) % every == 0)):
                    continue
                rate, C, B, A = out_s[f, i, 1], out_cov[f, i, 0], out_cov[f, i, 1], out_cov[f, i, 2]
                sd = np.sqrt(_max0(C))
                never = not math.isfinite(limits[f])
                lim = 0.0 if never else limits[f]
                ev_index[count, 0] = g
                ev_index[count, 1] = jm
                ev_index[count, 2] = i
                ev_index[count, 3] = f
                ev_index[count, 4] = 1 if first else 0
                ev_index[count, 5] = sev_reached[p, j, f]
                ev_value[count, 0] = s
                ev_value[count, 1] = s - z * sd
                ev_value[count, 2] = s + z * sd
                ev_value[count, 3] = rate
                for q in range(3):
                    zq = 0.0 if q == 0 else -z if q == 1 else z
                    t = np.inf if never and s == s else _rul_quantile(s, rate, C, B, A, lim, zq)
                    ev_value[count, 4 + q] = t
                if step == 0:
                    ev_value[count, 7] = np.nan
                else:
                    t_i = times[g, i]
                    dt = 1.0 if t_i != t_i else (t_i - sev_t0[p]) / step     # the mean Δt so far
                    ev_value[count, 7] = ev_value[count, 4] * dt
                count += 1
    return count, jitter


def _max0(v):     # pragma: no cover (compiled)
    """``np.maximum(v, 0.0)`` of one number (NaN stays NaN)."""
    return v if (v != v or v > 0.0) else 0.0


def _rul_quantile(mean_s, rate, C, B, A, limit, z):     # pragma: no cover (compiled)
    """:func:`pumpdiag_cli.prognosis.rul._quantile` of one (ŝ, ṡ, their covariance [[C, B],
    [B, A]]) (a test holds the two equal): the t ≥ 0 where (ŝ + ṡ t − L)/σ(t) = z first; 0 if
    already past, ∞ if never."""
    b = mean_s - limit
    a = rate
    g0 = b / np.sqrt(C)
    if A > 0:
        g_inf = a / np.sqrt(A)
    else:
        g_inf = np.sign(a) * np.inf
    if z == 0.0:
        t = -b / a if a > 0 else np.inf
    else:
        qa = a * a - z * z * A
        qb = a * b - z * z * B
        qc = b * b - z * z * C
        disc2 = qb * qb - qa * qc
        disc = np.sqrt(_max0(disc2))
        r1 = (-qb - disc) / qa
        r2 = (-qb + disc) / qa
        small = abs(qa) < 1e-300
        if small:
            lin = -qc / (2.0 * qb)            # qa ≈ 0: the equation is linear
            r1 = lin
            r2 = lin
        t = np.inf
        for root in (r1, r2):
            if (root >= 0 and math.isfinite(root) and (b + a * root) * z >= 0 and (disc2 >= 0 or small)
                    and root < t):
                t = root
    if g0 >= z:
        t = 0.0
    elif g0 < z and g_inf <= z and not math.isfinite(t):
        t = np.inf
    return np.nan if mean_s != mean_s else t

def kernel(name: str):
    """The compiled ``imm`` (:func:`_imm_rows`) or ``stream`` (:func:`_stream_rows`) loop,
    compiled once per process (numba caches it on disk). Every compiled function they call is
    in this module, so that numba's cache, which is keyed by this file, never keeps a loop
    built with an older helper."""
    if not _KERNEL:
        import numba

        def jit(fn):
            return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)

        # the loops call their helpers by this module's global names: compiled first, so that
        # numba finds compiled functions there
        for helper in ("_cholesky_into", "_imm_step", "_work", "_max0", "_rul_quantile"):
            globals()[helper] = jit(globals()[helper])
        _KERNEL["imm"] = jit(_imm_rows)
        _KERNEL["stream"] = jit(_stream_rows)
    return _KERNEL[name]


def pump_constants(pump) -> np.ndarray:
    """The pump's constants the compiled g needs: (γ₀, plungers, the flow's and the
    pressure's gain factors, η_v, η_hm)."""
    d, r = pump.plunger_diameter_mm * MM_TO_M, pump.distribution_radius_mm * MM_TO_M
    return np.array([math.radians(pump.swash_angle_deg), float(pump.plungers),
                     math.pi * d ** 2 * RPM_TO_REV_PER_S * 2.0 * r / 4.0 * M3S_TO_LMIN,
                     1.0 / (math.pi * d ** 2 * r) / MPA_TO_PA,
                     pump.volumetric_efficiency, pump.hydromechanical_efficiency])


def estimate_compiled(config, tuning, y_obs, present_all, base_theta, delta_theta, start, out_s, out_rate,
                      out_cov, out_modes, initial=None) -> SeverityRun:
    """:func:`pumpdiag_cli.prognosis.severity.estimate_severity`'s IMM as one compiled loop over rows and
    steps (compiled once per process; numba caches it on disk), into the ``out_*`` arrays.
    ``initial``: each row's (models' means, covariances, log probabilities) to start from
    (default the prior); the run's ``final`` holds the last ones."""
    kernel("imm")
    consts = pump_constants(config.pump)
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
