"""The diagnosis bank on real time (issue 25, Deliver 3): with a time column each step's
prediction adds Δt · Q (the state models are random walks per nominal step); regular
sampling, or no time column, runs exactly today's filters."""

import numpy as np
import pytest
from helpers import pump_as_linear
from scipy.stats import multivariate_normal

from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.pipeline import single_model_set
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.filters.bank import filter_tuning, run_bank
from pumpdiag_cli.filters.fastbank import BankState, Restart, run_fast_bank
from pumpdiag_cli.filters.switching import posterior_at, run_restarted
from pumpdiag_cli.filters.timestep import BANK_JITTER, REGULAR_DT, irregular_rows, relative_dt
from pumpdiag_cli.pump.model import measurement_model


def _kalman(x, P, ys, dts, H, b, Q, R):
    """Textbook KF of x_k = x_{k−1} + w_k, w_k ~ N(0, Δt_k Q): log-likelihoods per step."""
    out = []
    for y, dt in zip(ys, dts, strict=True):
        P = P + dt * Q
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        e = y - (H @ x + b)
        x = x + K @ e
        A = np.eye(3) - K @ H
        P = A @ P @ A.T + K @ R @ K.T
        out.append(multivariate_normal(mean=np.zeros(5), cov=S).logpdf(e))
    return np.array(out)


def _dts(rng, shape):
    return rng.choice([0.5, 1.0, 2.0], size=shape, p=[0.25, 0.5, 0.25])


def test_both_banks_with_a_time_column_equal_the_kalman_filter_with_dt_q():
    """The pump model is affine in the state, so the UKF is exact: both banks with Δt ∈
    {0.5, 1, 2} give the KF's log-likelihoods with Q_k = Δt_k Q, and not the step KF's."""
    config = Config()
    ms = single_model_set(config)
    y = simulate(config, single_fault(config, "S2"), [0, 1])[:, :80]
    dt = _dts(np.random.default_rng(3), y.shape[:2])
    tuning = filter_tuning(config)
    fast = run_fast_bank(y, measurement_model(ms.thetas, config.pump), tuning, dt=dt)
    ref = run_bank(config, y, ms.thetas, dt=dt)
    H, b = pump_as_linear(config, ms.thetas)
    for seed in range(2):
        for i in range(ms.size):
            kf = _kalman(tuning.x0, tuning.P0, y[seed], dt[seed], H[i], b[i], tuning.Q, tuning.R)
            np.testing.assert_allclose(fast.loglik[seed, :, i], kf, rtol=1e-8)
            np.testing.assert_allclose(ref.loglik[seed, :, i], kf, rtol=1e-8)
    steps_kf = _kalman(tuning.x0, tuning.P0, y[0], np.ones(80), H[0], b[0], tuning.Q, tuning.R)
    assert np.abs(fast.loglik[0, :, 0] - steps_kf).max() > 1e-3   # Δt does enter


def test_a_gap_predicts_p_plus_dt_q():
    """One step with no channel and Δt = 5 is a prediction only: P after it = P before + 5 Q
    (and Δt = 0.5: + Q/2), exactly as the random walk says."""
    config = Config()
    ms = single_model_set(config)
    y = simulate(config, single_fault(config, "S1"), [0])[:, :40].copy()
    y[0, 20] = y[0, 30] = np.nan
    dt = np.ones((1, 40))
    dt[0, 20], dt[0, 30] = 5.0, 0.5
    Q = filter_tuning(config).Q
    run = run_fast_bank(y, measurement_model(ms.thetas, config.pump), filter_tuning(config), track=2, dt=dt)
    np.testing.assert_allclose(run.P[0, 20], run.P[0, 19] + 5.0 * Q, rtol=1e-12)
    np.testing.assert_allclose(run.P[0, 30], run.P[0, 29] + 0.5 * Q, rtol=1e-12)
    np.testing.assert_array_equal(run.x[0, 20], run.x[0, 19])


