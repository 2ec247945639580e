"""Severity estimation, RUL forecast and severity profiles (issue 10)."""

import importlib.util
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import Config, load_config
from pumpdiag_cli.errors import ConfigError
from pumpdiag_cli.experiments.simulate import relative_noise, simulate, single_fault
from pumpdiag_cli.prognosis.rul import current_fault, forecast, limit_severity, rul_cdf
from pumpdiag_cli.prognosis.severity import estimate_severity, rows_for_faults, severity_interval
from pumpdiag_cli.pump.faults import combined_theta, profile_values, single_fault_ramp
from pumpdiag_cli.pump.model import measure, operating_state


def _constant_severity_data(config, fault, level, seeds, steps):
    """Noisy measurements of a fault held at severity ``level`` from step 0."""
    theta = level * combined_theta(config, (fault,))
    clean = measure(operating_state(config.pump), theta, config.pump)
    eps = relative_noise(config.monte_carlo.base_seed, f"test-constant:{fault}", range(seeds), (steps, 5))
    return clean * (1.0 + config.noise.relative_sigma * eps)


@pytest.mark.parametrize("fault", ["S1", "S2", "S3", "S4"])
def test_constant_severity_converges_and_its_interval_covers(fault):
    """Known answer: at a constant true severity 0.6 the estimate converges to it, and the
    90 % interval holds the truth on about 90 % of seeds × late steps."""
    config = Config()
    y = _constant_severity_data(config, fault, 0.6, seeds=300, steps=120)
    yy, base, delta = rows_for_faults(config, y, (fault,))
    run = estimate_severity(config, yy, base, delta)
    iv = severity_interval(run, 0.90)
    late = slice(60, 120)
    assert abs(np.mean(run.s[:, -1]) - 0.6) < 0.01                  # unbiased
    assert np.sqrt(np.mean((run.s[:, -1] - 0.6) ** 2)) < 0.05          # converged
    assert abs(np.mean(run.rate[:, -1])) < 1e-3                        # no growth
    covered = (iv["s_lo"][:, late] <= 0.6) & (0.6 <= iv["s_hi"][:, late])
    assert 0.85 <= covered.mean() <= 0.95


def test_pooled_coverage_estimates_the_coverage_where_the_per_seed_median_does_not():
    """An exactly calibrated 90 % interval on a slowly varying error (AR(1), lag-1
    correlation 0.95, stationary σ 1, 70 steps a seed, 4,000 seeds): the pooled coverage
    is 0.90 within its sampling error, while the median of the seeds' own shares sits
    well above it, with a quarter of the seeds at 1 (why prognosis.csv leads with the
    pooled coverage)."""
    from pumpdiag_cli.prognosis.rul import pooled_coverage

    rng = np.random.default_rng(20221968)
    rho, steps, seeds = 0.95, 70, 4000
    e = np.empty((seeds, steps))
    e[:, 0] = rng.standard_normal(seeds)
    for k in range(1, steps):
        e[:, k] = rho * e[:, k - 1] + math.sqrt(1 - rho**2) * rng.standard_normal(seeds)
    inside = np.abs(e) <= 1.6448536269514722            # the central 90 % of N(0, 1)
    share = inside.mean(axis=1)
    assert abs(pooled_coverage(np.full(seeds, steps), inside.sum(axis=1)) - 0.90) < 0.01
    assert np.median(share) > 0.93 and np.mean(share == 1.0) > 0.2
    assert math.isnan(pooled_coverage(np.zeros(3), np.zeros(3)))     # no scored step: no coverage


