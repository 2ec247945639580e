"""The random-walk profile draws one severity path per (scenario, seed index): different
seeds wear differently, a seed's path does not depend on how the seeds are chunked, each
path is the gamma process scaled to reach 1 at the ramp's end (its closed-form mean and
variance), and everything scored against the truth reads each seed's own path."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import load_config
from pumpdiag_cli.experiments.simulate import (
    relative_noise,
    scenario_by_name,
    simulate,
    single_fault,
    two_faults,
)
from pumpdiag_cli.prognosis.rul import Forecast, prognosis_metrics
from pumpdiag_cli.pump.faults import theta_of
from pumpdiag_cli.pump.model import measure, operating_state

runner = CliRunner()
WALK = ["schedule.profile.kind=random_walk"]


def test_two_seeds_of_a_random_walk_wear_differently_and_a_seed_wears_the_same_in_any_chunk():
    config = load_config(None, WALK)
    scenario = single_fault(config, "S2")
    assert scenario.per_seed and scenario.ramp is None
    whole = scenario.ramps(range(6))
    assert whole.shape == (6, scenario.steps)
    ramp = slice(100, 300)
    assert not np.allclose(whole[0, ramp], whole[1, ramp], atol=0.02)          # a path of its own per seed
    assert np.array_equal(single_fault(config, "S2").ramps([4, 1])[0], whole[4])   # any chunk, any order
    assert not np.array_equal(single_fault(config, "S3").ramps([4])[0], whole[4])  # keyed by the scenario
    # the measurements follow the same path: a chunk of seeds measures what the whole run measured
    y = simulate(config, scenario, range(6))
    assert np.array_equal(simulate(config, scenario, [5, 2]), y[[5, 2]])


def test_a_pairs_paths_are_per_seed_too_and_the_first_is_held_while_the_second_grows():
    config = load_config(None, WALK)
    pair = two_faults(config, "S1", "S2")
    r1, r2 = pair.severities(range(3))
    k1 = pair.onsets[1]
    assert r1.shape == r2.shape == (3, pair.steps)
    assert not np.array_equal(r1[0], r1[1]) and not np.array_equal(r2[0], r2[1])
    assert np.all(r1[:, k1:] == 1.0) and np.all(r2[:, :k1] == 0.0) and np.allclose(r2[:, -1], 1.0)
    assert np.array_equal(pair.ramps(range(3))[:, k1:], r2[:, k1:])


@pytest.mark.parametrize("shape", [1.0, 4.0])
def test_each_path_is_the_gamma_process_scaled_to_one_its_mean_and_variance_in_closed_form(shape):
    """Gamma increments of shape a divided by their sum: s(k) ~ Beta(k a, (T − k) a), mean
    k/T and variance (k/T)(1 − k/T)/(T a + 1); each step's increment has mean 1/T."""
    config = load_config(None, [f"schedule.profile={{kind: random_walk, shape: {shape}}}"])
    n, onset, t = 3000, config.schedule.normal_steps, config.schedule.ramp_steps
    paths = single_fault(config, "S1").ramps(range(n))[:, onset:onset + t]
    assert np.all(np.diff(paths, axis=1) >= 0) and np.allclose(paths[:, -1], 1.0)   # monotone, reaches 1
    for k in (20, 100, 170):
        u = k / t
        mean, var = u, u * (1 - u) / (t * shape + 1)
        s = paths[:, k - 1]
        assert abs(s.mean() - mean) < 4 * np.sqrt(var / n), k
        assert s.var(ddof=1) == pytest.approx(var, rel=0.12), k
    inc = np.diff(paths, axis=1)
    assert inc.mean() == pytest.approx(1 / t, rel=0.01)
    v_inc = (1 / t) * (1 - 1 / t) / (t * shape + 1)
    assert inc[:, 50].var(ddof=1) == pytest.approx(v_inc, rel=0.15)


def test_the_simulated_table_tables_each_seeds_own_path_and_the_measurements_are_made_from_it(tmp_path):
    config = load_config(None, WALK)
    result = runner.invoke(app, ["simulate", "--set", WALK[0], "--fault", "S3", "--seeds", "3",
                                 "--out", str(tmp_path / "sim")])
    assert result.exit_code == 0, result.output
    frame = pd.read_csv(tmp_path / "sim" / "measurements.csv")
    ramp = frame.pivot(index="seed", columns="step", values="ramp").to_numpy()
    assert not np.allclose(ramp[0], ramp[1], atol=0.02)
    # an independent rebuild from the ramp column: y = g(x₀, r(k) Δθ_S3) (1 + σ ε) with the keyed noise
    eps = relative_noise(config.monte_carlo.base_seed, "S3", range(3), (ramp.shape[1], 5))
    theta = ramp[..., None] * theta_of(config.faults["S3"].change)
    expected = measure(operating_state(config.pump), theta, config.pump) * (1 + config.noise.relative_sigma * eps)
    y = np.stack([frame[frame.seed == s][["N", "M", "p_i", "p_o", "q"]].to_numpy() for s in range(3)])
    assert np.allclose(y, expected, rtol=1e-6)


