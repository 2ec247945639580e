"""Online severity of an isolated fault (beyond the paper): how large it is and how fast it grows.

For a fault F with catalogued change Δθ_F, the severity s scales it: θ = θ_base + s·Δθ_F
(s = 1 is the catalogued change; θ_base = 0 for a single fault, Δθ_F₁ for the second fault of
a pair on the updated model set, SPEC §8). The estimator is an interacting multiple model
(IMM; Blom & Bar-Shalom 1988) of unscented Kalman filters on the state augmented with s and
its rate ṡ, each

    x = (N, M, p_i, s, ṡ),   x_k = F x_{k−1} + w_k,   F: s ← s + ṡ (constant velocity),
    y_k = g(x_k[:3], θ_base + s_k Δθ_F) (1 + σ ε_k),

whose measurement is nonlinear in s (tan(γ + sΔγ) and z + sΔz in Eq. 21), so the
unscented transform is doing real work here. The models differ only in Q on (s, ṡ): the
discretised white-noise acceleration model with intensity q = (c/T)² / T, so that the rate
ṡ, left to itself, wanders by c/T over one ramp of T steps, one c per model
(``prognosis.rate_change``; the first is the quiet model). With ``prognosis.manoeuvre:
rate_jump`` a manoeuvre model's Q is on ṡ alone, (c/T)² per step: the rate jumps, and s
follows it (a kink of the profile is one such jump). Markov switching: the quiet model
is left with probability ``switch_probability`` per step (to each other model alike), another
model returns to it after ``manoeuvre_steps`` on average. Each step: mix the models'
posteriors with weights P(model i before | model j now) (moment-matched), run every model's
UKF step, update the model probabilities from their likelihoods in log space; the output is
the moment-matched Gaussian of the mixture. One c is the single filter.

Each model's step is :func:`pumpdiag_cli.filters.ukf.ukf_step` after the linear prediction; it runs
batched over every row × model at once (numpy, the loop over steps only), or as one compiled
loop over rows and steps (numba, when :func:`pumpdiag_cli.compiled.enabled`; in
:mod:`pumpdiag_cli.prognosis.severity_kernel`); tests hold the three equal.

Noise: R is the *data's* noise, σ = ``noise.relative_sigma`` (one or one per channel) of the
predicted measurement (with ``prognosis.model_uncertainty`` u, √(σ² + u²): the model's own
error, e.g. the calibrated gains' uncertainty), not the diagnosis filters' inflated 5 % (which would make every
interval about five times too wide). Q on (N, M, p_i) is the diagnosis filters' ×
``prognosis.state_noise``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pumpdiag_cli.config import Config
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.timestep import irregular_rows
from pumpdiag_cli.filters.ukf import JITTER, LOG_2PI, UnscentedWeights, unscented_weights
from pumpdiag_cli.prognosis.severity_state import N_AUG, SeverityRun
from pumpdiag_cli.pump.model import measurement_model

S, RATE = 3, 4
#: Prior standard deviation of s where a filter starts: one catalogued change (wide; the data
#: pin s down within a few steps).
PRIOR_SEVERITY_SD = 1.0
#: Prior standard deviation of ṡ, in units of 1/T (the linear ramp's rate).
PRIOR_RATE_SD = 3.0


class SeverityTuning(NamedTuple):
    """The constants of every severity filter: one constant-velocity model per rate change c."""

    x0: np.ndarray        # (5,) prior mean: the operating point, s = 0, ṡ = 0
    P0: np.ndarray        # (5, 5)
    Q: np.ndarray         # (models, 5, 5) process noise of each model (they differ on (s, ṡ) only)
    F: np.ndarray         # (5, 5) the constant-velocity transition
    log_switch: np.ndarray   # (models, models) log Π, Π[i, j] = P(model j now | model i before)
    sigma: np.ndarray     # (5,) relative measurement noise assumed per channel (the data's)
    weights: UnscentedWeights
    diffusion: float = 0.0   # the part of Q_ss that is a random walk of s (grows as Δt, not Δt³)


def severity_tuning(config: Config) -> SeverityTuning:
    """Q, P₀, F and Π of the severity filter(s) (see the module docstring)."""
    base = filter_tuning(config)
    f, p = config.filter, config.prognosis
    t = config.schedule.ramp_steps
    rates = np.atleast_1d(np.asarray(p.rate_change, dtype=float))
    q = (rates / t) ** 2 / t      # white-noise acceleration intensity of each model
    Q = np.zeros((len(rates), N_AUG, N_AUG))
    Q[:, :3, :3] = p.state_noise * base.Q
    Q[:, 3:, 3:] = q[:, None, None] * np.array([[1.0 / 3.0, 0.5], [0.5, 1.0]])
    if p.manoeuvre == "rate_jump":   # a manoeuvre model: ṡ jumps by c/T per step (sd), s follows it
        Q[1:, 3:, 3:] = 0.0
        Q[1:, RATE, RATE] = (rates[1:] / t) ** 2
    P0 = np.zeros((N_AUG, N_AUG))
    P0[:3, :3] = base.P0
    P0[S, S] = PRIOR_SEVERITY_SD ** 2
    P0[RATE, RATE] = (PRIOR_RATE_SD / t) ** 2
    F = np.eye(N_AUG)
    F[S, RATE] = 1.0
    x0 = np.concatenate([base.x0, [0.0, 0.0]])
    n = len(rates)
    with np.errstate(divide="ignore"):
        if n == 1:
            log_switch = np.zeros((1, 1))
        else:
            # model 0 is the quiet one: it is left with probability p per step (to each
            # manoeuvre model alike); a manoeuvre model returns to it after τ steps on average
            pi = np.zeros((n, n))
            pi[0, 1:] = p.switch_probability / (n - 1)
            pi[0, 0] = 1.0 - p.switch_probability
            pi[1:, 0] = 1.0 / p.manoeuvre_steps
            pi[np.arange(1, n), np.arange(1, n)] = 1.0 - 1.0 / p.manoeuvre_steps
            log_switch = np.log(pi)
    sigma = np.broadcast_to(np.asarray(config.noise.relative_sigma, dtype=float), (5,)).copy()
    if p.model_uncertainty is not None:   # the model's own (calibration's) error, beside the data's noise
        sigma = np.sqrt(sigma ** 2 + np.broadcast_to(np.asarray(p.model_uncertainty, dtype=float), (5,)) ** 2)
    return SeverityTuning(x0, P0, Q, F, log_switch, sigma,
                          unscented_weights(N_AUG, f.ukf_alpha, f.ukf_beta, f.ukf_kappa))


def _h(chi: np.ndarray, base: np.ndarray, delta: np.ndarray, pump) -> np.ndarray:
    """g of sigma points (points, 5, rows) with θ = base + s Δθ; base, delta (4, rows)."""
    theta = base.T[None] + chi[:, S][:, :, None] * delta.T[None]      # (points, rows, 4)
    model = measurement_model(theta, pump)
    p_o = model.pressure_gain * chi[:, 1] + chi[:, 2] + model.pressure_offset
    q = model.flow_gain * chi[:, 0]
    return np.stack([chi[:, 0], chi[:, 1], chi[:, 2], p_o, q], axis=1)


def _cholesky(A: np.ndarray) -> tuple[np.ndarray, int]:
    """Lower Cholesky factors of symmetric matrices stored (n, n, rows), the batch on the
    last axis; a non-positive pivot is raised to ``JITTER ×`` its diagonal entry (counted)."""
    n = A.shape[0]
    C = np.zeros_like(A)
    jitter = 0
    for j in range(n):
        d = A[j, j] - (C[j, :j] ** 2).sum(axis=0)
        floor = JITTER * np.abs(A[j, j])
        bad = ~(d > floor)
        if bad.any():
            jitter += int(bad.sum())
            d = np.where(bad, np.maximum(floor, np.finfo(float).tiny), d)
        C[j, j] = np.sqrt(d)
        if j + 1 < n:
            C[j + 1:, j] = (A[j + 1:, j] - (C[j + 1:, :j] * C[j, :j][None]).sum(axis=1)) / C[j, j]
    return C, jitter


def _forward(C: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve C z = b for lower-triangular C (n, n, rows) and b (n, ..., rows)."""
    z = np.empty_like(b)
    for i in range(C.shape[0]):
        acc = b[i]
        if i:
            acc = acc - (C[i, :i].reshape(i, *(1,) * (b.ndim - 2), -1) * z[:i]).sum(axis=0)
        z[i] = acc / C[i, i]
    return z