def test_regular_sampling_runs_todays_bank_byte_for_byte():
    """No time column, Δt = 1 and Δt = 1 ± 1e-7 (rounded time stamps) give identical
    outputs; in a batch with an irregular run the regular runs stay identical too, and the
    irregular run equals its own run alone."""
    config = Config()
    ms = single_model_set(config)
    models, tuning = measurement_model(ms.thetas, config.pump), filter_tuning(config)
    y = simulate(config, single_fault(config, "S3"), range(4))[:, :150]
    today = run_fast_bank(y, models, tuning, innovations=True)
    rounded = 1.0 + 1e-7 * np.random.default_rng(1).uniform(-1, 1, y.shape[:2])
    assert REGULAR_DT > 1e-7 and not irregular_rows(rounded).any()
    for dt in (None, np.ones(y.shape[:2]), rounded):
        run = run_fast_bank(y, models, tuning, innovations=True, dt=dt)
        for field in ("loglik", "residual_normal", "white_normal", "sd_normal"):
            np.testing.assert_array_equal(getattr(run, field), getattr(today, field))
    mixed = rounded.copy()
    mixed[2, 60:70] = 2.0
    run = run_fast_bank(y, models, tuning, innovations=True, dt=mixed)
    keep = [0, 1, 3]
    for field in ("loglik", "residual_normal", "white_normal", "sd_normal"):
        np.testing.assert_array_equal(getattr(run, field)[keep], getattr(today, field)[keep])
    alone = run_fast_bank(y[2:3], models, tuning, innovations=True, dt=mixed[2:3])
    np.testing.assert_array_equal(run.loglik[2], alone.loglik[0])
    assert not np.allclose(run.loglik[2, 60:], today.loglik[2, 60:], rtol=1e-6)
    np.testing.assert_array_equal(run.state.x[keep], today.state.x[keep])
    np.testing.assert_array_equal(run.state.P[keep], np.broadcast_to(today.state.P, (3, *today.state.P.shape)))


def test_a_loggers_jitter_runs_the_step_bank_and_moves_the_probabilities_negligibly():
    """A run whose Δt stays within BANK_JITTER of 1 takes the step bank (byte for byte:
    the fast path), and that costs nothing a user could read: the reference bank told the
    jitter (Δt · Q every step) gives MM probabilities within 1e-3 of it. A jitter beyond
    the tolerance takes the Δt path."""
    config = Config()
    ms = single_model_set(config)
    models, tuning = measurement_model(ms.thetas, config.pump), filter_tuning(config)
    y = simulate(config, single_fault(config, "S2"), range(3))[:, :240]
    rng = np.random.default_rng(7)
    jitter = 1.0 + BANK_JITTER * rng.uniform(-1.0, 1.0, y.shape[:2])
    assert not irregular_rows(jitter, BANK_JITTER).any()
    today = run_fast_bank(y, models, tuning)
    np.testing.assert_array_equal(run_fast_bank(y, models, tuning, dt=jitter).loglik, today.loglik)

    def probabilities(loglik):   # Eq. 5 without the floor: the posterior over the models
        cum = np.cumsum(loglik, axis=1)
        return np.exp(cum - np.logaddexp.reduce(cum, axis=-1, keepdims=True))

    told = run_bank(config, y, ms.thetas, dt=jitter)
    steps = probabilities(run_bank(config, y, ms.thetas).loglik)
    assert np.abs(probabilities(told.loglik) - steps).max() < 1e-3
    wider = jitter.copy()
    wider[1, 100] = 1.0 + 2 * BANK_JITTER
    assert irregular_rows(wider, BANK_JITTER).tolist() == [False, True, False]


def test_restarts_missing_channels_and_blocks_keep_working_with_dt():
    """With an irregular Δt: a restart after step s equals a fresh bank from the restart's
    posterior on the steps after s; two blocks equal one pass; missing channels still skip."""
    config = Config()
    ms = single_model_set(config)
    models, tuning = measurement_model(ms.thetas, config.pump), filter_tuning(config)
    y = simulate(config, single_fault(config, "S4"), range(3))[:, :120].copy()
    y[1, 50, 2] = np.nan
    y[2, 70] = np.nan
    dt = _dts(np.random.default_rng(7), y.shape[:2])
    s = 59
    x_s, P_s = posterior_at(y, models, tuning, np.array([s]), 1, dt=dt)
    restart = Restart(np.full(3, s), x_s[:, 0], P_s[:, 0])
    restarted = run_restarted(y, models, tuning, restart, dt=dt)
    fresh_state = BankState(np.broadcast_to(x_s[:, 0, None], (3, ms.size, 3)),
                            np.broadcast_to(P_s[:, 0, None], (3, ms.size, 3, 3)), 0)
    fresh = run_fast_bank(y[:, s + 1:], models, tuning, state=fresh_state, dt=dt[:, s + 1:])
    np.testing.assert_allclose(restarted.loglik[:, s + 1:], fresh.loglik, rtol=1e-12, atol=1e-12)
    whole = run_fast_bank(y, models, tuning, dt=dt)
    first = run_fast_bank(y[:, :50], models, tuning, dt=dt[:, :50])
    second = run_fast_bank(y[:, 50:], models, tuning, state=first.state, dt=dt[:, 50:])
    np.testing.assert_allclose(np.concatenate([first.loglik, second.loglik], axis=1), whole.loglik, rtol=1e-12)
    assert whole.missing_steps == 2 and (whole.loglik[2, 70] == 0).all()
    ref = run_bank(config, y, ms.thetas, dt=dt)
    np.testing.assert_allclose(whole.loglik, ref.loglik, rtol=1e-9)


