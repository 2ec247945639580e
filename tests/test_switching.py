"""The model-set update on the shared path (filters/switching.py) against the general
per-row bank it replaces: the same filters to 1e-12, and the same two-fault diagnosis."""

import numpy as np
import pytest

from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments import pipeline
from pumpdiag_cli.experiments.pipeline import diagnose_two_faults, single_model_set, train_svm, updated_model_set
from pumpdiag_cli.experiments.simulate import simulate, two_faults
from pumpdiag_cli.filters import fastbank
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.fastbank import Restart, run_fast_bank
from pumpdiag_cli.filters.switching import posterior_at, run_restarted
from pumpdiag_cli.pump.model import measurement_model

CONFIG = Config()
TOL = 1e-12


def _assert_close(a, b, tol=TOL):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert np.max(np.abs(a - b)) <= tol * max(float(np.max(np.abs(b))), 1.0)


def _runs(n_seeds, steps=160):
    y = simulate(CONFIG, two_faults(CONFIG, "S1", "S2"), range(n_seeds))[:, :steps].copy()
    return y, filter_tuning(CONFIG)


def test_posterior_at_given_steps_is_the_general_banks_tracked_posterior():
    y, tuning = _runs(7)
    models = measurement_model(single_model_set(CONFIG).thetas, CONFIG.pump)
    steps = np.array([0, 3, 40, 41, 159])
    x, P = posterior_at(y, models, tuning, steps, 1)
    general = run_fast_bank(y, models, tuning, track=1)
    assert P.shape == (5, 3, 3)
    _assert_close(x, general.x[:, steps])
    _assert_close(np.broadcast_to(P, general.P[:, steps].shape), general.P[:, steps])


def test_restarted_rows_grouped_by_step_are_the_general_banks_rows():
    """Rows restarted after different steps (several per step, some never, one after the
    last step) from per-row means and a per-step covariance: every output of every row, the
    steps before its restart included, and where each filter stopped."""
    y, tuning = _runs(11)
    models = measurement_model(updated_model_set(CONFIG, "S1").thetas, CONFIG.pump)
    after = np.array([-1, 30, 30, 75, -1, 120, 30, 159, 75, 0, 12])
    rng = np.random.default_rng(np.random.SeedSequence([27, 6]))
    x = tuning.x0 * (1 + 0.01 * rng.standard_normal((len(after), 3)))
    P_of_step = {s: tuning.P0 * (1.0 + 0.1 * i) for i, s in enumerate(np.unique(after))}
    P = np.stack([P_of_step[s] for s in after])
    restart = Restart(after, x, P)
    got = run_restarted(y, models, tuning, restart)
    ref = run_fast_bank(y, models, tuning, restart=restart, shared=False)
    _assert_close(got.loglik, ref.loglik)
    _assert_close(got.residual_normal, ref.residual_normal)
    _assert_close(got.state.x, ref.state.x)
    _assert_close(got.state.P, ref.state.P)


def test_restarted_rows_with_missing_channels_take_the_general_bank():
    y, tuning = _runs(4, steps=60)
    y[1, 20, 2] = np.nan
    models = measurement_model(updated_model_set(CONFIG, "S1").thetas, CONFIG.pump)
    restart = Restart(np.array([10, 10, -1, 30]), np.broadcast_to(tuning.x0, (4, 3)),
                      np.broadcast_to(tuning.P0, (4, 3, 3)))
    got = run_restarted(y, models, tuning, restart)
    ref = run_fast_bank(y, models, tuning, restart=restart, shared=False)
    assert got.missing_steps == 1
    np.testing.assert_array_equal(got.loglik, ref.loglik)


@pytest.fixture(scope="module")
def svms():
    sets = (single_model_set(CONFIG), updated_model_set(CONFIG, "S1"))
    return {ms.key: train_svm(CONFIG, ms)[0] for ms in sets}


def test_two_fault_diagnosis_on_the_shared_path_is_the_general_banks(svms, monkeypatch):
    """diagnose_two_faults as it was: every bank the general per-row bank (the first set's
    with the isolated fault's history tracked, the updated set's with restarts)."""
    y = simulate(CONFIG, two_faults(CONFIG, "S1", "S2"), range(12))
    got = diagnose_two_faults(CONFIG, y, "S1", svms, [0.98, 0.95])
    assert (got.switch >= 0).any() and len(np.unique(got.switch[got.switch >= 0])) > 1   # several groups

    def general(y, models, tuning, **options):
        return fastbank.run_fast_bank(y, models, tuning, shared=False, **options)

    def tracked(y, models, tuning, steps, model):
        run = general(y, models, tuning, track=model)
        return run.x[:, steps], run.P[:, steps]

    monkeypatch.setattr(pipeline, "run_fast_bank", general)
    monkeypatch.setattr(pipeline, "posterior_at", tracked)
    monkeypatch.setattr(pipeline, "run_restarted", lambda y, m, t, restart: general(y, m, t, restart=restart))
    ref = diagnose_two_faults(CONFIG, y, "S1", svms, [0.98, 0.95])
    np.testing.assert_array_equal(got.switch, ref.switch)
    assert np.array_equal(np.isnan(got.p), np.isnan(ref.p))
    _assert_close(np.nan_to_num(got.p), np.nan_to_num(ref.p))
