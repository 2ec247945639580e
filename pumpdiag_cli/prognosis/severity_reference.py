"""The severity IMM of :func:`pumpdiag_cli.prognosis.severity.estimate_severity` the textbook
way, one :func:`ukf_step` per model: the reference its numpy batch and compiled loop are
held equal to (``tests/test_severity.py``)."""

from __future__ import annotations

import numpy as np

from pumpdiag_cli.filters.ukf import ukf_step
from pumpdiag_cli.prognosis.severity_state import N_AUG, SeverityRun
from pumpdiag_cli.pump.model import measure

S, RATE = 3, 4


def estimate_reference(config, tuning, y_obs, present_all, base_theta, delta_theta, start, out_s, out_rate,
                        out_cov, out_modes):
    """The IMM of :func:`estimate_severity` the textbook way (Bar-Shalom, Li & Kirubarajan,
    2001, §11.6.6), rows on the leading axis, one :func:`ukf_step` per model."""
    from scipy.special import logsumexp

    rows, steps, m = y_obs.shape
    base = np.asarray(base_theta, dtype=float)[:, None, :]     # against (rows, 2n+1, 4)
    delta = np.asarray(delta_theta, dtype=float)[:, None, :]
    pump = config.pump
    n_models = len(tuning.Q)
    pi = np.exp(tuning.log_switch)

    def h(chi: np.ndarray) -> np.ndarray:
        return measure(chi[..., :3], base + chi[..., S:S + 1] * delta, pump)

    x = np.broadcast_to(tuning.x0, (n_models, rows, N_AUG)).copy()
    P = np.broadcast_to(tuning.P0, (n_models, rows, N_AUG, N_AUG)).copy()
    mu = np.full((rows, n_models), 1.0 / n_models)
    F, Ft = tuning.F, tuning.F.T
    jitter = 0
    for k in range(max(int(start.min()) if rows else steps, 0), steps):
        active = start <= k
        c = mu @ pi                                                  # (rows, j)
        x_new, P_new, loglik = np.empty_like(x), np.empty_like(P), np.empty((rows, n_models))
        for j in range(n_models):
            w = mu * pi[:, j] / c[:, j:j + 1]                         # (rows, i)
            x0 = np.einsum("ri,ira->ra", w, x)
            d = x - x0[None]
            P0 = np.einsum("ri,irab->rab", w, P + d[..., :, None] * d[..., None, :])
            x_pred = x0 @ Ft
            P_pred = F @ P0 @ Ft
            y_pred = measure(x_pred[:, :3], base[:, 0] + x_pred[:, S:S + 1] * delta[:, 0], pump)
            R = ((tuning.sigma * y_pred) ** 2)[..., :, None] * np.eye(m)
            present = present_all[:, k]
            step = ukf_step(x_pred, P_pred, y_obs[:, k], tuning.Q[j], R, tuning.weights, h,
                            None if present.all() else present)
            jitter += step.jitter
            x_new[j], P_new[j], loglik[:, j] = step.x, step.P, step.loglik
        log_post = np.log(c) + loglik
        mu_new = np.exp(log_post - logsumexp(log_post, axis=1, keepdims=True))
        x = np.where(active[None, :, None], x_new, x)
        P = np.where(active[None, :, None, None], P_new, P)
        mu = np.where(active[:, None], mu_new, mu)
        mean = np.einsum("rj,jra->ra", mu, x)
        d = x - mean[None]
        cov = np.einsum("rj,jrab->rab", mu, P + d[..., :, None] * d[..., None, :])
        out_s[active, k] = mean[active, S]
        out_rate[active, k] = mean[active, RATE]
        out_cov[active, k] = cov[active][:, 3:, 3:]
        out_modes[active, k] = mu[active]
    return SeverityRun(out_s, out_rate, out_cov, out_modes, np.einsum("rj,jra->ra", mu, x), jitter)
