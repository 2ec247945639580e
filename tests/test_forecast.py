"""Forecasts beyond the straight line, before isolation and on real time (issue 25), and the
held fault's severity and RUL in the verdict (issue 24, item 4)."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import Config, load_config
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.prognosis import degradation as dg
from pumpdiag_cli.prognosis.rul import forecast
from pumpdiag_cli.prognosis.severity import estimate_severity, rows_for_faults
from pumpdiag_cli.pump.faults import combined_theta
from pumpdiag_cli.pump.model import measure, operating_state

SMALL = ["svm.train_steps_per_state=100", "scenarios.pairs=[]", "monte_carlo.seeds=2"]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    from pumpdiag_cli.commands.common import train_models, write_models

    folder = tmp_path_factory.mktemp("svm")
    config = load_config(None, SMALL)
    return write_models(folder / "svm", config, *train_models(config)[:2])


def _one_model(name: str, s: float, rate: float, cov: np.ndarray, offset: float = 0.0) -> dg.DegradationRuns:
    """One row and step of a single degradation model with the given moments."""
    one = np.ones((1, 1))
    growth = np.array([[[s, rate]]])
    return dg.DegradationRuns((name,), s * one[None], rate * one[None], cov[None, None, None], growth,
                              cov[None, None], offset, np.ones((1, 1, 1)), 0.0)


def test_linear_rul_is_the_hand_computed_closed_form():
    """s = 0.5 growing 0.01 a step reaches L = 1 in (1 − 0.5)/0.01 = 50 steps; with an
    uncertain rate only (sd 0.002), the 90 % bounds solve 0.5 + (0.01 ∓ 1.645·0.002) t = 1."""
    z = 1.6448536269514722
    cov = np.array([[0.0, 0.0], [0.0, 0.002 ** 2]])
    fc = forecast(np.array([0.5]), np.array([0.01]), cov[None], 1.0, 0.90)
    assert fc.median[0] == pytest.approx(50.0)
    assert fc.lo[0] == pytest.approx(0.5 / (0.01 + z * 0.002))
    assert fc.hi[0] == pytest.approx(0.5 / (0.01 - z * 0.002))
    # the bisection of the mixture's CDF finds the same numbers (an independent route)
    runs = _one_model("linear", 0.5, 0.01, cov)
    mix = dg.mixture_forecast(runs, 1.0, 0.90, 200)
    np.testing.assert_allclose([mix.median[0, 0], mix.lo[0, 0], mix.hi[0, 0]], [fc.median[0], fc.lo[0], fc.hi[0]],
                               rtol=1e-9)


@pytest.mark.parametrize("offset", [0.0, 0.05])
def test_exponential_rul_is_ln_of_the_limit_over_s_divided_by_the_growth_rate(offset):
    """s = 0.2 growing as e^{0.01 t} (with the offset: s + c₀) reaches L = 1 after
    ln((1 + c₀)/(0.2 + c₀))/0.01 steps: 160.94 for c₀ = 0, 143.51 for c₀ = 0.05."""
    cov = np.diag([1e-12, 1e-14])
    runs = _one_model("exponential", 0.2, 0.01, cov, offset)
    expected = math.log((1.0 + offset) / (0.2 + offset)) / 0.01
    assert expected == pytest.approx({0.0: 160.94, 0.05: 143.51}[offset], abs=0.01)
    closed = dg.single_model_forecast(runs, 0, 1.0, 0.90)
    assert closed.median[0, 0] == pytest.approx(expected, rel=1e-9)
    assert dg.mixture_forecast(runs, 1.0, 0.90, 200).median[0, 0] == pytest.approx(expected, rel=1e-6)


def test_a_reached_limit_gives_zero_and_an_unreachable_one_infinity():
    cov = np.diag([1e-6, 1e-8])
    past = dg.mixture_forecast(_one_model("linear", 1.2, 0.01, cov), 1.0, 0.9, 200)
    assert past.median[0, 0] == past.lo[0, 0] == 0.0
    falling = dg.mixture_forecast(_one_model("linear", 0.5, -0.01, cov), 1.0, 0.9, 200)
    assert np.isinf(falling.median[0, 0])


def _model_weights(profile: list[str], fault: str = "S1", seeds: int = 4, fraction: float = 0.5):
    config = load_config(None, ["prognosis.models=[linear,exponential]", *profile])
    scenario = single_fault(config, fault)
    y, base, delta = rows_for_faults(config, simulate(config, scenario, range(seeds)), (fault,))
    run = dg.estimate_models(config, y, base, delta)
    k = config.schedule.normal_steps + int(fraction * config.schedule.ramp_steps) - 1
    return config, run, k, scenario


def test_the_weights_favour_the_exponential_model_on_an_exponential_ramp_and_the_linear_on_a_linear_one():
    _, run, k, _ = _model_weights(["schedule.profile={kind: exponential, rate: 3}"])
    w = run.models.weights[:, k]
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert np.median(w[:, 1]) > 0.5          # exponential, at half the ramp
    _, run, k, _ = _model_weights([])
    assert np.median(run.models.weights[:, k, 1]) < 0.2


def test_the_weighted_forecast_beats_the_straight_line_on_an_exponential_ramp():
    """At half an exponential ramp (rate 3) the straight line forecasts far too late;
    the weighted models' median RUL is closer to the truth on every seed."""
    config, run, k, scenario = _model_weights(["schedule.profile={kind: exponential, rate: 3}"], "S2")
    eol = config.schedule.normal_steps + int(np.argmax(scenario.ramp[config.schedule.normal_steps:] >= 1 - 1e-12))
    true = eol - k
    mix = dg.mixture_forecast(run.models, 1.0, 0.9, config.schedule.ramp_steps).median[:, k]
    line = forecast(run.models.s[0], run.models.rate[0], run.models.cov[0], 1.0, 0.9).median[:, k]
    assert np.all(np.abs(mix - true) < np.abs(line - true))


