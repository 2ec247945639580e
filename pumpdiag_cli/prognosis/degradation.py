"""Degradation models beyond the straight line, weighed online (issue 25, item 1; opt-in with
``prognosis.models``).

Each model is a severity filter on the same measurements (the augmented UKF of
:mod:`pumpdiag_cli.prognosis.severity`, same R, same Q on (N, M, p_i)); they differ in how s moves:

* ``linear``: s ← s + ṡ, the constant-velocity IMM of :func:`estimate_severity` (today's);
* ``exponential``: s + c₀ ← (s + c₀) e^λ with a slowly wandering growth rate λ
  (ṡ = λ (s + c₀)), state (N, M, p_i, s, λ); its prediction is linearised (the Jacobian,
  first order), the update is the same unscented one, and λ is held ≥ 0 (wear does not heal:
  the posterior mean is projected onto the constraint). ṡ ∝ s itself cannot leave s = 0:
  the small offset c₀ (``prognosis.growth_offset``, the seed of the growth) lets a fault
  start from nothing, and s diffuses a little (:data:`EXP_SEVERITY_NOISE`);
* ``random_walk``: the linear IMM with a diffusion of s added, (cv/T)² per step
  (``prognosis.walk_cv``: a gamma process of shape a has cv = 1/√a): the path the
  simulator's ``random_walk`` profile makes.

The weights are Bayesian model averaging with Markov switching (as an IMM's model
probabilities, without the mixing: each filter keeps its own posterior): log w_k,j =
log Σ_i w_{k−1,i} Π_ij + log p_j(y_k | y_<k) − norm, Π_ii = 1 − ``model_switch``; the
one-step predictive likelihoods are the filters' own, on the same innovations.

RUL: each model's F_j(t) = P(limit reached within t) in closed form —

* linear: Φ((m_s + m_ṡ t − L)/√(P_ss + 2t P_sṡ + t² P_ṡṡ)) (:func:`~.rul.rul_cdf`);
* exponential: the same in (ln(s + c₀), λ): (s + c₀) e^{λt} ≥ L + c₀ ⇔ ln(s + c₀) + λ t ≥
  ln(L + c₀), with the log's moments to first order (its median ln((L + c₀)/(s + c₀))/λ
  is the closed form, ln(L/s)/λ for c₀ = 0);
* random walk: the first passage of the gamma process the simulator's ``random_walk``
  makes (increments of mean ṡ and cv ``walk_cv``): monotone, so P(T ≤ t) = P(S(t) ≥ L) =
  Q(t/cv², (L − s)/(ṡ cv²)), with the state's uncertainty in (s, ṡ) folded in by
  Gauss–Hermite quadrature (:func:`walk_first_passage`; a test holds it to a Monte Carlo of
  the process) —

and the mixture's quantiles F(t) = Σ_j w_j F_j(t) = p by bisection, for every row and
step at once (no per-sample loop, no sampling).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.special import ndtr

from pumpdiag_cli.config import Config
from pumpdiag_cli.prognosis.rul import Forecast, cdf_quantiles, forecast
from pumpdiag_cli.prognosis.severity import (
    RATE,
    S,
    SeverityTuning,
    _moments,
    _step,
    estimate_severity,
    severity_tuning,
)
from pumpdiag_cli.prognosis.severity_state import N_AUG, SeverityRun

#: Prior standard deviation of the exponential model's growth rate λ, in units of 1/T.
PRIOR_GROWTH_SD = 5.0
#: How far λ wanders over one ramp (standard deviation, in units of 1/T). 2 rather than 3:
#: on the exponential ramp (rate 3, 100 seeds) the weighted models' RUL error at half the
#: ramp on S3/S4 is 0.137/0.295 with 2 against 0.177/0.339 with 3 (λ̂'s IQR narrower, no lag).
GROWTH_CHANGE = 2.0
#: Diffusion of s in the exponential model: its sd per step, in units of 1/T.
EXP_SEVERITY_NOISE = 0.3
#: Below this ŝ the exponential model gives no forecast (ln s is not Gaussian there).
MIN_EXP_SEVERITY = 1e-3
#: Forecasts beyond this many ramp lengths are "never" (∞).
HORIZON_RAMPS = 100.0
#: Gauss–Hermite nodes per dimension over the (s, ṡ) posterior in the random walk's first passage.
WALK_NODES = 3


def gamma_sf(shape: np.ndarray, x: np.ndarray) -> np.ndarray:
    """P(G ≥ x) for G ~ Gamma(shape, 1), by Wilson and Hilferty's cube-root normal
    approximation ((G/shape)^⅓ ≈ N(1 − 1/(9 shape), 1/(9 shape))): within 0.013 of the
    exact :func:`scipy.special.gammaincc` for shape ≥ 1 and 0.003 for shape ≥ 3 (a test
    holds it), and far cheaper, which the forecast's bisection needs. 1 where x ≤ 0."""
    return _wh_sf(shape, np.cbrt(np.maximum(x, 0.0)), np.asarray(x) <= 0)