def test_prognosis_metrics_score_each_row_against_its_own_path_as_one_row_at_a_time_would():
    """Per-row true severities (a limit reached at a different step on each path) give each
    row the metrics the one-path scoring gives it alone."""
    config = load_config(None, WALK)
    scenario = scenario_by_name(config, "S1")
    truth = scenario.ramps(range(4))
    steps, onset, t = scenario.steps, scenario.onsets[0], scenario.ramp_steps
    limit = 0.7
    rng = np.random.default_rng(7)
    s = np.clip(truth + 0.03 * rng.standard_normal(truth.shape), 0, None)
    est = {"s": s, "s_lo": s - 0.05, "s_hi": s + 0.05, "rate": np.full(truth.shape, 1.0 / t)}
    cov = np.broadcast_to(np.diag([1e-3, 1e-6]), (*truth.shape, 2, 2))
    med = np.maximum((limit - s) * t, 0) * (1 + 0.1 * rng.standard_normal(truth.shape))
    fc = Forecast(med, med * 0.8, med * 1.2)
    valid = np.broadcast_to(np.arange(steps) >= onset + 20, truth.shape)
    together = prognosis_metrics(config, est, fc, cov, valid, truth, onset, t, limit)
    eols = [int(np.argmax(truth[i] >= limit - 1e-12)) for i in range(4)]
    assert len(set(eols)) > 1                                  # the paths reach the limit at different steps
    for i in range(4):
        alone = prognosis_metrics(config, {k: v[i:i + 1] for k, v in est.items()},
                                  Forecast(*(a[i:i + 1] for a in fc)), cov[i:i + 1], valid[i:i + 1], truth[i],
                                  onset, t, limit)
        for key, value in alone.items():
            np.testing.assert_array_equal(together[key][i:i + 1], value, err_msg=key)


def test_diagnose_scores_a_random_walk_against_each_seeds_own_path(tmp_path):
    """severity.csv's true severity of a seed is that seed's path, not another seed's."""
    out = tmp_path / "run"
    result = runner.invoke(app, ["diagnose", "--set", WALK[0], "--set", "svm.train_steps_per_state=100",
                                 "--set", "scenarios.single=[S2]", "--set", "monte_carlo.seeds=2",
                                 "--no-figures", "--out", str(out)])
    assert result.exit_code == 0, result.output
    config = load_config(None, WALK)
    paths = single_fault(config, "S2").ramps(range(2))
    sev = pd.read_csv(out / "severity.csv")
    sev = sev[sev["true_severity"].notna()]
    assert set(sev["seed"]) == {0, 1}
    for seed, part in sev.groupby("seed"):
        np.testing.assert_allclose(part["true_severity"], paths[seed][part["step"]], atol=1e-9)
    assert (out / "prognosis.csv").exists()


def test_a_random_walk_sweep_is_the_same_bytes_in_any_chunking_and_at_any_worker_count(tmp_path):
    def sweep(out, chunk, jobs):
        result = runner.invoke(app, ["sweep-alpha", "--set", WALK[0], "--set", "svm.train_steps_per_state=100",
                                     "--set", f"sweep.chunk_seeds={chunk}", "--fault", "S2", "--seeds", "4",
                                     "--alphas", "0.98,1", "--no-figures", "--jobs", str(jobs), "--out", str(out)])
        assert result.exit_code == 0, result.output
        return (out / "sweep.csv").read_bytes()

    serial = sweep(tmp_path / "a", 1, 1)
    assert sweep(tmp_path / "b", 1, 2) == serial
    # one chunk of all four seeds: the same rows (a chunk's rows are α-major, so in another order)
    sweep(tmp_path / "c", 4, 1)
    key = ["alpha_p", "seed"]
    a, c = (pd.read_csv(tmp_path / d / "sweep.csv").sort_values(key, ignore_index=True) for d in "ac")
    pd.testing.assert_frame_equal(a, c)
    assert a["seed"].nunique() == 4
