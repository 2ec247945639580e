"""The model-set update of SPEC §8 on the shared path: filters that restart after a step of
their own, grouped by that step.

After a restart from a posterior (x, P) the covariances follow a recursion that never
sees the data (:func:`fastbank._run_shared`), so every row restarted after the same step
from the same P shares them again. :func:`run_restarted` runs one batched covariance
recursion for all such groups at once (the groups on the leading axis, each for as many
steps as it has left) and then each group's means through the shared loop, instead of the
general per-row bank (≈ 60× the cost per filter step). :func:`posterior_at` gives one
model's posterior at given steps from the shared path, in blocks that end at those steps,
instead of the general bank's whole tracked history.

The results are the general bank's to rounding (the tests hold them equal to 1e-12).
Where the shared path does not apply (missing channels, rows of one step restarted from
different covariances) both fall back to the general bank.
"""

from __future__ import annotations

import numpy as np

from pumpdiag_cli.filters import bank_kernels
from pumpdiag_cli.filters.bank import Tuning
from pumpdiag_cli.filters.fastbank import N_X, N_Y, BankState, FastBankRun, Restart, run_fast_bank
from pumpdiag_cli.filters.timestep import bank_takes_dt
from pumpdiag_cli.filters.ukf import ukf_step
from pumpdiag_cli.pump.model import MeasurementModel, affine_form, measure_components


