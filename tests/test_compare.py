"""`compare` and its detectors: textbook checks (χ² level, Siegmund's CUSUM ARL₀, the IMM's
limit), streaming equals one pass, the GLR against a direct sum, the matched-ARL₀ reading,
and the command's files, byte-identical at --jobs 1 and 2."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import load_config
from pumpdiag_cli.diagnosis import detectors as det
from pumpdiag_cli.diagnosis.probability import mm_recursion
from pumpdiag_cli.experiments import comparison
from pumpdiag_cli.experiments.pipeline import single_model_set
from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.fastbank import run_fast_bank
from pumpdiag_cli.pump.model import measurement_model
from pumpdiag_cli.report import comparison_table

runner = CliRunner()


def test_chi2_false_alarm_rate_is_its_nominal_level_when_r_is_the_data_noise():
    # Filters whose R is the data's 1 % (and Q ≈ 0, the true state is constant): their
    # whitened innovations are N(0, I), so the windowed NIS exceeds its χ²_{5w} quantile on
    # a share `level` of healthy steps.
    config = load_config(None, ["filter.measurement_noise_relative=[0.01, 0.01, 0.01, 0.01, 0.01]",
                                "filter.process_noise_relative=[1e-7, 1e-7, 1e-7]",
                                "compare.methods=[chi2]", "compare.innovation_scale=1",
                                "compare.chi2_window=4", "compare.chi2_levels=[0.001, 0.01, 0.05]",
                                "compare.healthy_steps=1500", "compare.block_steps=500"])
    runs = comparison.healthy_chunk(config, None, list(range(200)))
    summary = comparison_table.healthy_summary(runs)
    for r in summary.itertuples():
        assert r.false_alarms_per_1000_lo <= 1000 * r.threshold <= r.false_alarms_per_1000_hi, r
        assert abs(r.false_alarms_per_1000 / (1000 * r.threshold) - 1) < 0.1


def test_cusum_arl0_agrees_with_siegmund_for_gaussian_increments():
    rng = np.random.default_rng(7)
    h = np.array([3.0, 5.0])
    drift = 0.5
    seeds, steps, block = 400, 20_000, 5_000
    alarms = np.zeros((seeds, len(h)))
    g = None
    for _ in range(steps // block):
        x = rng.standard_normal((seeds, block, 1))
        a, g = det.cusum(x, drift, h, g)
        alarms += a.sum(axis=-1)
    arl = seeds * steps / alarms.sum(axis=0)
    for value, threshold in zip(arl, h):
        reference = det.siegmund_arl(-drift, 1.0, threshold)   # ≈ 118.6 and 938.3
        assert abs(value / reference - 1) < 0.10, (threshold, value, reference)


def _bank_of(config, scenario="S1", seeds=12):
    ms = single_model_set(config)
    y = simulate(config, scenario_by_name(config, scenario), list(range(seeds)))
    return run_fast_bank(y, measurement_model(ms.thetas, config.pump), filter_tuning(config), innovations=True)


def test_imm_without_switching_or_floor_is_the_mm_without_floor_and_converges_to_it():
    loglik = _bank_of(load_config()).loglik
    reference = mm_recursion(loglik, 0.0).p_fused[:, 0]
    m = loglik.shape[-1]
    onset = load_config().schedule.normal_steps
    diffs = []
    for s in (0.0, 1e-12, 1e-9, 1e-6):
        rows = det.RecursionRows(np.array([1.0]), np.array([s]), np.array([0.0]), np.array([False]))
        p, _ = det.run_recursions(loglik, np.full_like(loglik, 1 / m), rows)
        diffs.append(np.abs(p[0] - reference)[:, :onset].max())
        if s == 0.0:
            assert np.abs(p[0] - reference).max() <= 1e-15      # the whole run
    # Before onset the difference is O(s) (each step moves at most s of the mass) …
    for s, d in zip((1e-12, 1e-9, 1e-6), diffs[1:]):
        assert d <= s
    # … but not after it: the MM without a floor holds S0 once the faults' probabilities
    # underflow, while any s > 0 lets them recover (what the IMM prior is for).


def test_streamed_mm_and_svm_mm_rows_are_the_papers_recursion():
    config = load_config()
    loglik = _bank_of(config).loglik
    rng = np.random.default_rng(3)
    p_svm = rng.dirichlet(np.ones(5), size=loglik.shape[:2])
    alphas = np.array([1.0, 0.98, 0.95])
    reference = mm_recursion(loglik, 0.01, p_svm, alphas).p_fused            # (seeds, A, steps, m)
    rows = det.RecursionRows(alphas, np.zeros(3), np.full(3, 0.01), np.zeros(3, bool))
    one, _ = det.run_recursions(loglik, p_svm, rows)
    first, carry = det.run_recursions(loglik[:, :150], p_svm[:, :150], rows)
    second, _ = det.run_recursions(loglik[:, 150:], p_svm[:, 150:], rows, carry)
    np.testing.assert_allclose(np.moveaxis(one, 0, 1), reference, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(np.concatenate([first, second], axis=2), one)


def test_log_linear_fusion_is_the_normalised_geometric_mean():
    rng = np.random.default_rng(5)
    loglik = rng.normal(size=(3, 1, 4))
    p_svm = rng.dirichlet(np.ones(4), size=(3, 1))
    rows = det.RecursionRows(np.array([0.7]), np.zeros(1), np.zeros(1), np.array([True]))
    start = rng.dirichlet(np.ones(4), size=(1, 3))
    p, _ = det.run_recursions(loglik, p_svm, rows, start)
    post = start[0] * np.exp(loglik[:, 0])
    post /= post.sum(-1, keepdims=True)
    expected = post**0.7 * p_svm[:, 0] ** 0.3
    np.testing.assert_allclose(p[0, :, 0], expected / expected.sum(-1, keepdims=True), rtol=1e-13)


def test_glr_and_windows_equal_direct_sums_and_stream_in_blocks():
    rng = np.random.default_rng(11)
    z = rng.standard_normal((3, 60, 5))
    lags = np.array([1, 3, 7, 20])
    both, _ = det.glr(z, lags)
    mean, ramp = both["mean"], both["ramp"]
    k, seed = 45, 1
    direct_mean = max(np.sum(z[seed, k - n + 1:k + 1].sum(0) ** 2) / n for n in lags)
    direct_ramp = max(np.sum((np.arange(1, n + 1)[:, None] * z[seed, k - n + 1:k + 1]).sum(0) ** 2)
                      / np.sum(np.arange(1, n + 1) ** 2) for n in lags)
    assert mean[seed, k] == pytest.approx(direct_mean, rel=1e-10)
    assert ramp[seed, k] == pytest.approx(direct_ramp, rel=1e-10)
    a, tail = det.glr(z[:, :25], lags)
    b, _ = det.glr(z[:, 25:], lags, tail=tail)
    only_ramp, _ = det.glr(z, lags, ["ramp"])
    np.testing.assert_array_equal(only_ramp["ramp"], ramp)
    for kind, whole in (("mean", mean), ("ramp", ramp)):
        np.testing.assert_allclose(np.concatenate([a[kind], b[kind]], axis=1), whole, rtol=1e-11, atol=1e-11)
    x = det.nis(z)
    w, _ = det.window_sum(x, 4)
    a, tail = det.window_sum(x[:, :30], 4)
    b, _ = det.window_sum(x[:, 30:], 4, tail)
    assert w[2, 40] == pytest.approx(x[2, 37:41].sum())
    np.testing.assert_allclose(np.concatenate([a, b], axis=1), w, rtol=1e-12)


def test_matched_arl0_interpolates_in_log_arl0_and_names_the_faster_method():
    rows = []
    for method, delays in (("A", (10.0, 30.0)), ("B", (20.0, 40.0))):
        for threshold, arl, delay in zip((1.0, 2.0), (100.0, 10_000.0), delays):
            rows.append({"scenario": "S1", "method": method, "threshold": threshold, "arl0": arl, "arl0_lo": arl,
                         "delay_mean": delay, "missed": 0.0, "isolation_delay_mean": 50.0})
    summary = pd.DataFrame(rows)
    value, how = comparison_table.at_arl0(summary[summary["method"] == "A"], 1_000.0)
    assert how == "interpolated" and value == pytest.approx(20.0)
    m = comparison_table.matched(summary, [1_000.0, 100_000.0])
    assert set(m[m["arl0"] == 100_000.0]["how"]) == {"unreached"}
    best = m[m["arl0"] == 1_000.0].sort_values("delay_mean").iloc[0]
    assert best["method"] == "A" and best["delay_mean"] == pytest.approx(20.0)


FAST = ["--set", "svm.train_steps_per_state=100", "--set", "compare.healthy_steps=400",
        "--set", "compare.block_steps=150", "--set", "compare.chunk_seeds=2", "--set", "compare.healthy_chunk_seeds=2",
        "--set", "compare.probability_thresholds={MM: [0.5, 0.95, 0.959], SVM: [0.01, 0.5, 0.9], SVM-MM: [0.9, 0.95, 0.955], "
                 "IMM: [0.99, 0.999, 0.9995], log-linear: [0.95, 0.958, 0.96]}", "--set", "compare.chi2_levels=[0.01, 0.0001]",
        "--set", "compare.cusum_thresholds=[4, 10]", "--set", "compare.glr_thresholds=[15, 30]",
        "--seeds", "4", "--fault", "S2"]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare1")
    result = runner.invoke(app, ["compare", *FAST, "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def test_compare_writes_the_table_report_and_figure(serial):
    table = pd.read_csv(serial / "compare.csv")
    labels = ["MM", "SVM", "SVM-MM(0.98)", "SVM-MM(0.95)", "IMM(0.001)", "log-linear(0.98)", "log-linear(0.95)",
              "chi2", "CUSUM", "GLR-mean", "GLR-ramp"]
    assert list(dict.fromkeys(table["method"])) == labels
    assert len(table) == 7 * 3 + 4 * 2 and set(table["scenario"]) == {"S2"}
    for col in ("arl0", "arl0_lo", "arl0_hi", "false_alarms_per_1000", "delay_mean_lo", "delay_median_hi",
                "missed", "isolation_delay_mean", "wrong_isolations_hi"):
        assert col in table.columns
    assert (table["healthy_seeds"] == 4).all() and (table["seeds"] == 4).all()
    assert set(table.loc[table["method"] == "chi2", "isolated_by"]) == {"MM"}
    text = (serial / "compare.md").read_text()
    assert "## Which method wins" in text and "ARL₀ 1,000, S2" in text
    assert (serial / "compare_oc.png").stat().st_size > 10_000 and not (serial / "compare_oc.pdf").exists()


def test_compare_is_identical_with_two_jobs(serial, tmp_path):
    result = runner.invoke(app, ["compare", *FAST, "--jobs", "2", "--model", str(serial / "svm.skops"),
                                 "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    for name in ("compare_runs.csv", "compare.csv"):
        assert (tmp_path / name).read_bytes() == (serial / name).read_bytes()


def test_resume_with_other_seeds_names_the_flag(serial):
    result = runner.invoke(app, ["compare", "--out", str(serial), "--resume", "--seeds", "5"])
    assert result.exit_code == 2
    assert "--seeds 5 conflicts" in result.output


def test_a_repeated_method_is_refused_with_its_field(tmp_path):
    result = runner.invoke(app, ["compare", "--set", "compare.methods=[MM, MM]", "--out", str(tmp_path / "x")])
    assert result.exit_code == 2
    assert "compare.methods: each method at most once" in result.output
    assert not (tmp_path / "x").exists()
    result = runner.invoke(app, ["compare", "--set", "compare.probability_thresholds={MM: [0.9]}",
                                 "--out", str(tmp_path / "y")])
    assert result.exit_code == 2
    assert "compare: probability_thresholds has no grid for SVM, SVM-MM, IMM, log-linear" in result.output


def test_healthy_runs_streamed_in_blocks_count_the_same_false_alarms_as_one_pass():
    settings = ["compare.methods=[MM, IMM, chi2, CUSUM, GLR-mean, GLR-ramp]", "compare.healthy_steps=600",
                "compare.probability_thresholds={MM: [0.959, 0.9599], IMM: [0.999, 0.9995]}"]
    whole = comparison.healthy_chunk(load_config(None, [*settings, "compare.block_steps=600"]), None, range(20))
    blocks = comparison.healthy_chunk(load_config(None, [*settings, "compare.block_steps=250"]), None, range(20))
    assert whole["alarms"].sum() > 0
    pd.testing.assert_frame_equal(blocks, whole)


def test_resume_without_flags_reruns_a_lost_chunk_to_the_same_bytes(serial, tmp_path):
    out = tmp_path / "c"
    result = runner.invoke(app, ["compare", *FAST, "--model", str(serial / "svm.skops"), "--out", str(out),
                                 "--keep-chunks"])
    assert result.exit_code == 0, result.output
    lost = sorted((out / "chunks").glob("*.json"))[-1]
    lost.unlink()
    lost.with_suffix(".csv").unlink()
    resumed = runner.invoke(app, ["compare", "--out", str(out), "--resume"])
    assert resumed.exit_code == 0, resumed.output
    assert "already done" in resumed.output
    for name in ("compare_runs.csv", "compare.csv"):
        assert (out / name).read_bytes() == (serial / name).read_bytes()
