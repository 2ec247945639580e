"""Every method of `compare` on recordings (`diagnose --method`), the detectors' thresholds
from `calibrate`, `diagnosis.verdict_method`, and what `calibrate` says to do next."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from helpers import default_svm
from typer.testing import CliRunner

import pumpdiag_cli as pdg
from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import COMPARE_METHODS, load_config, method_label
from pumpdiag_cli.diagnosis.detectors import gated_probabilities
from pumpdiag_cli.experiments.simulate import healthy, simulate
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.fastbank import run_fast_bank
from pumpdiag_cli.pump.model import measurement_model
from pumpdiag_cli.units import CHANNELS

runner = CliRunner()
#: Fast diagnoses: one small SVM, no two-fault sets, no severity.
FAST = ["svm.train_steps_per_state=60", "scenarios.pairs=[]", "prognosis.write=false"]
#: A plant the model did not make, with a noisy torque sensor (3 %).
MISMATCH = ["plant.pump.plunger_diameter_mm=6.12", "plant.pump.swash_angle_deg=15.3",
            "plant.pump.volumetric_efficiency=0.88", "plant.pump.hydromechanical_efficiency=0.9",
            "plant.relative_sigma=[0.005,0.03,0.01,0.02,0.015]"]


def _sets(values):
    return [a for v in values for a in ("--set", v)]


@pytest.fixture(scope="module")
def s1_recording():
    config = pdg.load_config()
    return config, pdg.simulate(config, "S1", seeds=1)


@pytest.mark.parametrize("name", COMPARE_METHODS)
def test_each_method_gives_a_verdict_line_naming_it(name, s1_recording):
    config, recording = s1_recording
    model, _ = default_svm()
    result = pdg.diagnose(config, recording, {"S0": model}, methods=[name], severity=False)
    labels = [method_label(m, a) for m, a in config.diagnosis.model_copy(update={"methods": [name]}).labels()]
    assert list(result.verdicts["label"]) == labels          # only the method asked for, at each α_p
    (line,) = result.lines
    assert line.endswith(f"[{labels[0]}]"), line
    # a shaft displacement from step 100 on: every method ends on S1, and all but the SVM
    # alone (whose healthy steps alarm now and then, as in the paper) first alarm after onset
    row = result.verdicts.iloc[0]
    assert row["final_state"] == "S1", line
    assert name == "SVM" or row["first_alarm_step"] >= 100, line


def test_an_unknown_method_exits_2_listing_the_valid_ones(tmp_path):
    result = runner.invoke(app, ["diagnose", "--method", "CUSUM", "--method", "kalman", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert "--method 'kalman'" in result.output and "Traceback" not in result.output
    for name in COMPARE_METHODS:
        assert name in result.output
    assert not (tmp_path / "o").exists()


def test_a_verdict_method_not_shown_exits_2_naming_the_shown(tmp_path):
    result = runner.invoke(app, ["diagnose", "--set", "diagnosis.verdict_method=CUSUM", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert "diagnosis.verdict_method 'CUSUM'" in result.output and "SVM-MM(0.98)" in result.output


def test_verdict_method_picks_the_lines_method(s1_recording):
    config, recording = s1_recording
    model, _ = default_svm()
    chosen = config.model_copy(update={"diagnosis": config.diagnosis.model_copy(update={"verdict_method": "MM"})})
    result = pdg.diagnose(chosen, recording, {"S0": model}, methods=["CUSUM", "MM"], severity=False)
    (line,) = result.lines
    mm = result.verdicts[result.verdicts["label"] == "MM"].iloc[0]
    cusum = result.verdicts[result.verdicts["label"] == "CUSUM"].iloc[0]
    assert line.endswith("[MM]") and f"first alarm step {int(mm['first_alarm_step'])};" in line
    assert result.summary["verdict_method"] == "MM"
    # by default the first method shown is reported when SVM-MM is not among them
    default = pdg.diagnose(config, recording, {"S0": model}, methods=["CUSUM", "MM"], severity=False)
    assert default.lines[0].endswith("[CUSUM]")
    assert f"first alarm step {int(cusum['first_alarm_step'])};" in default.lines[0]


def test_a_detector_takes_the_mms_isolation_once_it_alarms():
    """Gate: an alarm the MM has not isolated is "unknown"; the MM's fault counts only from
    the detector's alarm on, and the gate closes when the MM is back at normal."""
    threshold = 0.95
    normal, s1 = np.array([0.96, 0.01, 0.03]), np.array([0.02, 0.97, 0.01])
    unsure = np.array([0.5, 0.4, 0.1])
    p = np.stack([normal, s1, normal, normal, unsure, s1, s1, normal, normal])[None]
    alarm = np.array([[False, False, False, True, False, False, False, False, True]])
    g = gated_probabilities(p, alarm, threshold)
    from pumpdiag_cli.diagnosis.probability import assess

    # step 1: the MM isolates S1 but nothing alarmed yet: normal; step 3: alarm, MM normal:
    # unknown; 4–6 latched while the MM is not normal; 7 back to normal; 8 a new alarm
    assert assess(g, threshold)[0].tolist() == [0, 0, 0, -1, -1, 1, 1, 0, -1]
    np.testing.assert_array_equal(g[0, 5, 1:], s1[1:])   # the MM's own fault probabilities