def posterior_at(y: np.ndarray, models: MeasurementModel, tuning: Tuning, steps: np.ndarray,
                 model: int, dt: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Model ``model``'s posterior mean and covariance after each step of ``steps``
    (increasing, distinct).

    Returns x (seeds, len(steps), 3) and P (len(steps), 3, 3) (the same for every seed),
    from the bank run over ``y`` (seeds, steps, 5) in blocks that end at the wanted steps
    (each continued from the previous block's state: the same numbers as one pass). With
    missing channels, or an irregular ``dt`` (seeds, steps; see :func:`run_fast_bank`), the
    general bank's tracked history instead (per seed: P (seeds, …)).
    """
    ends = np.asarray(steps, dtype=int)
    if np.any(np.diff(ends) <= 0):
        raise ValueError("posterior_at needs increasing, distinct steps")
    if np.isnan(y).any() or bank_takes_dt(dt):
        run = run_fast_bank(y, models, tuning, track=model, dt=dt)
        return run.x[:, ends], run.P[:, ends]
    xs, Ps = [], []
    state, start = None, 0
    for end in ends:   # filter steps start … end, then read the state
        state = run_fast_bank(y[:, start:end + 1], models, tuning, state=state).state
        start = end + 1
        xs.append(state.x[:, model])
        Ps.append(state.P[model])
    return np.stack(xs, axis=1), np.stack(Ps)


def _group_covariances(models: MeasurementModel, tuning: Tuning, P_start: np.ndarray, lengths: np.ndarray):
    """The shared path's covariance rows for each group: K (steps, G, M, 3, 5), whitening
    (steps, G, M, 5, 5), log|P_yy| (steps, G, M), the posterior P after each group's last
    step (G, M, 3, 3) and the pivots raised. Group g starts from ``P_start[g]`` (3, 3) and
    runs ``lengths[g]`` steps; the groups are sorted by length, longest first, so that the
    groups still running at a step are a leading slice of the batch."""
    n_groups, n_models = len(lengths), np.shape(models.flow_gain)[0]
    column = MeasurementModel(*(np.asarray(a, dtype=float)[:, None] for a in models))

    def h(chi):
        return np.stack(measure_components(chi[..., 0], chi[..., 1], chi[..., 2], column), axis=-1)

    longest = int(lengths.max())
    K = np.zeros((longest, n_groups, n_models, N_X, N_Y))
    whiten = np.zeros((longest, n_groups, n_models, N_Y, N_Y))
    logdet = np.zeros((longest, n_groups, n_models))
    P = np.array(np.broadcast_to(P_start[:, None], (n_groups, n_models, N_X, N_X)), dtype=float)
    x = np.broadcast_to(tuning.x0, (n_groups, n_models, N_X))
    zeros = np.zeros((n_groups, n_models, N_Y))
    jitter = 0
    for k in range(longest):
        g = int(np.count_nonzero(lengths > k))   # groups with a step k: a leading slice
        step = ukf_step(x[:g], P[:g], zeros[:g], tuning.Q, tuning.R, tuning.weights, h)
        P[:g] = step.P
        K[k, :g] = step.K
        whiten[k, :g] = np.linalg.inv(step.L_S)
        logdet[k, :g] = 2.0 * np.log(np.diagonal(step.L_S, axis1=-2, axis2=-1)).sum(axis=-1)
        jitter += int(step.jitter)
    return K, whiten, logdet, P, jitter


def run_restarted(y: np.ndarray, models: MeasurementModel, tuning: Tuning, restart: Restart,
                  dt: np.ndarray | None = None) -> FastBankRun:
    """``run_fast_bank(y, models, tuning, restart=restart)`` on the shared path.

    Every row first runs from the tuning's x₀, P₀ (what the general bank's rows do before
    their restart: one shared pass over all rows); then the rows restarted after step s,
    from the same P, run steps s + 1 … as one group of the shared loop, their means starting
    from their own ``restart.x`` and the group's covariance rows from ``restart.P``. An
    irregular ``dt`` (rows, steps; see :func:`run_fast_bank`) makes the general bank run.
    """
    y = np.asarray(y, dtype=float)
    n_rows, steps, _ = y.shape
    after = np.asarray(restart.after, dtype=int)
    restarted = (after >= 0) & (after < steps - 1)      # a restart after the last step changes nothing
    shifts = np.unique(after[restarted])
    rows_of = [np.flatnonzero(after == s) for s in shifts]
    P_start = np.asarray(restart.P, dtype=float)
    same = all(np.all(P_start[rows] == P_start[rows[:1]]) for rows in rows_of)
    if not same or np.isnan(y).any() or bank_takes_dt(dt):
        return run_fast_bank(y, models, tuning, restart=restart, dt=dt)

    base = run_fast_bank(y, models, tuning)               # the shared pass from x₀, P₀
    loglik, res0 = base.loglik, base.residual_normal
    n_models = loglik.shape[2]
    x_end = np.array(base.state.x)
    P_end = np.array(np.broadcast_to(base.state.P, (n_rows, n_models, N_X, N_X)))
    jitter = base.jitter
    if len(shifts):
        order = np.argsort(shifts, kind="stable")          # earliest restart = most steps left: first
        shifts, rows_of = shifts[order], [rows_of[i] for i in order]
        lengths = steps - 1 - shifts
        K, whiten, logdet, P_last, group_jitter = _group_covariances(
            models, tuning, np.stack([P_start[rows[0]] for rows in rows_of]), lengths)
        jitter += group_jitter
        H, b = affine_form(MeasurementModel(*(np.asarray(a, dtype=float) for a in models)))
        for g, (s, rows) in enumerate(zip(shifts, rows_of, strict=True)):
            n = int(lengths[g])
            x = np.array(np.broadcast_to(np.asarray(restart.x, dtype=float)[rows, None], (len(rows), n_models, N_X)))
            ll, e, _, finite = bank_kernels.shared_means(
                y[rows, s + 1:], H, b, np.ascontiguousarray(K[:n, g]), np.ascontiguousarray(whiten[:n, g]),
                np.ascontiguousarray(logdet[:n, g]), np.arange(n), x, False)
            loglik[rows, s + 1:] = ll
            res0[rows, s + 1:] = e
            x_end[rows] = x
            P_end[rows] = P_last[g]
    if not np.isfinite(loglik).all():
        return run_fast_bank(y, models, tuning, restart=restart)   # raises the general bank's error
    return FastBankRun(loglik, res0, jitter, 0, state=BankState(x_end, P_end, steps))