def test_batched_filter_equals_the_reference_ukf_step():
    """The structure-of-arrays step is the reference ukf_step filter, missing data and
    per-row starts included."""
    config = Config()
    y = simulate(config, single_fault(config, "S3"), range(6))
    y[1, 150:160, 3] = np.nan
    y[2, 200, :] = np.nan
    yy, base, delta = rows_for_faults(config, y, ("S1", "S3"))
    start = np.array([0, 0, 5, 150, 230, 0, 0, 399, 10, 20, 30, 40])
    fast = estimate_severity(config, yy, base, delta, start, compiled=False)
    ref = estimate_severity(config, yy, base, delta, start, reference=True)
    assert np.array_equal(np.isnan(fast.s), np.isnan(ref.s))
    ok = ~np.isnan(ref.s)
    np.testing.assert_allclose(fast.s[ok], ref.s[ok], rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.rate[ok], ref.rate[ok], rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.cov[ok], ref.cov[ok], rtol=1e-8, atol=1e-16)
    np.testing.assert_allclose(fast.modes[ok], ref.modes[ok], rtol=0, atol=1e-10)
    assert np.isnan(fast.s[3, :150]).all() and not np.isnan(fast.s[3, 150:]).any()
    np.testing.assert_allclose(fast.modes[ok].sum(axis=-1), 1.0, rtol=0, atol=1e-12)   # a distribution
    assert fast.modes.shape[-1] == 2                                   # the default is a two-model IMM


@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba (the fast extra) not installed")
def test_compiled_imm_equals_the_numpy_batch():
    """The numba loop is the numpy batch path, missing data, per-row starts and a pump with
    losses included."""
    config = load_config(None, ["pump.volumetric_efficiency=0.95", "pump.hydromechanical_efficiency=0.9",
                                "noise.relative_sigma=[0.01, 0.02, 0.01, 0.015, 0.01]"])
    y = simulate(config, single_fault(config, "S3"), range(5))
    y[1, 150:160, 3] = np.nan
    y[2, 200, :] = np.nan
    yy, base, delta = rows_for_faults(config, y, ("S1", "S3", "S4"))
    start = np.arange(15) * 25
    ref = estimate_severity(config, yy, base, delta, start, compiled=False)
    fast = estimate_severity(config, yy, base, delta, start, compiled=True)
    assert np.array_equal(np.isnan(fast.s), np.isnan(ref.s)) and fast.jitter == ref.jitter
    ok = ~np.isnan(ref.s)
    for a, b in ((fast.s, ref.s), (fast.rate, ref.rate), (fast.cov, ref.cov), (fast.modes, ref.modes)):
        np.testing.assert_allclose(a[ok], b[ok], rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.x, ref.x, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="numba (the fast extra) not installed"))])
def test_a_filter_continued_from_its_final_state_is_the_one_run(compiled):
    """What a stream relies on: the IMM run in three pieces, each started from the last
    one's ``final`` state, gives the outputs of one run over all the steps (bit for bit:
    the same arithmetic), missing data included."""
    config = Config()
    y = simulate(config, single_fault(config, "S3"), range(3))
    y[1, 150:160, 3] = np.nan
    y[2, 200, :] = np.nan
    yy, base, delta = rows_for_faults(config, y, ("S1", "S3"))
    whole = estimate_severity(config, yy, base, delta, compiled=compiled)
    parts, state = [], None
    for lo, hi in ((0, 1), (1, 173), (173, y.shape[1])):
        run = estimate_severity(config, yy[:, lo:hi], base, delta, compiled=compiled, initial=state)
        parts.append(run)
        state = run.final
    for name in ("s", "rate", "cov", "modes"):
        np.testing.assert_array_equal(np.concatenate([getattr(r, name) for r in parts], axis=1), getattr(whole, name))
    for a, b in zip(state, whole.final):
        np.testing.assert_array_equal(a, b)
    assert state[0].shape == (len(yy), 2, 5) and np.isfinite(whole.s).all()