def _wh_sf(shape, cbrt_x, reached):
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.maximum(shape, 1e-12)
        v = 1.0 / (9.0 * k)
        z = (1.0 - v - cbrt_x / np.cbrt(k)) / np.sqrt(v)
    return np.where(reached, 1.0, ndtr(z))


def walk_first_passage(mean_s: np.ndarray, rate: np.ndarray, cov: np.ndarray, limit: np.ndarray, cv: float):
    """The CDF t ↦ P(the limit is reached within t) of a gamma process — the simulator's
    random walk: increments of mean ṡ per step and coefficient of variation ``cv`` (gamma
    shape 1/cv², scale ṡ cv²) — from s, with (s, ṡ) the filter's Gaussian posterior
    (every row and step at once; the function's t broadcasts against them).

    The process is monotone, so its first passage is T ≤ t ⇔ S(t) ≥ L: given (s, ṡ),
    P(T ≤ t) = P(Gamma(t/cv², ṡ cv²) ≥ L − s) = Q(t/cv², (L − s)/(ṡ cv²)) (0 for ṡ ≤ 0,
    1 for s ≥ L; Q by :func:`gamma_sf`); the state's uncertainty is folded in by
    Gauss–Hermite quadrature over (s, ṡ) (:data:`WALK_NODES`² nodes on the posterior's
    Cholesky factor). What does not depend on t is computed once, here."""
    nodes, weights = np.polynomial.hermite_e.hermegauss(WALK_NODES)
    weights = weights / weights.sum()
    c00, c01, c11 = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    q = cv * cv
    parts = []
    with np.errstate(divide="ignore", invalid="ignore"):
        l00 = np.sqrt(np.maximum(c00, 0.0))
        l10 = np.where(l00 > 0, c01 / l00, 0.0)
        l11 = np.sqrt(np.maximum(c11 - l10 * l10, 0.0))
        for a, wa in zip(nodes, weights):
            gap = limit - (mean_s + l00 * a)
            for b, wb in zip(nodes, weights):
                mu = rate + l10 * a + l11 * b
                alive = (gap <= 0) | (mu > 0)      # ṡ ≤ 0 short of the limit: never
                cbrt_x = np.cbrt(np.maximum(gap, 0.0) / (np.maximum(mu, 1e-300) * q))
                parts.append((wa * wb * alive, np.where(gap <= 0, -np.inf, cbrt_x)))   # reached: z = +∞

    def cdf(t: np.ndarray) -> np.ndarray:   # _wh_sf with what depends on t alone taken out of the nodes
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.maximum(np.asarray(t, dtype=float) / q, 1e-12)
            v = 1.0 / (9.0 * k)
            a, b, c = 1.0 - v, 1.0 / np.cbrt(k), 1.0 / np.sqrt(v)
            return sum(w * ndtr((a - cx * b) * c) for w, cx in parts)

    return cdf