def _step(x, P, y, present, Q, tuning: SeverityTuning, base, delta, pump, predicted: bool = False,
          dt: np.ndarray | None = None):
    """One predict/update of every row; batch on the last axis (x (5, rows), P (5, 5, rows),
    Q (5, 5, rows or 1)). Returns the posterior, the log-likelihood of y (rows,) and the jitter.
    ``predicted``: x and P are already the prediction (another transition, e.g. the
    exponential model's); only the update runs. ``dt`` (rows,): each row's Δt in nominal
    steps (s ← s + Δt ṡ; Q already scaled to it), None = one step.

    The same filter as :func:`pumpdiag_cli.filters.ukf.ukf_step` after the linear prediction
    (a test holds them equal), written for the batch on the last axis so that each numpy
    call works on all rows at once with no per-row small-matrix LAPACK calls.
    """
    w = tuning.weights
    if not predicted and dt is None:   # predict: s ← s + ṡ, P ← F P Fᵀ + Q
        x = x.copy()
        x[S] = x[S] + x[RATE]
        P = P.copy()
        P[S] = P[S] + P[RATE]
        P[:, S] = P[:, S] + P[:, RATE]
        P = P + Q
    elif not predicted:                # the same over Δt: s ← s + Δt ṡ
        x = x.copy()
        x[S] = x[S] + dt * x[RATE]
        P = P.copy()
        P[S] = P[S] + dt * P[RATE]
        P[:, S] = P[:, S] + dt * P[:, RATE]
        P = P + Q
    # R from the predicted measurement: the data's noise is relative to what is measured
    y_pred = _h(x[None], base, delta, pump)[0]
    r_diag = (tuning.sigma[:, None] * y_pred) ** 2
    L, jitter = _cholesky(P)
    off = w.scale * np.moveaxis(L, 1, 0)                    # off[i] = column i of √(n+λ) L
    chi = np.concatenate([x[None], x[None] + off, x[None] - off])    # (2n+1, 5, rows)
    Y = _h(chi, base, delta, pump)
    y_hat = np.tensordot(w.wm, Y, axes=1)
    dY = np.ascontiguousarray(np.swapaxes(Y - y_hat[None], 0, 1))      # (5, 2n+1, rows)
    m = y.shape[0]
    Syy = np.empty((m, m, x.shape[1]))
    for a in range(m):
        for b in range(a + 1):
            Syy[a, b] = Syy[b, a] = w.wc @ (dY[a] * dY[b])
    # χᵢ − x̂ = ±off_i and the outer covariance weights are equal, so
    # P_xy = wc₁ Σᵢ off_i (ΔY_i − ΔY_{n+i})ᵀ
    D = dY[:, 1:N_AUG + 1] - dY[:, N_AUG + 1:]                           # (5 y, n, rows)
    Pxy = w.wc[1] * (off[:, :, None] * np.swapaxes(D, 0, 1)[:, None]).sum(axis=0)   # (5 x, 5 y, rows)
    idx = np.arange(m)
    Syy[idx, idx] += r_diag
    e = y - y_hat
    n_present = m
    if present is not None and not present.all():
        both = present[:, None] & present[None, :]
        Syy = np.where(both, Syy, 0.0)
        Syy[idx, idx] = np.where(present, Syy[idx, idx], 1.0)
        Pxy = np.where(present[None], Pxy, 0.0)
        e = np.where(present, e, 0.0)
        n_present = present.sum(axis=0)
    C, jit = _cholesky(Syy)
    U = _forward(C, np.swapaxes(Pxy, 0, 1))                 # C⁻¹ P_xyᵀ, (5 y, 5 x, rows)
    wv = _forward(C, e)
    x = x + (U * wv[:, None]).sum(axis=0)
    P = P - (U[:, :, None] * U[:, None, :]).sum(axis=0)
    P = 0.5 * (P + np.swapaxes(P, 0, 1))
    loglik = -0.5 * ((wv * wv).sum(axis=0) + 2.0 * np.log(C[idx, idx]).sum(axis=0) + n_present * LOG_2PI)
    return x, P, loglik, jitter + jit