def _recording(config: Config, times: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """S1 growing linearly from 10 s to 30 s, measured at ``times`` (seeds, steps), 1 % noise."""
    s = np.clip((times - 10.0) / 20.0, 0.0, 1.0)
    y = measure(operating_state(config.pump), s[..., None] * combined_theta(config, ("S1",)), config.pump)
    return y * (1.0 + 0.01 * noise)


def test_jittered_time_stamps_give_the_regular_recordings_rul_in_seconds():
    """The same wear recorded at 0.1 s steps, and at jittered steps (±30 %) sampled half as
    often while the wear starts (samples 100–199): at t = 20 s (half the ramp) the median
    RUL in seconds is within 5 % of the regular recording's with the time column; counted in
    steps (the time ignored) it is about half of it."""
    from pumpdiag_cli.filters.timestep import relative_dt

    config = Config()
    seeds, steps = 20, 400
    rng = np.random.default_rng(np.random.SeedSequence(25))
    noise = rng.standard_normal((seeds, steps, 5))
    regular = np.broadcast_to(0.1 * np.arange(steps), (seeds, steps))
    burst = (np.arange(steps) >= 100) & (np.arange(steps) < 200)      # 100 samples at half the rate
    dts = 0.1 * rng.uniform(0.7, 1.3, (seeds, steps)) * np.where(burst, 2.0, 1.0)
    jittered = np.cumsum(dts, axis=1) - dts[:, :1]
    base, delta = np.zeros((seeds, 4)), np.tile(combined_theta(config, ("S1",)), (seeds, 1))
    rows = np.arange(seeds)

    def rul_seconds(times: np.ndarray, use_time: bool) -> float:
        dt, nominal = relative_dt(times)
        run = estimate_severity(config, _recording(config, times, noise), base, delta, dt=dt if use_time else None)
        k = np.argmin(np.abs(times - 20.0), axis=1)
        return float(np.median(forecast(run.s, run.rate, run.cov, 1.0, 0.9).median[rows, k] * nominal))

    reference = rul_seconds(regular, True)
    assert reference == pytest.approx(10.0, rel=0.1)
    assert rul_seconds(jittered, True) == pytest.approx(reference, rel=0.05)
    assert abs(rul_seconds(jittered, False) / reference - 1) > 0.05       # steps alone get it wrong


def test_regular_sampling_and_no_time_column_run_the_same_step_filter():
    """Δt = 1 everywhere (a regular time column) gives the step filter's numbers bit for
    bit, and the default prognosis.models is today's estimator itself."""
    config = Config()
    y, base, delta = rows_for_faults(config, simulate(config, single_fault(config, "S3"), [0, 1]), ("S3",))
    steps = estimate_severity(config, y, base, delta, compiled=False)
    timed = estimate_severity(config, y, base, delta, compiled=False, dt=np.ones(y.shape[:2]) + 1e-12)
    for a, b in zip(steps[:4], timed[:4]):
        np.testing.assert_array_equal(a, b)
    assert dg.estimator(config) is estimate_severity


def _measured_file(tmp_path, fault: str = "S2", seed: int = 3, period: float | None = None):
    config = Config()
    scenario = single_fault(config, fault)
    y = simulate(config, scenario, [seed])[0]
    frame = pd.DataFrame(y, columns=["N", "M", "p_i", "p_o", "q"])
    if period is not None:
        frame.insert(0, "time", period * np.arange(len(y)))
    frame["true_state"] = scenario.true_state
    frame["ramp"] = scenario.ramp
    path = tmp_path / f"{fault}.csv"
    frame.to_csv(path, index=False)
    return path


def _diagnose(model_file, path, out, *sets: str):
    extra = [a for o in (*SMALL, *sets) for a in ("--set", o)]
    result = CliRunner().invoke(app, ["diagnose", "--measurements", str(path), "--out", str(out), "--model",
                                      str(model_file), "--no-figures", *extra])
    assert result.exit_code == 0, result.output
    return result


def test_the_verdict_gives_the_held_faults_severity_and_rul(model_file, tmp_path):
    """summary.json's verdicts carry severity {state, estimate, lo, hi, rate} and rul {steps,
    lo, hi, time, limit, limit_reached_step}; past the limit the RUL is 0 with the step
    ŝ reached it, never ∞; the line says so in short and names the catalogued limit;
    severity.csv says which fault each row is for and whether it is the held one."""
    result = _diagnose(model_file, _measured_file(tmp_path, period=0.5), tmp_path / "a")
    text = (tmp_path / "a" / "summary.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    method = json.loads(text)["runs"][0]["methods"][0]
    sev, rul = method["severity"], method["rul"]
    assert method["isolated"] == sev["state"] == "S2"
    assert sev["lo"] <= sev["estimate"] <= sev["hi"] and sev["lo"] <= 1.0 <= sev["hi"]
    table = pd.read_csv(tmp_path / "a" / "severity.csv")
    mine = table[(table["method"] == method["method"]) & (table["fault"] == "S2")]
    reached = int(mine.loc[mine["s_hat"] >= 1.0, "step"].min())
    assert rul == {"steps": 0.0, "lo": 0.0, "hi": 0.0, "time": 0.0, "limit": 1.0, "limit_reached_step": reached,
                   "limit_source": rul["limit_source"]}
    assert "prognosis.limit" in rul["limit_source"] and "catalogued" in rul["limit_source"]
    line = [x for x in result.output.splitlines() if x.startswith("measurements:")][0]
    assert "S2 severity" in line and "RUL 0 (limit reached at step " in line and "set prognosis.limit" in line
    assert table["held"].dtype == bool
    last = table.sort_values("step").groupby("method").tail(1)
    assert last["held"].all()
    assert set(table.loc[~table["held"], "fault"]).isdisjoint(set(last["fault"]))
    # a limit of the user's own: the RUL counts to it and the note goes
    _diagnose(model_file, _measured_file(tmp_path, period=0.5), tmp_path / "b", "prognosis.limit.severity=3.0")
    method = json.loads((tmp_path / "b" / "summary.json").read_text())["runs"][0]["methods"][0]
    assert method["rul"]["limit"] == 3.0 and method["rul"]["limit_reached_step"] is None
    assert method["rul"]["limit_source"] == "prognosis.limit"


def test_a_forecast_exists_from_detection_on(model_file, tmp_path):
    """With prognosis.from_detection, every step from each method's first alarm after onset
    until the true end of life has a forecast (the candidates' mixture before isolation), and
    severity.csv marks the candidates' rows and their weights (summing to one)."""
    _diagnose(model_file, _measured_file(tmp_path, "S1", 4), tmp_path / "a", "prognosis.from_detection=true")
    table = pd.read_csv(tmp_path / "a" / "severity.csv")
    cand = table[table["candidate"]]
    assert len(cand) and set(cand["fault"]) >= {"any"}
    weights = cand[cand["fault"] != "any"].groupby(["method", "alpha_p", "step"])["weight"].sum()
    np.testing.assert_allclose(weights, 1.0)
    prognosis = pd.read_csv(tmp_path / "a" / "prognosis.csv")
    online = prognosis[prognosis["method"] != "known fault"]
    assert (online["forecast_share_median"] == 1.0).all()
    isolated = table[~table["candidate"]]
    assert table["step"].groupby(table["method"]).min().le(isolated["step"].groupby(isolated["method"]).min()).all()
    # the option adds rows and columns; today's rows (the option off) are unchanged
    _diagnose(model_file, _measured_file(tmp_path, "S1", 4), tmp_path / "b")
    today = pd.read_csv(tmp_path / "b" / "severity.csv")
    pd.testing.assert_frame_equal(isolated.drop(columns=["candidate", "weight", "rul_earliest", "filter_weight"]).reset_index(drop=True),
                                  today)


def test_the_summary_with_severity_is_the_nested_document():
    """summary.json with the held fault's severity and RUL equals json.dumps of the nested document."""
    from pumpdiag_cli.commands.run_tables import json_number, summary_json
    from pumpdiag_cli.report.held_severity import fragment

    frame = pd.DataFrame({"run": ["a", "a", "b"], "method": ["MM", "SVM", "MM"], "alpha_p": [1.0, 0.0, 1.0],
                          "label": ["MM", "SVM", "MM"], "isolated": ["S1", "", "S3"], "final_p": [0.9, 0.5, 0.97]})
    config = Config()
    estimate = {"s_hat": 0.5, "s_lo": 0.4, "s_hi": 0.6, "s_rate": 0.01, "rul_steps": 50.0, "rul_lo": 30.0,
                "rul_hi": math.inf, "rul_time": 25.0, "limit": 1.0, "limit_reached_step": None}
    held = [fragment(config, estimate, "S1"), fragment(config, None, ""), fragment(config, estimate, "S3")]
    assert held[0]["rul"]["hi"] is None and held[1] == {"severity": None, "rul": None}
    frame = frame.assign(severity=[h["severity"] for h in held], rul=[h["rul"] for h in held])
    text = summary_json(config, frame, None)
    doc = json.loads(text)
    records = frame.to_dict("records")
    runs = [{"run": "a", "methods": [{k: v for k, v in r.items() if k != "run"} for r in records[:2]]},
            {"run": "b", "methods": [{k: v for k, v in records[2].items() if k != "run"}]}]
    assert doc["runs"] == runs
    assert text == json.dumps({**{k: v for k, v in doc.items() if k != "runs"}, "runs": runs}, indent=1,
                              ensure_ascii=False, default=json_number) + "\n"


@pytest.mark.parametrize("how", ["noise", "gains", "none"])
def test_calibrate_carries_its_uncertainty_into_the_severity_filters_r(how):
    """calibrate's 90 % intervals reach the severity filter's R: with ``noise`` (the default)
    R uses σ̂'s upper bound, with ``gains`` the gains' sd on q and p_o beside σ̂, with
    ``none`` σ̂ alone; the diagnosis filters' R is 5 × σ̂ in every case."""
    from pumpdiag_cli.experiments.calibration import calibrate
    from pumpdiag_cli.experiments.simulate import healthy
    from pumpdiag_cli.prognosis.severity import severity_tuning

    base = load_config(None, [f"calibration.carry_uncertainty={how}", "plant.relative_sigma=0.015"])
    cal = calibrate(base, simulate(base, healthy(400), [0])[0])
    sigma = np.array([s.value for s in cal.sigma])
    hi = np.array([s.hi for s in cal.sigma])
    r_sigma = severity_tuning(cal.config).sigma
    np.testing.assert_allclose(cal.config.filter.measurement_noise_relative, 5 * sigma, rtol=1e-6)
    if how == "noise":
        np.testing.assert_allclose(r_sigma, hi, rtol=1e-3)
        assert np.all(r_sigma > sigma * 1.01)
    elif how == "gains":
        u = np.asarray(cal.config.prognosis.model_uncertainty)
        assert np.all(u[:3] == 0) and np.all(u[3:] > 0)
        half_q = (cal.flow_gain.hi - cal.flow_gain.value) / cal.flow_gain.value
        assert 0.3 * half_q < u[4] < half_q            # an sd: the 90 % half-width over its quantile
        np.testing.assert_allclose(r_sigma, np.sqrt(sigma ** 2 + u ** 2), rtol=1e-6)
    else:
        assert cal.config.prognosis.model_uncertainty is None
        np.testing.assert_allclose(r_sigma, sigma, rtol=1e-6)


def _two_candidates(loglik_isolated: float) -> tuple:
    """One seed, two faults, one method, 8 steps: alarm from step 1, fault 1 isolated from
    step 3; fault 0's filter heads for its limit in 40 steps, fault 1's in 4; per step,
    fault 0's filter has log-likelihood 0 and fault 1's ``loglik_isolated``."""
    from pumpdiag_cli.commands.candidates import windows
    from pumpdiag_cli.prognosis.severity_state import SeverityRun

    steps = 8
    s = np.array([np.full(steps, 0.6), np.full(steps, 0.6)])
    rate = np.array([np.full(steps, 0.01), np.full(steps, 0.1)])
    cov = np.broadcast_to(np.diag([1e-4, 1e-8]), (2, steps, 2, 2)).copy()
    loglik = np.array([np.zeros(steps), np.full(steps, loglik_isolated)])
    run = SeverityRun(s, rate, cov, np.ones((2, steps, 1)), np.zeros((2, 5)), 0, loglik)
    p = np.zeros((1, steps, 3))
    p[:, 0, 0] = 1.0
    p[:, 1:, 2] = 0.9          # the method's probabilities: fault 1 (state 2) from the first alarm
    p[:, 1:, 1] = 0.1 - 1e-3
    p[:, 1:, 0] = 1e-3
    current = np.where(np.arange(steps) >= 3, 1, -1)[None, None]
    return run, windows(Config(), [p], current)


@pytest.mark.parametrize("confirm", [0.1, 0.0])
def test_candidates_go_on_after_an_isolation_their_own_filters_contradict(confirm):
    """prognosis.confirm_weight: when the isolated fault's own severity filter explains the
    data far worse than another candidate's, the forecast from detection on stays the
    candidates' mixture after isolation (and is the other candidate's RUL); with 0, or when
    the isolated fault's filter explains the data as well, it ends at isolation."""
    from pumpdiag_cli.commands.candidates import candidates

    config = load_config(None, ["prognosis.from_detection=true", f"prognosis.confirm_weight={confirm}"])
    limits = np.ones(2)
    run, wins = _two_candidates(-5.0)
    c = candidates(config, run, np.arange(2), 2, limits, *wins)
    window = c.window[0, 0]
    assert window[1:3].all() and not window[0]
    if confirm:
        assert window[3:].all()
        np.testing.assert_allclose(c.mix.median[0, 0, 3:], 40.0, rtol=1e-3)   # fault 0's (0.4 / 0.01)
        np.testing.assert_allclose(np.nansum(c.weight[0, 0, 3:], axis=-1), 1.0)
    else:
        assert not window[3:].any()
    run, wins = _two_candidates(0.0)   # fault 1's filter as good as fault 0's: confirmed
    c = candidates(config, run, np.arange(2), 2, limits, *wins)
    assert not c.window[0, 0, 3:].any()


def test_the_exponential_model_follows_a_fault_that_starts_after_healthy_noise():
    """λ ≥ 0 (wear does not heal): without the constraint, noise in the healthy steps drove
    λ̂ below zero on some seeds, s + c₀ decayed to ~0 and ŝ stayed near −c₀ while the fault
    grew (S4, exponential ramp: 0.12–0.18 below the truth at half the ramp on two of these
    seeds); with it ŝ is within 0.1 of the truth on every seed."""
    config = load_config(None, ["schedule.profile={kind: exponential, rate: 3}"])
    scenario = single_fault(config, "S4")
    y, base, delta = rows_for_faults(config, simulate(config, scenario, range(12)), ("S4",))
    growth, _, _, _ = dg.estimate_exponential(config, y, base, delta)
    k = config.schedule.normal_steps + config.schedule.ramp_steps // 2 - 1
    assert np.nanmin(growth[..., 1]) >= 0.0
    assert np.all(np.abs(growth[:, k, 0] - scenario.ramp[k]) < 0.1)


def test_wilson_hilferty_gamma_tail_is_within_its_stated_error_of_the_exact_one():
    from scipy.special import gammaincc

    k = np.geomspace(1.0, 1e4, 120)[:, None]
    x = k * np.linspace(0.01, 3.0, 200)[None]
    err = np.abs(dg.gamma_sf(k, x) - gammaincc(k, x))
    assert err.max() < 0.013 and err[k[:, 0] >= 3].max() < 0.003
    assert np.all(dg.gamma_sf(np.full(3, 5.0), np.array([-1.0, 0.0, -0.5])) == 1.0)


@pytest.mark.parametrize("cv", [1.0, 2.0])
def test_the_random_walks_first_passage_is_a_monte_carlo_of_the_same_gamma_process(cv):
    """The random walk's closed-form first passage (its (s, ṡ) uncertainty folded in)
    against 4000 simulated paths of the gamma process: (s₀, ṡ) drawn from the posterior,
    increments Gamma(1/cv², ṡ cv²) per step, the first step at which s reaches the limit."""
    mean = np.array([0.5, 0.005])
    sd = np.array([0.02, 0.0008])
    cov = np.outer(sd, sd) * np.array([[1.0, 0.3], [0.3, 1.0]])
    rng = np.random.default_rng(np.random.SeedSequence([25, int(cv * 10)]))
    start = rng.multivariate_normal(mean, cov, size=4000)
    scale = np.maximum(start[:, 1], 1e-300)[:, None] * cv * cv
    paths = start[:, :1] + np.cumsum(rng.gamma(1.0 / cv ** 2, scale, size=(4000, 200)), axis=1)
    hit = np.where((paths >= 1.0).any(axis=1), np.argmax(paths >= 1.0, axis=1) + 1, np.inf)
    cdf = dg.walk_first_passage(np.float64(mean[0]), np.float64(mean[1]), cov, np.float64(1.0), cv)
    for t in (60, 80, 100, 120, 140, 180):
        assert abs(float(cdf(np.float64(t))) - np.mean(hit <= t)) < 0.025, t
    # a falling or flat rate never reaches the limit; a limit already passed is reached at once
    never = dg.walk_first_passage(np.float64(0.5), np.float64(-0.01), np.diag([1e-6, 1e-12]), np.float64(1.0), cv)
    assert float(never(np.float64(1e4))) == 0.0
    done = dg.walk_first_passage(np.float64(1.2), np.float64(0.005), np.diag([1e-6, 1e-10]), np.float64(1.0), cv)
    assert float(done(np.float64(0.0))) == pytest.approx(1.0)


def test_the_exponential_models_rul_cdf_is_a_monte_carlo_of_its_posterior_with_lambda_barely_known():
    """The exponential model's RUL CDF (the closed form in (ln(s + c₀), λ)) against 5000
    draws of (s, λ) from its Gaussian posterior, each grown as (s + c₀) e^{λt} − c₀ to the
    limit: with λ barely identified (sd 40 % of its mean) the forecast is the draws' wide
    spread, not a confident point; P(never) is P(λ ≤ 0)."""
    from scipy.special import ndtr

    c0, limit = 0.05, 1.0
    mean = np.array([0.3, 0.01])
    sd = np.array([0.03, 0.004])
    cov = np.outer(sd, sd) * np.array([[1.0, 0.3], [0.3, 1.0]])
    runs = _one_model("exponential", *mean, cov, c0)
    rng = np.random.default_rng(np.random.SeedSequence([25, 3]))
    s, lam = rng.multivariate_normal(mean, cov, size=5000).T
    with np.errstate(divide="ignore", invalid="ignore"):
        hit = np.where(lam > 0, np.log((limit + c0) / (s + c0)) / lam, np.inf)
    for t in (40, 60, 90, 120, 180, 300, 600):
        closed = float(dg.model_cdf(runs, np.full((1, 1), float(t)), np.ones((1, 1)))[0, 0, 0])
        assert abs(closed - np.mean(hit <= t)) < 0.02, t
    assert float(dg.model_cdf(runs, np.full((1, 1), 1e9), np.ones((1, 1)))[0, 0, 0]) == pytest.approx(
        float(ndtr(mean[1] / sd[1])), abs=1e-6)
    fc = dg.mixture_forecast(runs, limit, 0.90, 200)
    lo, med = np.quantile(hit, [0.05, 0.5])
    assert fc.median[0, 0] == pytest.approx(med, rel=0.03)
    assert fc.lo[0, 0] == pytest.approx(lo, rel=0.05)
    assert np.quantile(hit, 0.95) > 3 * med and fc.hi[0, 0] > 3 * fc.median[0, 0]   # the wide upper tail