class DegradationRuns(NamedTuple):
    """Each degradation model's estimates and the weights; rows as the filters' inputs."""

    names: tuple[str, ...]
    s: np.ndarray          # (models, rows, steps)
    rate: np.ndarray       # (models, rows, steps) ṡ (the exponential model's λ ŝ)
    cov: np.ndarray        # (models, rows, steps, 2, 2) of (s, ṡ)
    growth: np.ndarray     # (rows, steps, 2) the exponential model's (ŝ, λ̂), NaN without it
    growth_cov: np.ndarray  # (rows, steps, 2, 2) their covariance
    offset: float          # the exponential model's c₀ (s + c₀ grows as e^{λt})
    weights: np.ndarray    # (rows, steps, models)
    walk_q: float          # the random walk's diffusion per step
    walk_cv: float = 1.0   # the random walk's cv of a step's increment (its first passage)


def uses_models(config: Config) -> bool:
    """Whether ``prognosis.models`` asks for more than today's linear estimator."""
    return tuple(config.prognosis.models) != ("linear",)


def estimator(config: Config):
    """The severity estimator of the config's single-fault rows: today's linear IMM, or
    :func:`estimate_models` when ``prognosis.models`` names others."""
    return estimate_models if uses_models(config) else estimate_severity


def walk_tuning(config: Config) -> tuple[SeverityTuning, float]:
    """The random-walk model's tuning: the linear IMM's with (cv/T)² added to Q_ss."""
    tuning = severity_tuning(config)
    q = (config.prognosis.walk_cv / config.schedule.ramp_steps) ** 2
    Q = tuning.Q.copy()
    Q[:, S, S] += q
    return tuning._replace(Q=Q, diffusion=q), q