def noise_scale(dt: np.ndarray) -> np.ndarray:
    """(5, 5, rows) factors that turn one step's Q into Δt's: the white-noise acceleration
    on (s, ṡ) integrates to (Δt³, Δt², Δt) × its (1/3, 1/2, 1) terms, a random walk (of
    (N, M, p_i), or of ṡ alone) to Δt."""
    dt = np.asarray(dt, dtype=float)
    out = np.zeros((N_AUG, N_AUG, len(dt)))
    out[:3, :3] = dt
    out[S, S] = dt ** 3
    out[S, RATE] = out[RATE, S] = dt ** 2
    out[RATE, RATE] = dt
    return out


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    top = np.max(a, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    return np.squeeze(top, axis=axis) + np.log(np.exp(a - top).sum(axis=axis))


def _mix(x, P, log_mu, log_switch):
    """IMM interaction: each model j starts the step from the mixture of every model i's
    posterior weighted by P(i before | j now) ∝ Π[i, j] μ_i (moment-matched).

    x (5, models, rows), P (5, 5, models, rows), log μ (models, rows). Returns the mixed
    x, P and log c_j = log Σ_i Π[i, j] μ_i, the predicted model probabilities."""
    joint = log_switch[:, :, None] + log_mu[:, None, :]                 # (i, j, rows)
    log_c = _logsumexp(joint, axis=0)                                   # (j, rows)
    w = np.exp(joint - log_c[None])                                     # μ_{i|j}, Σ_i = 1
    x0 = (w[None] * x[:, :, None]).sum(axis=1)                          # (5, j, rows)
    d = x[:, :, None] - x0[:, None]                                     # (5, i, j, rows)
    P0 = (w * (P[:, :, :, None] + d[:, None] * d[None])).sum(axis=2)   # (5, 5, j, rows)
    return x0, P0, log_c


def _moments(x, P, mu):
    """Mean and covariance of the mixture Σ_j μ_j N(x_j, P_j); x (n, models, rows),
    P (n, n, models, rows), μ (models, rows)."""
    mean = (mu[None] * x).sum(axis=1)
    d = x - mean[:, None]
    cov = (mu * (P + d[:, None] * d[None])).sum(axis=2)
    return mean, cov


def estimate_severity(config: Config, y: np.ndarray, base_theta: np.ndarray, delta_theta: np.ndarray,
                      start: np.ndarray | None = None, reference: bool = False,
                      compiled: bool | None = None, tuning: SeverityTuning | None = None,
                      dt: np.ndarray | None = None, initial: tuple | None = None) -> SeverityRun:
    """Filter s and ṡ of fault change ``delta_theta`` (rows, 4) on top of ``base_theta``
    (rows, 4) from measurements ``y`` (rows, steps, 5); NaN channels are missing.

    Row r's filter starts from the prior at step ``start[r]`` (default 0) and outputs NaN
    before it. All rows and models run as one batch; the loop is over steps only.
    ``reference`` runs the same filter through :func:`pumpdiag_cli.filters.ukf.ukf_step` with the
    IMM's interaction written per model (slower; for tests). ``compiled`` (default: when
    numba is there, :func:`pumpdiag_cli.compiled.enabled`) runs the same filter as one
    compiled loop over rows and steps instead of the numpy batch (equal to rounding).
    ``tuning`` replaces :func:`severity_tuning` (another Q: the random-walk model's); the
    numpy batch also gives each step's log-likelihood of y (``SeverityRun.loglik``).

    ``dt`` (rows, steps): each step's Δt in nominal steps (a recording's Δt over its median;
    the first step's is ignored). The transition then spans Δt: s ← s + Δt ṡ, and the
    process noise is the same continuous-time noise over Δt (:func:`noise_scale`), so the
    rate stays per nominal step and a RUL in nominal steps × the median Δt is in the file's
    time unit. None (or every Δt = 1) is the step filter, as without a time column.

    ``initial``: each row's IMM state to start from, (x (rows, models, 5), P (rows, models,
    5, 5), log μ (rows, models)) as a run's ``final`` holds it (default: the prior,
    :func:`severity_kernel.prior_state`); not with ``reference``. A stream's batches so
    continue one filter: the batches' outputs equal one run over all the samples.
    """
    y = np.asarray(y, dtype=float)
    rows, steps, _ = y.shape
    tuning = severity_tuning(config) if tuning is None else tuning
    n_models = len(tuning.Q)
    start = np.zeros(rows, dtype=int) if start is None else np.asarray(start, dtype=int)
    pump = config.pump
    present_all = ~np.isnan(y)
    y_obs = np.where(present_all, y, 0.0)
    out_s = np.full((rows, steps), np.nan)
    out_rate = np.full((rows, steps), np.nan)
    out_cov = np.full((rows, steps, 2, 2), np.nan)
    out_modes = np.full((rows, steps, n_models), np.nan)
    if reference:
        from pumpdiag_cli.prognosis.severity_reference import estimate_reference

        return estimate_reference(config, tuning, y_obs, present_all, base_theta, delta_theta, start,
                                   out_s, out_rate, out_cov, out_modes)
    if dt is not None and not irregular_rows(dt).any():
        dt = None          # regular sampling: the step filter, unchanged
    if compiled is None:
        from pumpdiag_cli import compiled

        compiled = compiled.enabled() and dt is None
    if compiled:
        from pumpdiag_cli.prognosis.severity_kernel import estimate_compiled

        return estimate_compiled(config, tuning, y_obs, present_all, base_theta, delta_theta, start,
                                 out_s, out_rate, out_cov, out_modes, initial)
    batch = n_models * rows                 # model-major: column j·rows + r is model j of row r
    base = np.tile(np.asarray(base_theta, dtype=float).T, (1, n_models))      # (4, batch)
    delta = np.tile(np.asarray(delta_theta, dtype=float).T, (1, n_models))
    Q = np.ascontiguousarray(np.repeat(np.moveaxis(tuning.Q, 0, -1), rows, axis=-1))  # (5, 5, batch)
    if initial is None:
        x = np.repeat(tuning.x0[:, None], batch, axis=1)
        P = np.repeat(tuning.P0[..., None], batch, axis=2)
        log_mu = np.full((n_models, rows), -np.log(n_models))
    else:   # (rows, models, …) → model-major columns
        x = np.ascontiguousarray(np.swapaxes(initial[0], 0, 1).reshape(batch, N_AUG).T)
        P = np.ascontiguousarray(np.moveaxis(np.swapaxes(initial[1], 0, 1).reshape(batch, N_AUG, N_AUG), 0, -1))
        log_mu = np.ascontiguousarray(np.asarray(initial[2], dtype=float).T)
    obs = np.ascontiguousarray(np.moveaxis(y_obs, 0, -1))                    # (steps, 5, rows)
    present = np.moveaxis(present_all, 0, -1)
    jitter = 0
    out_loglik = np.full((rows, steps), np.nan)
    for k in range(max(int(start.min()) if rows else steps, 0), steps):
        active = start <= k
        if n_models > 1:
            x_mix, P_mix, log_c = _mix(x.reshape(N_AUG, n_models, rows), P.reshape(N_AUG, N_AUG, n_models, rows),
                                       log_mu, tuning.log_switch)
            x_mix, P_mix = x_mix.reshape(N_AUG, batch), P_mix.reshape(N_AUG, N_AUG, batch)
            y_k, pres_k = np.tile(obs[k], (1, n_models)), np.tile(present[k], (1, n_models))
        else:
            x_mix, P_mix, log_c, y_k, pres_k = x, P, log_mu, obs[k], present[k]
        if dt is None:
            x_new, P_new, loglik, jit = _step(x_mix, P_mix, y_k, pres_k, Q, tuning, base, delta, pump)
        else:
            d_k = np.tile(np.asarray(dt, dtype=float)[:, k] if k else np.ones(rows), n_models)
            Q_k = Q * noise_scale(d_k)
            Q_k[S, S] += tuning.diffusion * (d_k - d_k ** 3)
            x_new, P_new, loglik, jit = _step(x_mix, P_mix, y_k, pres_k, Q_k, tuning, base, delta, pump, dt=d_k)
        jitter += jit
        post = log_c + loglik.reshape(n_models, rows)
        total = _logsumexp(post, axis=0)
        log_mu_new = post - total[None]
        out_loglik[:, k] = np.where(active, total, np.nan)
        if active.all():
            x, P, log_mu = x_new, P_new, log_mu_new
        else:
            act = np.tile(active, n_models)
            x = np.where(act, x_new, x)
            P = np.where(act, P_new, P)
            log_mu = np.where(active, log_mu_new, log_mu)
        mu = np.exp(log_mu)
        if n_models > 1:
            mean, cov = _moments(x[S:].reshape(2, n_models, rows), P[S:, S:].reshape(2, 2, n_models, rows), mu)
        else:
            mean, cov = x[S:], P[S:, S:]
        out_s[:, k] = np.where(active, mean[0], np.nan)
        out_rate[:, k] = np.where(active, mean[1], np.nan)
        out_cov[:, k] = np.where(active[:, None, None], np.moveaxis(cov, -1, 0), np.nan)
        out_modes[:, k] = np.where(active[:, None], mu.T, np.nan)
    last, _ = _moments(x.reshape(N_AUG, n_models, rows), P.reshape(N_AUG, N_AUG, n_models, rows), np.exp(log_mu))
    final = (x.reshape(N_AUG, n_models, rows).T.copy(),
             np.moveaxis(P.reshape(N_AUG, N_AUG, n_models, rows), (0, 1, 2, 3), (2, 3, 1, 0)).copy(),
             log_mu.T.copy())
    return SeverityRun(out_s, out_rate, out_cov, out_modes, last.T.copy(), jitter, out_loglik, final=final)


def z_of(probability: float) -> float:
    """The standard-normal quantile Φ⁻¹(p)."""
    from scipy.special import ndtri

    return float(ndtri(probability))


def severity_interval(run: SeverityRun, level: float) -> dict[str, np.ndarray]:
    """ŝ and ṡ with their central ``level`` intervals (Gaussian posterior), (rows, steps) each."""
    z = z_of(0.5 + level / 2.0)
    sd_s = np.sqrt(np.maximum(run.cov[..., 0, 0], 0.0))
    sd_r = np.sqrt(np.maximum(run.cov[..., 1, 1], 0.0))
    return {"s": run.s, "s_lo": run.s - z * sd_s, "s_hi": run.s + z * sd_s,
            "rate": run.rate, "rate_lo": run.rate - z * sd_r, "rate_hi": run.rate + z * sd_r}


def rows_for_faults(config: Config, y: np.ndarray, faults: tuple[str, ...],
                    base: tuple[str, ...] = ()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Repeat ``y`` (seeds, steps, 5) once per fault: y (seeds·faults, steps, 5), θ_base, Δθ."""
    from pumpdiag_cli.pump.faults import combined_theta

    n = len(y)
    base_theta = np.tile(combined_theta(config, base), (n * len(faults), 1))
    delta = np.stack([combined_theta(config, (f,)) for f in faults])
    return np.repeat(y, len(faults), axis=0), base_theta, np.tile(delta, (n, 1))


def single_fault_rows(config: Config, y: np.ndarray, faults: tuple[str, ...],
                      needed: np.ndarray, estimator=None, dt: np.ndarray | None = None
                      ) -> tuple[SeverityRun, np.ndarray]:
    """:func:`single_fault_severity` of the ``needed`` rows only: (their filters, and each
    seed·fault row's index among them, −1 for a row not filtered). ``estimator`` replaces
    :func:`estimate_severity` (same arguments); ``dt`` (seeds, steps) is its Δt."""
    yy, base, delta = rows_for_faults(config, y, faults)
    keep = np.asarray(needed, dtype=bool).reshape(-1).copy()
    keep[0] |= not keep.any()          # an empty batch has no shapes to give
    index = np.where(keep, np.cumsum(keep) - 1, -1)
    extra = {} if dt is None else {"dt": np.repeat(np.asarray(dt, dtype=float), len(faults), axis=0)[keep]}
    return (estimator or estimate_severity)(config, yy[keep], base[keep], delta[keep], **extra), index


def single_fault_severity(config: Config, y: np.ndarray, faults: tuple[str, ...]) -> SeverityRun:
    """One severity filter per catalogued fault and seed, from step 0: rows seed-major,
    (seeds·faults, …). Which one a method reports is decided by its isolation
    (:func:`single_fault_rows` filters only the rows some method reports)."""
    return estimate_severity(config, *rows_for_faults(config, y, faults))


class Reported(NamedTuple):
    """What each method reports: the severity of the fault it currently holds (NaN when it
    holds none). Arrays (seeds, methods, steps); ``fault`` indexes the stage's faults."""

    fault: np.ndarray      # (seeds, methods, steps) int, −1 = nothing reported
    est: dict              # s, s_lo, s_hi, rate, rate_lo, rate_hi
    cov: np.ndarray        # (seeds, methods, steps, 2, 2)
    limit: np.ndarray      # (seeds, methods, steps) the severity limit of the reported fault


def reported(run: SeverityRun, shape: tuple[int, int, int], current: np.ndarray, limits: np.ndarray,
             level: float, rows: np.ndarray | None = None, per_row: dict[str, np.ndarray] | None = None) -> Reported:
    """Pick, per seed × method × step, the filter of the fault the method reports.

    ``run`` rows are (seeds, methods_or_1, faults) in C order (``shape``); ``current``
    (seeds, methods, steps) is the reported fault's index (−1: none); ``limits`` (faults,).
    ``rows`` maps each of those rows to its row in ``run`` (−1: not filtered, never
    reported) when ``run`` holds only some. ``per_row``: more (rows, steps) arrays of
    ``run``'s rows to pick the same way; they come back in the result's ``est``.
    """
    seeds, groups, n_faults = shape
    steps = run.s.shape[1]
    methods = current.shape[1]
    none = current < 0
    group = np.arange(methods) if groups > 1 else np.zeros(methods, dtype=int)
    flat = (np.arange(seeds)[:, None, None] * groups + group[None, :, None]) * n_faults + np.maximum(current, 0)
    if rows is not None:
        flat = np.maximum(rows[flat], 0)     # −1 only where nothing is reported (masked below)
    k = np.arange(steps)

    def pick(a: np.ndarray) -> np.ndarray:
        out = a[flat, k]
        return np.where(none.reshape(*none.shape, *(1,) * (out.ndim - 3)), np.nan, out)

    est = {key: pick(value) for key, value in {**severity_interval(run, level), **(per_row or {})}.items()}
    cov = pick(run.cov)
    limit = np.where(none, np.nan, np.asarray(limits, dtype=float)[np.maximum(current, 0)])
    return Reported(current, est, cov, limit)
