"""A bank of state models run over a measurement sequence (SPEC §3–4).

:func:`run_bank` is the straightforward bank on :func:`pumpdiag_cli.filters.ukf.ukf_step`;
:mod:`pumpdiag_cli.filters.fastbank` computes the same quantities faster, and is what the
pipeline uses. Both take the filter tuning from :func:`filter_tuning`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pumpdiag_cli.config import Config
from pumpdiag_cli.filters.ukf import UnscentedWeights, ukf_step, unscented_weights
from pumpdiag_cli.pump.model import measure, nominal_measurement, operating_state


class Tuning(NamedTuple):
    """The filter constants shared by every model of a bank."""

    x0: np.ndarray   # (3,) initial state: the operating point
    P0: np.ndarray   # (3, 3)
    Q: np.ndarray    # (3, 3)
    R: np.ndarray    # (5, 5)
    weights: UnscentedWeights


def filter_tuning(config: Config) -> Tuning:
    """Q, R and P₀ as diagonal matrices of (relative σ × nominal value)² (SPEC §3)."""
    f = config.filter
    x0 = operating_state(config.pump)
    y0 = nominal_measurement(config.pump)
    return Tuning(
        x0=x0,
        P0=np.diag((np.asarray(f.initial_covariance_relative) * x0) ** 2),
        Q=np.diag((np.asarray(f.process_noise_relative) * x0) ** 2),
        R=np.diag((np.asarray(f.measurement_noise_relative) * y0) ** 2),
        weights=unscented_weights(3, f.ukf_alpha, f.ukf_beta, f.ukf_kappa),
    )


class BankRun(NamedTuple):
    """Everything the reference bank computes; leading axes as y's without (steps, 5)."""

    residual: np.ndarray  # (..., steps, models, 5)
    S: np.ndarray         # (..., steps, models, 5, 5)
    loglik: np.ndarray    # (..., steps, models)
    x: np.ndarray         # (..., steps, models, 3)
    jitter: int


def run_bank(config: Config, y: np.ndarray, thetas: np.ndarray, dt: np.ndarray | None = None) -> BankRun:
    """Filter ``y`` (..., steps, 5) with one UKF per row of ``thetas`` (models, 4).

    Missing channels are NaN in ``y``: the filter updates with the channels present and
    predicts only when none is. ``dt`` (..., steps): each step's Δt in nominal steps, its
    prediction adding Δt · Q (None: Q). Returns full histories; meant for tests and small runs.
    """
    tuning = filter_tuning(config)
    y = np.asarray(y, dtype=float)
    *lead, steps, _ = y.shape
    n_models = len(thetas)
    x = np.broadcast_to(tuning.x0, (*lead, n_models, 3)).copy()
    P = np.broadcast_to(tuning.P0, (*lead, n_models, 3, 3)).copy()
    theta = np.asarray(thetas, dtype=float)[:, None, :]  # against (..., models, 2n+1, 3)

    def h(chi: np.ndarray) -> np.ndarray:
        return measure(chi, theta, config.pump)

    out_e, out_s, out_ll, out_x = [], [], [], []
    jitter = 0
    for k in range(steps):
        yk = y[..., k, :]
        present = ~np.isnan(yk)
        obs = np.where(present, yk, 0.0)[..., None, :]
        Q = tuning.Q if dt is None else np.asarray(dt, dtype=float)[..., k, None, None, None] * tuning.Q
        res = ukf_step(x, P, obs, Q, tuning.R, tuning.weights, h, present[..., None, :])
        x, P = res.x, res.P
        jitter += res.jitter
        out_e.append(res.residual)
        out_s.append(res.S)
        out_ll.append(res.loglik)
        out_x.append(x)
    stack = lambda seq: np.stack(seq, axis=len(lead))  # noqa: E731
    return BankRun(stack(out_e), stack(out_s), stack(out_ll), stack(out_x), jitter)