def test_relative_dt_is_each_step_over_the_runs_median():
    dt, nominal = relative_dt(np.array([[0.0, 0.5, 1.0, 2.0, 2.5, 3.0]]))
    np.testing.assert_allclose(dt, [[1.0, 1.0, 1.0, 2.0, 1.0, 1.0]])
    assert nominal == pytest.approx([0.5])


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """A model and one S2 run (short schedule) three ways: no time column, a regular time
    column (0.5 s steps), and irregular times (samples dropped: Δt of 0.5, 1 and 2.5 s)."""
    import pandas as pd

    from tests.test_diagnose_outputs import SHORT, SVM, invoke

    folder = tmp_path_factory.mktemp("bankdt")
    assert invoke("train-svm", *SVM, "--out", folder / "svm").exit_code == 0
    assert invoke("simulate", *SHORT, "--fault", "S2", "--seeds", "1", "--out", folder / "sim").exit_code == 0
    frame = pd.read_csv(folder / "sim" / "measurements.csv").drop(columns=["scenario", "seed", "true_state", "ramp"])
    frame.drop(columns=["step"]).to_csv(folder / "plain.csv", index=False)
    timed = frame.assign(time=frame["step"] * 0.5).drop(columns=["step"])
    timed.to_csv(folder / "timed.csv", index=False)
    k = frame["step"]
    drop = k.between(20, 23) | ((k > 60) & (k % 2 == 1)) | ((k > 90) & (k % 3 == 0))
    timed[~drop].to_csv(folder / "irregular.csv", index=False)
    return folder


def _diagnose(recordings, name, out):
    from tests.test_diagnose_outputs import SVM, invoke

    return invoke("diagnose", *SVM, "--model", recordings / "svm" / "svm.skops", "--measurements",
                  recordings / name, "--out", out, "--no-figures")


def test_a_regular_time_column_gives_the_probabilities_of_no_time_column(recordings, tmp_path):
    import pandas as pd

    for name in ("plain.csv", "timed.csv"):
        assert _diagnose(recordings, name, tmp_path / name).exit_code == 0
    plain = pd.read_csv(tmp_path / "plain.csv" / "probabilities.csv", dtype=str)
    timed = pd.read_csv(tmp_path / "timed.csv" / "probabilities.csv", dtype=str)
    assert "time" in timed and "time" not in plain
    pd.testing.assert_frame_equal(timed.drop(columns=["time"]), plain)


def test_diagnose_on_irregular_times_exits_0_and_says_what_the_regular_recording_says(recordings, tmp_path):
    """The same run with samples dropped: exit 0, S2 isolated, the first alarm at the same
    time (to within a sample of the sparser part), and the same model-fit judgement (this
    short run's 38 healthy samples are on the check's edge either way)."""
    import json
    import re

    said = {}
    for name in ("timed.csv", "irregular.csv"):
        result = _diagnose(recordings, name, tmp_path / name)
        assert result.exit_code == 0, result.output
        line = result.stdout.strip().splitlines()[0]
        assert "isolated S2" in line and "Traceback" not in result.output
        fit = json.loads((tmp_path / name / "summary.json").read_text())["runs"][0]["model_fit"]["ok"]
        said[name] = (float(re.search(r"first alarm step \d+ \(t = ([\d.]+)\)", line).group(1)), fit,
                      "does not fit" in result.output)
    (t_regular, *rest_regular), (t_irregular, *rest_irregular) = said.values()
    assert abs(t_irregular - t_regular) <= 1.5 and rest_irregular == rest_regular