def _healthy_csv(path, steps, overrides, seed_name):
    config = load_config(None, list(overrides))
    y = simulate(config, healthy(steps, seed_name), [0])[0]
    pd.DataFrame(y, columns=CHANNELS).to_csv(path, index=False)
    return path, y


def _reference_cusum(r: np.ndarray, drift: float, h: float) -> list[int]:
    """Page's CUSUM written out, one step and one chart at a time (restart after an alarm)."""
    charts = np.concatenate([r, -r], axis=1)
    g = np.zeros(charts.shape[1])
    hits = []
    for k, x in enumerate(charts):
        g = np.maximum(0.0, g + x - drift)
        if g.max() > h:
            hits.append(k)
            g[:] = 0.0
    return hits


def test_cusum_thresholds_from_calibrate_are_written_and_used(tmp_path):
    cal_file, _ = _healthy_csv(tmp_path / "healthy.csv", 600, MISMATCH, "cal")
    cal = tmp_path / "cal"
    result = runner.invoke(app, ["calibrate", "--measurements", str(cal_file), "--out", str(cal), *_sets(FAST)])
    assert result.exit_code == 0, result.output
    config = load_config(cal / "config.yaml")
    h = config.diagnosis.detectors.cusum.threshold
    assert h is not None and all(config.diagnosis.detectors.of(m).threshold for m in ("chi2", "GLR-mean", "GLR-ramp"))
    md = (cal / "calibration.md").read_text()
    assert "## Detector thresholds" in md and "ARL₀ = 1000" in md and f"| CUSUM | {h:.4g} |" in md
    # another healthy recording of the same plant, diagnosed with --method CUSUM
    test_file, y = _healthy_csv(tmp_path / "other.csv", 400, MISMATCH, "other")
    out = tmp_path / "diag"
    result = runner.invoke(app, ["diagnose", "--config", str(cal / "config.yaml"), "--measurements", str(test_file),
                                 "--method", "CUSUM", "--out", str(out), "--no-figures"])
    assert result.exit_code == 0, result.output
    assert "[CUSUM]" in result.output
    alarms = pd.read_csv(out / "alarms.csv")
    # the alarms are the reference CUSUM's at the calibrated h on the filters' normalised residuals
    run = run_fast_bank(y[None], measurement_model(np.zeros((1, 4)), config.pump), filter_tuning(config),
                        innovations=True)
    scale = config.calibration.noise_inflation
    expected = _reference_cusum(scale * run.residual_normal[0] / run.sd_normal[0],
                                config.diagnosis.detectors.cusum.drift, h)
    got = alarms[alarms["method"] == "CUSUM"]
    assert list(got["start_step"]) == expected and (got["steps"] == 1).all()
    # a lower threshold, set by hand, is the one used
    low = runner.invoke(app, ["diagnose", "--config", str(cal / "config.yaml"), "--measurements", str(test_file),
                              "--method", "CUSUM", "--out", str(tmp_path / "low"), "--no-figures",
                              "--set", f"diagnosis.detectors.cusum.threshold={h / 4:.6g}"])
    assert low.exit_code == 0, low.output
    low_alarms = pd.read_csv(tmp_path / "low" / "alarms.csv")
    reference_low = _reference_cusum(scale * run.residual_normal[0] / run.sd_normal[0], 0.5, float(f"{h / 4:.6g}"))
    alarmed = {k for a, b in zip(low_alarms["start_step"], low_alarms["end_step"]) for k in range(a, b + 1)}
    assert set(reference_low) <= alarmed and len(low_alarms) > len(got)   # (the MM's latch may join a few)