def estimate_exponential(config: Config, y: np.ndarray, base_theta: np.ndarray, delta_theta: np.ndarray,
                         start: np.ndarray | None = None, dt: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The exponential model's filter on rows of ``y`` (rows, steps, 5): (ŝ, λ̂) (rows, steps, 2),
    their covariance (rows, steps, 2, 2), the log-likelihood of each step (rows, steps) and
    the jitter. Batch on the last axis, the loop over steps only. ``dt`` as for
    :func:`estimate_severity`: s + c₀ ← (s + c₀) e^{λ Δt}, each noise a random walk over Δt."""
    return exponential_run(config, y, base_theta, delta_theta, start, dt)[:4]


def exponential_prior(config: Config, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The exponential model's filter at its start, (x (rows, 5), P (rows, 5, 5))."""
    base_tuning = severity_tuning(config)
    P0 = base_tuning.P0.copy()
    P0[RATE, RATE] = (PRIOR_GROWTH_SD / config.schedule.ramp_steps) ** 2
    return np.broadcast_to(base_tuning.x0, (rows, N_AUG)), np.broadcast_to(P0, (rows, N_AUG, N_AUG))


def exponential_run(config: Config, y: np.ndarray, base_theta: np.ndarray, delta_theta: np.ndarray,
                    start: np.ndarray | None = None, dt: np.ndarray | None = None, initial: tuple | None = None):
    """:func:`estimate_exponential`, and the filters' last state (x (rows, 5), P (rows, 5, 5));
    ``initial`` is each row's state to start from (default :func:`exponential_prior`): a
    stream's batches so continue one filter."""
    y = np.asarray(y, dtype=float)
    rows, steps, _ = y.shape
    base_tuning = severity_tuning(config)
    t = config.schedule.ramp_steps
    c0 = config.prognosis.growth_offset
    tuning = base_tuning._replace(Q=base_tuning.Q[:1])
    Q = np.zeros((N_AUG, N_AUG, 1))
    Q[:3, :3, 0] = base_tuning.Q[0, :3, :3]
    Q[S, S, 0] = (EXP_SEVERITY_NOISE / t) ** 2
    Q[RATE, RATE, 0] = (GROWTH_CHANGE / t) ** 2 / t
    start = np.zeros(rows, dtype=int) if start is None else np.asarray(start, dtype=int)
    present_all = ~np.isnan(y)
    obs = np.ascontiguousarray(np.moveaxis(np.where(present_all, y, 0.0), 0, -1))   # (steps, 5, rows)
    present = np.moveaxis(present_all, 0, -1)
    base = np.asarray(base_theta, dtype=float).T
    delta = np.asarray(delta_theta, dtype=float).T
    x_init, P_init = exponential_prior(config, rows) if initial is None else initial
    x = np.ascontiguousarray(np.asarray(x_init, dtype=float).T)                      # (5, rows)
    P = np.ascontiguousarray(np.moveaxis(np.asarray(P_init, dtype=float), 0, -1))    # (5, 5, rows)
    est = np.full((rows, steps, 2), np.nan)
    cov = np.full((rows, steps, 2, 2), np.nan)
    loglik = np.full((rows, steps), np.nan)
    jitter = 0
    for k in range(max(int(start.min()) if rows else steps, 0), steps):
        active = start <= k
        d_k = 1.0 if dt is None or not k else np.asarray(dt, dtype=float)[:, k]
        growth = np.exp(x[RATE] * d_k)
        xp = x.copy()
        xp[S] = (x[S] + c0) * growth - c0
        Pp = P.copy()     # J P Jᵀ + Q, J = I but row s: (e^{λΔt}, (s + c₀) Δt e^{λΔt}) on (s, λ)
        Pp[S] = growth * P[S] + (x[S] + c0) * d_k * growth * P[RATE]
        Pp2 = Pp.copy()
        Pp2[:, S] = growth * Pp[:, S] + (x[S] + c0) * d_k * growth * Pp[:, RATE]
        Pp2 = Pp2 + Q * d_k
        x_new, P_new, ll, jit = _step(xp, Pp2, obs[k], present[k], Q, tuning, base, delta, config.pump,
                                      predicted=True)
        jitter += jit
        # wear does not heal: λ ≥ 0, the posterior mean projected onto the constraint (the
        # covariance kept). Unconstrained, noise in the healthy steps drives λ < 0, s + c₀
        # decays to ~0 and ṡ = λ(s + c₀) can then no longer follow a fault that starts.
        x_new[RATE] = np.maximum(x_new[RATE], 0.0)
        x = np.where(active, x_new, x)
        P = np.where(active, P_new, P)
        est[:, k] = np.where(active[:, None], x[S:].T, np.nan)
        cov[:, k] = np.where(active[:, None, None], np.moveaxis(P[S:, S:], -1, 0), np.nan)
        loglik[:, k] = np.where(active, ll, np.nan)
    return est, cov, loglik, jitter, (x.T.copy(), np.moveaxis(P, -1, 0).copy())


def model_weights(loglik: np.ndarray, switch: float) -> np.ndarray:
    """Markov-switching model weights (rows, steps, models) from each model's one-step
    log-likelihoods ``loglik`` (models, rows, steps); NaN where a row has not started."""
    return weights_from(loglik, switch)[0]


def weights_from(loglik: np.ndarray, switch: float, log_w: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`model_weights` continued from each row's log weights ``log_w`` (rows, models)
    (default uniform), and the log weights after the last step (a stream's next batch
    starts from them)."""
    from scipy.special import logsumexp

    n, rows, steps = loglik.shape
    pi = np.full((n, n), switch / max(n - 1, 1))
    np.fill_diagonal(pi, 1.0 - switch if n > 1 else 1.0)
    log_pi = np.log(pi)
    log_w = np.full((rows, n), -np.log(n)) if log_w is None else np.asarray(log_w, dtype=float)
    out = np.full((rows, steps, n), np.nan)
    for k in range(steps):
        ll = loglik[:, :, k].T                                     # (rows, models)
        active = np.isfinite(ll).all(axis=1)
        pred = logsumexp(log_w[:, :, None] + log_pi[None], axis=1)
        post = pred + np.where(active[:, None], ll, 0.0)
        post -= logsumexp(post, axis=1, keepdims=True)
        log_w = np.where(active[:, None], post, log_w)
        out[:, k] = np.where(active[:, None], np.exp(log_w), np.nan)
    return out, log_w


def estimate_models(config: Config, y: np.ndarray, base_theta: np.ndarray, delta_theta: np.ndarray,
                    start: np.ndarray | None = None, dt: np.ndarray | None = None,
                    initial: tuple | None = None) -> SeverityRun:
    """Every model of ``prognosis.models`` on the same rows, and their weights: a
    :class:`SeverityRun` whose (s, ṡ) are the weighted mixture's moments and whose
    ``models`` holds each model's (:class:`DegradationRuns`). numpy only (the linear
    filters' per-step likelihoods come from the numpy batch).

    ``initial`` = (each model's filter state, the log weights (rows, models)), as the run's
    ``final`` holds them (a linear or random-walk model's IMM state (x, P, log μ) of
    :func:`estimate_severity`, the exponential's (x, P) of :func:`exponential_run`); default
    the priors and uniform weights. A stream's batches so continue the models and weights."""
    names = tuple(config.prognosis.models)
    rows, steps = np.shape(y)[:2]
    s, rate, cov, ll, finals = [], [], [], [], []
    growth = np.full((rows, steps, 2), np.nan)
    growth_cov = np.full((rows, steps, 2, 2), np.nan)
    walk_q, jitter, modes = 0.0, 0, None
    c0 = config.prognosis.growth_offset
    states, log_w = (None, None) if initial is None else initial
    for j, name in enumerate(names):
        state = None if states is None else states[j]
        if name == "exponential":
            growth, growth_cov, loglik, jit, last = exponential_run(config, y, base_theta, delta_theta, start, dt,
                                                                    state)
            m_s, lam = growth[..., 0], growth[..., 1]
            J = np.zeros((rows, steps, 2, 2))     # (s, ṡ = λ s) from (s, λ)
            J[..., 0, 0] = 1.0
            J[..., 1, 0], J[..., 1, 1] = lam, m_s + c0
            s.append(m_s), rate.append(lam * (m_s + c0)), cov.append(J @ growth_cov @ np.swapaxes(J, -1, -2))
            ll.append(loglik), finals.append(last)
            jitter += jit
            continue
        tuning = None
        if name == "random_walk":
            tuning, walk_q = walk_tuning(config)
        run = estimate_severity(config, y, base_theta, delta_theta, start, compiled=False, tuning=tuning, dt=dt,
                                initial=state)
        s.append(run.s), rate.append(run.rate), cov.append(run.cov), ll.append(run.loglik), finals.append(run.final)
        jitter += run.jitter
        modes = run.modes if modes is None else modes
    weights, log_w = weights_from(np.stack(ll), config.prognosis.model_switch, log_w)
    S_, R_, C_ = np.stack(s), np.stack(rate), np.stack(cov)
    w = np.nan_to_num(np.moveaxis(weights, -1, 0))                      # (models, rows, steps)
    x = np.stack([S_, R_])                                               # (2, models, rows, steps)
    Pm = np.moveaxis(C_, (-2, -1), (0, 1))                               # (2, 2, models, rows, steps)
    mean, mix_cov = _moments(x, Pm, w)
    runs = DegradationRuns(names, S_, R_, C_, growth, growth_cov, c0, weights, walk_q, config.prognosis.walk_cv)
    mix = SeverityRun(mean[0], mean[1], np.moveaxis(mix_cov, (0, 1), (-2, -1)),
                      modes if modes is not None else weights, np.full((rows, N_AUG), np.nan), jitter, None, runs,
                      final=(tuple(finals), log_w))
    return mix


def model_priors(config: Config, rows: int) -> tuple:
    """:func:`estimate_models`' ``initial`` at the start: every model's prior, uniform weights."""
    from pumpdiag_cli.prognosis.severity_kernel import prior_state

    states = tuple(exponential_prior(config, rows) if name == "exponential"
                   else prior_state(walk_tuning(config)[0] if name == "random_walk" else severity_tuning(config), rows)
                   for name in config.prognosis.models)
    n = len(config.prognosis.models)
    return states, np.full((rows, n), -np.log(n))


def model_cdfs(runs: DegradationRuns, limit: np.ndarray):
    """t ↦ each model's P(limit reached within t) (models, rows, steps) (module docstring)."""
    walks = {j: walk_first_passage(runs.s[j], runs.rate[j], runs.cov[j], limit, runs.walk_cv)
             for j, name in enumerate(runs.names) if name == "random_walk"}

    def cdf(t: np.ndarray) -> np.ndarray:
        out = []
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for j, name in enumerate(runs.names):
                if name == "exponential":
                    m_s, lam = runs.growth[..., 0] + runs.offset, runs.growth[..., 1]
                    c = runs.growth_cov
                    pos = m_s > MIN_EXP_SEVERITY
                    ms = np.where(pos, m_s, 1.0)
                    u = np.log(ms) + lam * t - np.log(limit + runs.offset)
                    var = c[..., 0, 0] / ms ** 2 + 2 * t * c[..., 0, 1] / ms + t * t * c[..., 1, 1]
                    f = ndtr(u / np.sqrt(np.maximum(var, 1e-300)))
                    out.append(np.where(pos, f, np.where(m_s >= limit + runs.offset, 1.0, 0.0)))
                elif name == "random_walk":
                    out.append(walks[j](t))
                else:
                    c = runs.cov[j]
                    var = c[..., 0, 0] + 2 * t * c[..., 0, 1] + t * t * c[..., 1, 1]
                    out.append(ndtr((runs.s[j] + runs.rate[j] * t - limit) / np.sqrt(np.maximum(var, 1e-300))))
        return np.stack(out)

    return cdf


def model_cdf(runs: DegradationRuns, t: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Each model's P(limit reached within t) (models, rows, steps) (module docstring)."""
    return model_cdfs(runs, limit)(t)


def mixture_cdf(runs: DegradationRuns, t: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """F(t) = Σ_j w_j F_j(t) (rows, steps)."""
    w = np.nan_to_num(np.moveaxis(runs.weights, -1, 0))
    return (w * model_cdf(runs, t, limit)).sum(axis=0)


def mixture_forecast(runs: DegradationRuns, limit: float | np.ndarray, level: float, ramp_steps: int,
                     iterations: int = 60) -> Forecast:
    """The RUL median and central ``level`` interval of the weighted models for every row
    and step: the t with F(t) = p (:func:`~.rul.cdf_quantiles` on [0, :data:`HORIZON_RAMPS`·T]:
    0 if already reached, ∞ if not within it); NaN where there is no estimate."""
    shape = runs.s.shape[1:]
    limit = np.broadcast_to(np.asarray(limit, dtype=float), shape)
    never = ~np.isfinite(limit)
    lim = np.where(never, 1.0, limit)
    w = np.nan_to_num(np.moveaxis(runs.weights, -1, 0))
    cdfs = model_cdfs(runs, lim)
    fc = cdf_quantiles(lambda t: (w * cdfs(t)).sum(axis=0), shape, level, HORIZON_RAMPS * ramp_steps, iterations)
    return Forecast(*(np.where(np.isnan(runs.s[0]), np.nan, np.where(never, np.inf, q)) for q in fc))


def single_model_forecast(runs: DegradationRuns, j: int, limit, level: float) -> Forecast:
    """Model ``j``'s own RUL in closed form (linear: the quadratic of :func:`~.rul.forecast`;
    exponential: the same in (ln s, λ), median ln(L/s)/λ); the random walk has none
    (its future diffusion): :func:`mixture_forecast` with its weight 1 instead."""
    name = runs.names[j]
    if name == "linear":
        return forecast(runs.s[j], runs.rate[j], runs.cov[j], limit, level)
    if name == "exponential":
        m_s, lam, c = runs.growth[..., 0] + runs.offset, runs.growth[..., 1], runs.growth_cov
        ms = np.where(m_s > MIN_EXP_SEVERITY, m_s, np.nan)
        cov = np.stack([np.stack([c[..., 0, 0] / ms ** 2, c[..., 0, 1] / ms], -1),
                        np.stack([c[..., 1, 0] / ms, c[..., 1, 1]], -1)], -2)
        return forecast(np.log(ms), lam, cov, np.log(np.asarray(limit, dtype=float) + runs.offset), level)
    raise ValueError(f"{name}: no closed form (use mixture_forecast)")