def test_imm_of_equal_models_is_the_single_filter_and_its_modes_follow_the_markov_chain():
    """Two equal models: every mixed estimate is that of the one filter (to 1e-12), and
    since their likelihoods are equal the model probabilities are μ₀ Πᵏ, the chain alone."""
    y = simulate(Config(), single_fault(Config(), "S4"), range(4))
    yy, base, delta = rows_for_faults(Config(), y, ("S4", "S2"))
    one = estimate_severity(load_config(None, ["prognosis.rate_change=0.7"]), yy, base, delta)
    config = load_config(None, ["prognosis.rate_change=[0.7, 0.7]", "prognosis.switch_probability=0.1",
                                "prognosis.manoeuvre_steps=3"])
    two = estimate_severity(config, yy, base, delta)
    np.testing.assert_allclose(two.s, one.s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(two.rate, one.rate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(two.cov, one.cov, rtol=1e-9, atol=1e-16)
    pi = np.array([[0.9, 0.1], [1 / 3, 2 / 3]])
    mu, chain = np.array([0.5, 0.5]), []
    for _ in range(y.shape[1]):
        mu = mu @ pi
        chain.append(mu)
    np.testing.assert_allclose(two.modes, np.broadcast_to(chain, two.modes.shape), rtol=0, atol=1e-12)
    assert np.array_equal(one.modes, np.ones_like(one.modes))


def _ramp_filter(fault, seeds=100):
    """The paper's linear ramp of ``fault`` on ``seeds`` seeds; returns run(*overrides) →
    (the severity filter's run with those config overrides, whether its 90 % interval
    covers the true severity, (seeds, steps))."""
    base_config = Config()
    scenario = single_fault(base_config, fault)
    yy, base, delta = rows_for_faults(base_config, simulate(base_config, scenario, range(seeds)), (fault,))

    def run(*overrides):
        r = estimate_severity(load_config(None, list(overrides)), yy, base, delta)
        iv = severity_interval(r, 0.90)
        return r, (iv["s_lo"] <= scenario.ramp) & (scenario.ramp <= iv["s_hi"])

    return run


def test_imm_follows_the_ramp_and_its_end_where_either_single_model_fails():
    """On the linear ramp the IMM's quiet model gives a steadier rate than the manoeuvre
    model alone, and the manoeuvre model keeps the interval honest after the ramp's end,
    where the quiet model alone stops covering the truth (100 seeds of S2)."""
    ramp = _ramp_filter("S2")

    def run(*overrides):
        r, hit = ramp(*overrides)
        after = hit[:, 300:].mean()
        rate_error = np.sqrt(np.mean((r.rate[:, 199] * 200 - 1.0) ** 2))    # at half the ramp, in units of 1/T
        return after, rate_error

    imm_after, imm_rate = run()
    quiet_after, quiet_rate = run("prognosis.rate_change=0.1")
    loud_after, loud_rate = run("prognosis.rate_change=4.0")
    assert 0.85 <= imm_after <= 0.95 and quiet_after < 0.7
    assert imm_rate < 0.75 * loud_rate


def test_rate_jump_manoeuvre_follows_the_ramps_end_better():
    """The ramp's end is one jump of the rate: a manoeuvre model whose noise is on ṡ alone
    (``prognosis.manoeuvre: rate_jump``) covers the truth over the 40 steps after it more
    often than the default white-noise acceleration model, and is still a filter of s: its
    estimate is back on the truth by the end of the run (100 seeds of S3)."""
    ramp = _ramp_filter("S3")

    def run(*overrides):
        r, hit = ramp(*overrides)
        return hit[:, 300:340].mean(), np.abs(r.s[:, -1] - 1.0).max()

    default_kink, _ = run()
    jump_kink, jump_last = run("prognosis.manoeuvre=rate_jump", "prognosis.rate_change=[0.1, 0.75]",
                               "prognosis.manoeuvre_steps=3.0", "prognosis.switch_probability=0.003")
    assert jump_kink > default_kink + 0.05 and 0.75 <= jump_kink <= 0.97
    assert jump_last < 0.1


def test_rul_quantiles_solve_the_forecast_distribution():
    """Each RUL quantile t_p has P(s + ṡ t_p ≥ L) = p under the (s, ṡ) Gaussian, checked by
    sampling the joint Gaussian (an independent reference)."""
    rng = np.random.default_rng(7)
    mean = np.array([0.45, 0.7, 0.2])
    rate = np.array([0.005, 0.002, 0.01])
    sd = np.array([[0.03, 0.001], [0.05, 0.0015], [0.02, 0.003]])
    rho = np.array([0.6, -0.3, 0.0])
    cov = np.empty((3, 2, 2))
    cov[:, 0, 0], cov[:, 1, 1] = sd[:, 0] ** 2, sd[:, 1] ** 2
    cov[:, 0, 1] = cov[:, 1, 0] = rho * sd[:, 0] * sd[:, 1]
    fc = forecast(mean, rate, cov, 1.0, 0.90)
    assert np.all((0 < fc.lo) & (fc.lo < fc.median) & (fc.median < fc.hi))  # ∞ counts as largest
    np.testing.assert_allclose(fc.median, (1.0 - mean) / rate)
    assert np.isinf(fc.hi[1])     # ṡ > 0 has probability Φ(0.002/0.0015) = 0.91 < 0.95: never at 95 %
    for i in range(3):
        z = rng.multivariate_normal([mean[i], rate[i]], cov[i], size=400_000)
        for t, p in ((fc.lo[i], 0.05), (fc.median[i], 0.5), (fc.hi[i], 0.95)):
            if np.isinf(t):   # the limit is reached at all only with probability P(ṡ > 0)
                assert np.mean(z[:, 1] > 0) < p
            else:
                assert abs(np.mean(z[:, 0] + z[:, 1] * t >= 1.0) - p) < 0.004
    # a shrinking fault never reaches the limit at the median; one past it has RUL 0
    never = forecast(np.array([0.5]), np.array([-0.001]), cov[:1], 1.0, 0.9)
    assert np.isinf(never.median[0]) and np.isinf(never.hi[0])
    past = forecast(np.array([1.5]), np.array([0.001]), cov[:1], 1.0, 0.9)
    assert past.median[0] == 0 and past.lo[0] == 0
    assert 0.49 < rul_cdf(fc.median, mean, rate, cov, 1.0)[0] < 0.51


def test_channel_limit_is_solved_in_closed_form():
    """q 10 % below nominal: q ∝ tan(γ + sΔγ) for S1, (z + sΔz) for S3; p_o 2 MPa lower is s = 1 for S2."""
    config = load_config(None, ["prognosis.limit={channel: q, relative_change: -0.10}"])
    g, dg = math.radians(15.0), math.radians(-2.0)
    expect_s1 = (math.atan(0.9 * math.tan(g)) - g) / dg
    assert limit_severity(config, np.zeros(4), combined_theta(config, ("S1",))) == pytest.approx(expect_s1, rel=1e-6)
    assert limit_severity(config, np.zeros(4), combined_theta(config, ("S3",))) == pytest.approx(0.9, rel=1e-6)
    assert math.isinf(limit_severity(config, np.zeros(4), combined_theta(config, ("S2",))))  # q unaffected
    config = load_config(None, ["prognosis.limit={channel: p_o, absolute_change: -2.0}"])
    assert limit_severity(config, np.zeros(4), combined_theta(config, ("S2",))) == pytest.approx(1.0, rel=1e-6)
    assert limit_severity(Config(), np.zeros(4), combined_theta(config, ("S4",))) == 1.0


def test_reported_fault_is_held_over_unknown_and_ended_by_normal():
    idx = np.array([0, -1, 2, 2, -1, -1, 3, -1, 0, -1])
    assert current_fault(idx).tolist() == [-1, -1, 2, 2, 2, 2, 3, 3, -1, -1]


def test_profiles():
    config = Config()
    assert np.array_equal(single_fault_ramp(config.schedule)[100:300], np.arange(1, 201) / 200)  # the paper's, bit for bit
    exp = load_config(None, ["schedule.profile={kind: exponential, rate: 4}"])
    s = profile_values(exp.schedule.profile, 200)
    assert s[-1] == pytest.approx(1.0) and np.all(np.diff(s) > 0) and s[99] < 0.5 * 0.5  # accelerating
    step = load_config(None, ["schedule.profile={kind: step, at: 0.25, height: 0.8}"])
    s = profile_values(step.schedule.profile, 200)
    assert (s[:49] == 0).all() and (s[49:] == 0.8).all()
    walk = load_config(None, ["schedule.profile.kind=random_walk"])
    a = single_fault(walk, "S2").ramps([0])[0]
    b = single_fault(walk, "S2").ramps([0])[0]
    assert np.array_equal(a, b) and not np.array_equal(a, single_fault(walk, "S3").ramps([0])[0])   # keyed by scenario
    ramp = a[100:300]
    assert ramp[-1] == pytest.approx(1.0) and np.all(np.diff(ramp) >= 0) and not np.allclose(ramp, np.arange(1, 201) / 200)


@pytest.mark.parametrize("override, message", [
    ("schedule.profile={kind: exponential, rate: -1}", "schedule.profile.exponential.rate"),
    ("schedule.profile={kind: spiral}", "schedule.profile"),
    ("schedule.profile={kind: linear, rate: 2}", "unknown key"),
    ("prognosis.limit={channel: q}", "exactly one of relative_change or absolute_change"),
    ("prognosis.limit={channel: q, relative_change: -0.1, absolute_change: -1}", "exactly one"),
    ("prognosis.limit={severity: 0}", "prognosis.limit"),
    ("prognosis.interval=1.5", "prognosis.interval"),
    ("prognosis.rate_change=[]", "prognosis.rate_change"),
    ("prognosis.rate_change=[0.1, -1]", "prognosis.rate_change"),
    ("prognosis.switch_probability=0.9", "prognosis.switch_probability"),
    ("prognosis.manoeuvre_steps=0.5", "prognosis.manoeuvre_steps"),
    ("prognosis.manoeuvre=sideways", "prognosis.manoeuvre"),
    ("prognosis.state_noise=0", "prognosis.state_noise"),
])
def test_bad_prognosis_config_names_the_field(override, message):
    with pytest.raises(ConfigError, match="(?s)" + message.replace(".", r"\.").replace("(", r"\(")):
        load_config(None, [override])


def test_diagnose_writes_severity_for_a_measurement_file_in_its_time_unit(tmp_path):
    """A measured run with a time column (0.5 s a step): severity.csv's RUL in seconds is
    half its RUL in steps; the final estimates come out per run; write=false turns it off."""
    import pandas as pd

    from pumpdiag_cli.commands.severity import severity_summary

    config = Config()
    scenario = single_fault(config, "S2")
    y = simulate(config, scenario, [3])[0]
    frame = pd.DataFrame(y, columns=["N", "M", "p_i", "p_o", "q"])
    frame.insert(0, "time", 0.5 * np.arange(len(y)))
    frame["true_state"] = scenario.true_state
    frame["ramp"] = scenario.ramp
    path = tmp_path / "run.csv"
    frame.to_csv(path, index=False)
    from pumpdiag_cli.commands.common import train_models, write_models

    small = ["svm.train_steps_per_state=100", "scenarios.pairs=[]"]
    model_file = write_models(tmp_path / "svm", load_config(None, small), *train_models(load_config(None, small))[:2])
    quick = ["--model", str(model_file), *(a for o in small for a in ("--set", o))]
    result = CliRunner().invoke(app, ["diagnose", "--measurements", str(path), "--out", str(tmp_path / "a"), *quick])
    assert result.exit_code == 0, result.output
    sev = pd.read_csv(tmp_path / "a" / "severity.csv")
    assert {"run", "step", "time", "method", "s_hat", "s_lo", "s_hi", "s_rate", "rul_steps", "rul_lo", "rul_hi",
            "rul_time"} <= set(sev.columns)
    finite = np.isfinite(sev["rul_steps"])
    np.testing.assert_allclose(sev.loc[finite, "rul_time"], 0.5 * sev.loc[finite, "rul_steps"])
    np.testing.assert_allclose(sev["time"], 0.5 * sev["step"])
    late = sev[(sev["method"] == "MM") & (sev["step"] == 399)].iloc[0]
    assert late["fault"] == "S2" and late["s_lo"] <= 1.0 <= late["s_hi"]      # held at the full fault
    assert (tmp_path / "a" / "prognosis.md").exists()
    summary = severity_summary(sev)
    assert summary["measurements/0"]["MM"]["step"] == 399
    assert summary["measurements/0"]["MM"]["s_hat"] == pytest.approx(late["s_hat"])
    from pumpdiag_cli.commands.severity_files import file_severity

    off = load_config(None, ["prognosis.write=false"])
    assert file_severity(off, {}, tmp_path / "b", runs=[]) is None and not (tmp_path / "b").exists()


def test_true_remaining_life_of_every_run_at_once_equals_the_per_run_one():
    """severity.csv's true RUL, computed for all runs together, is each run's own (paths
    that reach the limit, reach it before onset, or never reach it)."""
    from pumpdiag_cli.commands.severity import _true_rul, _true_rul_rows

    rng = np.random.default_rng(3)
    sev = np.cumsum(rng.gamma(1.0, 0.004, size=(6, 300)), axis=1)
    sev[4] = 0.2                                         # never reaches the limit
    sev[5, :40] = 1.5                                    # past it before onset, then below
    sev[5, 40:] = 0.3
    onset = np.array([0, 50, 100, 120, 10, 30])
    rows = _true_rul_rows(sev, 1.0, onset)
    for i in range(6):
        np.testing.assert_array_equal(rows[i], _true_rul(sev[i], 1.0, int(onset[i])))
    assert np.isfinite(rows[0]).any() and np.isnan(rows[4]).all()


def test_severity_of_a_file_in_blocks_of_runs_is_the_one_block_result(tmp_path, monkeypatch):
    """diagnose --measurements estimates, tables and writes the severity a few runs at a time
    (filtered in a background thread): severity.csv and prognosis.csv are the same bytes as
    with every run in one block, for runs of two lengths and four faults, and the per-run
    final estimates the same."""
    import pandas as pd

    from pumpdiag_cli.commands import severity_files as severity_cmd
    from pumpdiag_cli.commands.common import train_models, write_models

    small = ["svm.train_steps_per_state=100", "scenarios.pairs=[]", "schedule.normal_steps=40",
             "schedule.ramp_steps=60", "schedule.fault_steps=20"]
    config = load_config(None, small)
    rows = []
    for fault in ("S1", "S2", "S3", "S4"):
        y = simulate(config, single_fault(config, fault), range(3))
        scenario = single_fault(config, fault)
        for seed in range(3):
            steps = len(y[seed]) - (10 if seed == 2 else 0)        # the third seed of each is shorter
            part = pd.DataFrame(y[seed][:steps], columns=["N", "M", "p_i", "p_o", "q"])
            part.insert(0, "run", f"{fault}_{seed}")
            part["true_state"] = scenario.true_state[:steps]
            part["ramp"] = scenario.ramp[:steps]
            rows.append(part)
    pd.concat(rows, ignore_index=True).to_csv(tmp_path / "runs.csv", index=False)
    model = write_models(tmp_path / "svm", config, *train_models(config)[:2])
    args = ["diagnose", "--measurements", str(tmp_path / "runs.csv"), "--model", str(model), "--no-figures",
            *(a for o in small for a in ("--set", o))]
    outputs = []
    real = severity_cmd.run_outputs

    def keep(*a, **k):
        outputs.append(real(*a, **k))
        return outputs[-1]

    monkeypatch.setattr(severity_cmd, "run_outputs", keep)
    assert CliRunner().invoke(app, [*args, "--out", str(tmp_path / "one")]).exit_code == 0
    monkeypatch.setattr(severity_cmd, "SEVERITY_RUNS", 2)        # 2 + 2 + 2 + 2 and 2 + 2 runs
    result = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "blocks")])
    assert result.exit_code == 0, result.output
    for name in ("severity.csv", "prognosis.csv", "prognosis.md"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "blocks" / name).read_bytes(), name
    sev = pd.read_csv(tmp_path / "one" / "severity.csv")
    assert sev["run"].nunique() == 12 and set(sev["fault"]) == {"S1", "S2", "S3", "S4"}
    assert len(outputs[0].per_run) == 12 and outputs[0].per_run == outputs[1].per_run
    # the pooled coverage is the share of the written rows (each method's reports of the
    # run's true fault) whose interval holds the true severity
    # (a measurement file's prognosis.csv has a row per fault: its three runs, of two lengths)
    prog = pd.read_csv(tmp_path / "one" / "prognosis.csv")
    fault = sev["run"].str.split("_").str[0]
    scored = sev[sev["fault"] == fault]
    inside = (scored["s_lo"] <= scored["true_severity"]) & (scored["true_severity"] <= scored["s_hi"])
    expected = inside.groupby([fault[scored.index], scored["method"], scored["alpha_p"]]).mean()
    got = prog.set_index(["scenario", "method", "alpha_p"])["coverage_pooled"]
    assert len(expected) >= 10 and got.drop(expected.index).isna().all()    # NaN: no report of the true fault (of 16)
    np.testing.assert_allclose(got.loc[expected.index], expected.to_numpy(), rtol=1e-9)   # written with %.10g