def test_calibrate_says_what_to_do_next(tmp_path):
    cal_file, _ = _healthy_csv(tmp_path / "healthy.csv", 600, MISMATCH, "next")
    out = tmp_path / "cal"
    result = runner.invoke(app, ["calibrate", "--measurements", str(cal_file), "--out", str(out)])
    assert result.exit_code == 0, result.output
    md = (out / "calibration.md").read_text()
    for text in (result.output, md):
        assert f"pumpdiag diagnose --config {out / 'config.yaml'} --measurements <your recording>" in text
        assert "residual checks passed" in text or "residual checks failed" in text
        # the 3 % torque sensor (σ̂ within 15 % of it)
        assert re.search(r"\bM noise (2\.[6-9]|3\.[0-4]) %: consider `--set calibration\.noise_inflation=3`", text), text
        assert "p_i noise" not in text                                                   # 1 %: no advice
        assert "still to set: `prognosis.limit`" in text and "not a failure" in text
    # with the inflation the advice names and a failure criterion of one's own, neither is said again
    again = runner.invoke(app, ["calibrate", "--measurements", str(cal_file), "--out", str(tmp_path / "cal3"),
                                "--set", "calibration.noise_inflation=3",
                                "--set", "prognosis.limit={channel: q, relative_change: -0.1}"])
    assert again.exit_code == 0, again.output
    assert "noise_inflation=3" not in again.output and "prognosis.limit" not in again.output
    assert "pumpdiag diagnose --config" in again.output


def test_residual_checks_verdict_fails_on_a_trend_and_passes_on_the_model(tmp_path):
    """The overall verdict: a recording of the model itself passes; one whose flow creeps up
    0.8 % (below calibrate's 1 % refusal) fails on the q residual's trend."""
    from pumpdiag_cli.experiments.calibration import calibrate, failed_checks
    from pumpdiag_cli.report.calibration_md import advice, check_verdict

    config = load_config(None, [])
    y = simulate(config, healthy(3000, "verdict"), [0])[0]
    cal = calibrate(config, y)
    assert failed_checks(cal.checks) == [] and check_verdict(cal).startswith("residual checks passed")
    drifted = y.copy()
    drifted[:, 4] *= 1 + 0.008 * np.linspace(0, 1, len(y))
    cal = calibrate(config, drifted)
    assert ("trend", "q") in [(c, ch) for c, ch, _ in failed_checks(cal.checks)]
    assert check_verdict(cal).startswith("residual checks failed") and "trend q" in check_verdict(cal)
    assert any(line.startswith("the q residual trends") for line in advice(config, cal))


def test_a_method_on_a_recording_of_several_runs_gives_each_runs_verdict():
    """diagnose --method IMM --method MM on two runs of one length (one batch): a verdict per run for
    each method, the model-fit check judged on each run's own probabilities (it used to
    stack --method's arrays of every run with the others' of the first run, and fail)."""
    config = pdg.load_config()
    model, _ = default_svm()
    recording = pdg.simulate(config, "S1", seeds=2)
    result = pdg.diagnose(config, recording, {"S0": model}, methods=["IMM", "MM"], severity=False)
    assert sorted(result.verdicts["label"]) == ["IMM", "IMM", "MM", "MM"]
    assert (result.verdicts["final_state"] == "S1").all()
