"""A damaged sensor is not a pump fault (issue 22, part B): stuck, clipped and impossible
samples are marked missing with a warning and a note in the verdict; plausibility is judged per
window; calibration is robust and checks what diagnose checks; true_state is a state of the
config; file formats get a message that says what the file is."""

from __future__ import annotations

import gzip
import json
import re

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import load_config
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.experiments.simulate import healthy, simulate
from pumpdiag_cli.units import CHANNELS

runner = CliRunner()
SVM = ["--set", "svm.train_steps_per_state=100"]
#: 100 normal steps, a 200-step ramp, 100 at full size: 400 steps
SCHEDULE = ["--set", "schedule.normal_steps=100", "--set", "schedule.ramp_steps=200",
            "--set", "schedule.fault_steps=100"]


@pytest.fixture(autouse=True)
def _no_debug(monkeypatch):
    monkeypatch.delenv("PUMPDIAG_DEBUG", raising=False)


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def refused(result, *needles: str) -> str:
    """Exit 2 with an ``error:`` line (the last, after any warnings) holding every needle, no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output
    error = result.stderr.strip().splitlines()[-1]
    assert error.startswith("error: "), result.stderr
    for needle in needles:
        assert needle in error, f"{needle!r} not in {error!r}"
    return error


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A model and one 400-step S1 run with truth."""
    folder = tmp_path_factory.mktemp("hostile")
    assert invoke("train-svm", *SVM, "--out", folder / "svm").exit_code == 0
    assert invoke("simulate", *SCHEDULE, "--fault", "S1", "--seeds", "1", "--out", folder / "sim").exit_code == 0
    return folder


def s1_frame(files) -> pd.DataFrame:
    return pd.read_csv(files / "sim" / "measurements.csv")


def diagnose(files, frame: pd.DataFrame, out, *extra):
    path = out.parent / f"{out.name}.csv"
    frame.to_csv(path, index=False)
    return invoke("diagnose", *SVM, *SCHEDULE, "--model", files / "svm" / "svm.skops", "--measurements", path,
                  "--out", out, "--no-figures", *extra)


def verdict(result) -> str:
    assert result.exit_code == 0, result.output
    return result.stdout.strip().splitlines()[0]


def healthy_frame(steps: int = 1000, overrides=(), seed: int = 0) -> pd.DataFrame:
    config = load_config(None, list(overrides))
    return pd.DataFrame(simulate(config, healthy(steps, "hostile"), [seed])[0], columns=CHANNELS)


# ====================================================================== H5: stuck and clipped

def test_a_flow_sensor_stuck_from_step_150_of_an_s1_run_isolates_s1(files, tmp_path):
    frame = s1_frame(files)
    frame.loc[150:, "q"] = frame.loc[150, "q"]
    result = diagnose(files, frame, tmp_path / "stuck")
    line = verdict(result)
    assert "final S1 shaft displacement" in line, line   # S1 the fault held at the end, not S3
    assert "q stuck 150–399 (marked missing)" in line
    assert re.search(r"warning: .*run S1 seed 0: q stuck at [0-9.]+ L/min over step\(s\) 150–399", result.stderr)
    run = json.loads((tmp_path / "stuck" / "summary.json").read_text())["runs"][0]
    assert run["sensor"] == ["q stuck 150–399 (marked missing)"]
    fused = next(m for m in run["methods"] if m["label"] == "SVM-MM(0.98)")
    assert fused["isolated"] == "S1" and fused["final_state"] == "S1"


def test_a_flow_sensor_clipped_at_a_bound_isolates_s1(files, tmp_path):
    frame = s1_frame(files)
    frame["q"] = frame["q"].clip(upper=6.95)
    result = diagnose(files, frame, tmp_path / "clip")
    line = verdict(result)
    assert "final S1 shaft displacement" in line, line
    assert "q clipped at 6.95 L/min" in line and "stuck" not in line
    assert "q pinned at 6.95 L/min (the run's maximum)" in result.stderr


def test_no_sensor_check_fires_on_simulated_data(files, tmp_path):
    """Clean data: no warning, no note; and over 20 seeds × 4 faults, no sample is marked."""
    from pumpdiag_cli.config import Config
    from pumpdiag_cli.experiments.sensors import sensor_masks
    from pumpdiag_cli.experiments.simulate import single_fault
    from pumpdiag_cli.pump.model import nominal_measurement

    result = diagnose(files, s1_frame(files), tmp_path / "clean")
    assert "sensor" not in verdict(result) and "warning" not in result.stderr
    assert "sensor" not in json.loads((tmp_path / "clean" / "summary.json").read_text())["runs"][0]
    config = Config()
    for fault in config.scenarios.single:
        y = simulate(config, single_fault(config, fault), range(20))
        codes = np.repeat(np.arange(20), y.shape[1])
        masks = sensor_masks(y.reshape(-1, 5), codes, nominal_measurement(config.pump), 10)
        assert not masks.any.any(), fault


def test_the_fused_recursion_takes_the_mm_update_where_the_svm_has_no_evidence():
    """A NaN p_SVM (a step missing a channel): Eq. 12 keeps the MM's update, and the compiled
    loop equals the numpy reference there too."""
    from pumpdiag_cli import compiled
    from pumpdiag_cli.diagnosis.probability import fused_recursion, mm_recursion

    rng = np.random.default_rng(np.random.SeedSequence([22, 5]))
    loglik = rng.normal(size=(3, 60, 5)) * 3
    p_svm = rng.dirichlet(np.ones(5), size=(3, 60))
    p_svm[:, 20:35] = np.nan
    alphas = np.array([1.0, 0.98, 0.95])
    ref = fused_recursion(loglik[..., None, :, :], 0.01, p_svm[..., None, :, :], alphas)
    assert np.isfinite(ref.p_fused).all()
    np.testing.assert_array_equal(ref.p_fused[:, 1:, 20:35], ref.p_mm[:, 1:, 20:35])
    assert not np.allclose(ref.p_fused[:, 1:, 40:], ref.p_mm[:, 1:, 40:])   # elsewhere the SVM enters
    if compiled.enabled():
        fast = mm_recursion(loglik, 0.01, p_svm, alphas)
        np.testing.assert_allclose(fast.p_fused, ref.p_fused, rtol=0, atol=1e-12)


# ====================================================================== M16: impossible samples

def test_one_corrupted_sample_does_not_lock_the_fused_method(files, tmp_path):
    frame = healthy_frame(400)
    frame.loc[300, "q"] *= 1e6
    result = diagnose(files, frame, tmp_path / "spike")
    line = verdict(result)
    assert "first isolated none" in line and "final S0" in line, line
    assert "q: 1 impossible sample(s) at 300 (marked missing)" in line
    assert "q: 1 sample(s) more than 100× off the operating point (or zero) at step(s) 300" in result.stderr


def test_p_o_at_1e308_is_marked_missing_not_fed_to_the_filters(files, tmp_path):
    frame = healthy_frame(400)
    frame.loc[[100, 101, 250], "p_o"] = 1e308
    result = diagnose(files, frame, tmp_path / "huge", "--residuals")
    line = verdict(result)
    assert "p_o: 3 impossible sample(s) at 100–101, 250" in line and "final S0" in line, line
    residuals = pd.read_csv(tmp_path / "huge" / "residuals.csv")
    loglik = residuals.filter(like="loglik")
    assert loglik.shape[1] and np.isfinite(loglik.to_numpy()).all()


# ====================================================================== M18: per window

def test_a_logger_switching_pressures_to_bar_mid_run_is_refused_at_the_step(files, tmp_path):
    frame = healthy_frame(500)
    frame.loc[200:, ["p_i", "p_o"]] *= 10.0
    refused(diagnose(files, frame, tmp_path / "bar"), "p_i: changes at step 200 (row 201)", "is it in bar?",
            "changed within the run")


def test_torque_off_by_a_gear_ratio_is_named_as_such(files, tmp_path):
    frame = healthy_frame(400)
    frame["M"] *= 1.9
    result = diagnose(files, frame, tmp_path / "gear")
    assert result.exit_code == 0, result.output
    assert re.search(r"warning: .*M: median [0-9.]+ N·m is 1\.9× the configured 3\.514: a scale factor looks "
                     "missing \\(a gear ratio", result.stderr), result.stderr


# ====================================================================== M13: true_state

@pytest.mark.parametrize("label, needles", [
    ("s1", ["'s1' is not a state of the config", "did you mean S1?"]),
    ("S01", ["'S01' is not a state of the config", "did you mean S1?"]),
    ("S7", ["'S7' is not a state of the config", "S0, S1, S2, S3, S4"]),
])
def test_true_state_must_be_a_state_of_the_config(files, tmp_path, label, needles):
    frame = s1_frame(files)
    frame["true_state"] = frame["true_state"].replace("S1", label)
    refused(diagnose(files, frame, tmp_path / "label"), "row 101, column true_state", *needles)


# ====================================================================== H3, H4, M12: calibrate

def calibrate(frame: pd.DataFrame, tmp_path, *extra):
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "healthy.csv"
    frame.to_csv(path, index=False)
    return invoke("calibrate", "--measurements", path, "--out", tmp_path / "cal", *extra)


def test_two_zeros_do_not_switch_the_health_check_off(tmp_path):
    """The last 40 % hold a developing fault (q/N drifts by −4 %), and a logger's dropout put
    one zero in N and one in M: refused, like the same file without the zeros."""
    frame = healthy_frame(1000)
    frame.loc[600:, "q"] *= np.linspace(1.0, 0.96, 400)
    frame.loc[100, "N"] = 0.0
    frame.loc[200, "M"] = 0.0
    refused(calibrate(frame, tmp_path), "q/N", "not a healthy recording")


def test_the_health_check_fails_on_a_nan_statistic():
    """The core on arrays (the API's path): zeros in N and M do not make the check pass."""
    from pumpdiag_cli.experiments.calibration import check_healthy

    config = load_config(None, [])
    y = healthy_frame(1000).to_numpy().copy()
    y[600:, 4] *= np.linspace(1.0, 0.96, 400)
    y[100, 0] = y[200, 1] = 0.0
    with pytest.raises(InputError, match=r"q/N (drifts|steps) by"):
        check_healthy(y, config, "the recording")


def test_five_spikes_do_not_bias_the_pressure_gain(tmp_path):
    from pumpdiag_cli.experiments.calibration import calibrate as fit

    config = load_config(None, [])
    clean = healthy_frame(1000)
    spiked = clean.copy()
    spiked.loc[[100, 300, 500, 700, 900], "p_o"] *= 10.0
    k_clean = fit(config, clean.to_numpy()).pressure_gain.value
    cal = fit(config, spiked.to_numpy())
    assert abs(cal.pressure_gain.value / k_clean - 1) < 0.002, (cal.pressure_gain, k_clean)
    assert cal.excluded[3] == 5


def test_a_stuck_flow_sensor_does_not_halve_its_noise_estimate(tmp_path):
    clean = healthy_frame(1000)
    stuck = clean.copy()
    stuck.loc[600:, "q"] = stuck.loc[600, "q"]
    assert calibrate(clean, tmp_path / "a").exit_code == 0
    result = calibrate(stuck, tmp_path / "b")
    assert result.exit_code == 0, result.output
    assert "q stuck at" in result.stderr and "600–999" in result.stderr   # set aside, and said so
    s_clean = load_config(tmp_path / "a" / "cal" / "config.yaml").noise.relative_sigma[4]
    s_stuck = load_config(tmp_path / "b" / "cal" / "config.yaml").noise.relative_sigma[4]
    assert abs(s_stuck / s_clean - 1) < 0.15, (s_stuck, s_clean)


def test_a_stuck_recording_with_too_few_usable_steps_is_refused(tmp_path):
    frame = healthy_frame(400)
    frame.loc[150:, "q"] = frame.loc[150, "q"]
    error = refused(calibrate(frame, tmp_path), "150 complete steps", "250 of its 400 steps miss a channel",
                    "calibration.min_steps")
    assert error and "q stuck at" in invoke_stderr(frame, tmp_path / "again")


def invoke_stderr(frame, tmp_path) -> str:
    return calibrate(frame, tmp_path).stderr


def test_calibrate_refuses_an_efficiency_no_pump_has():
    """The core on arrays: flow at 45 % of the model's gives η_v 0.45, refused with what to check."""
    from pumpdiag_cli.experiments.calibration import calibrate as fit

    y = healthy_frame(600).to_numpy().copy()
    y[:, 4] *= 0.45
    with pytest.raises(InputError, match=r"volumetric efficiency 0\.45.*outside \(0\.6, 1\.05\].*swapped"):
        fit(load_config(None, []), y)


def test_a_failed_residual_check_is_a_warning_on_stderr(tmp_path):
    """Strongly autocorrelated q noise (AR(1), φ = 0.95): the difference-based σ is far too
    small, and the calibrated filter's NIS says so, on stderr as well as in calibration.md."""
    frame = healthy_frame(1000)
    rng = np.random.default_rng(np.random.SeedSequence([22, 4]))
    e = np.zeros(1000)
    for k in range(1, 1000):   # the test's own AR(1) noise, not project code
        e[k] = 0.95 * e[k - 1] + 0.003 * rng.standard_normal()
    frame["q"] *= 1.0 + e
    result = calibrate(frame, tmp_path)
    assert result.exit_code == 0, result.output
    assert "warning:" in result.stderr and "residual check fails: mean NIS" in result.stderr, result.stderr
    assert "**no**" in (tmp_path / "cal" / "calibration.md").read_text()


def test_calibrate_on_healthy_data_warns_of_nothing(tmp_path):
    result = calibrate(healthy_frame(1000), tmp_path)
    assert result.exit_code == 0, result.output
    assert "warning" not in result.stderr


def test_calibrate_refuses_m_and_q_swapped_in_the_header(tmp_path):
    frame = healthy_frame(600).rename(columns={"M": "q", "q": "M"})
    refused(calibrate(frame, tmp_path), "M and q look swapped", "the header name them the wrong way round")


def test_calibrate_makes_the_operating_point_check(tmp_path):
    frame = healthy_frame(600)
    frame["q"] /= 3.785411784   # gallons per minute, without --units
    refused(calibrate(frame, tmp_path), "q: median", "is it in gpm? pass --units q=gpm")
    frame = healthy_frame(600)
    frame["N"] *= 1.12
    result = calibrate(frame, tmp_path / "warned")
    assert result.exit_code == 0, result.output
    assert "N: median" in result.stderr and "+12 % off the configured 5000" in result.stderr


# ====================================================================== L1, L7, L8: files

HEADER = "N,M,p_i,p_o,q\n"


def _rows(n: int = 40) -> str:
    return "".join(f"{5000 + i},{3.5 + i / 1000:.4f},0.28{i % 10},16.{i:02d},7.0{i % 10}\n" for i in range(n))


def _dst_file() -> bytes:
    """Naive local times every 2 min from 01:30, and after 02:58 the clock back to 02:00."""
    first = [f"2024-10-27T{1 + (30 + 2 * i) // 60:02d}:{(30 + 2 * i) % 60:02d}:00" for i in range(30)]
    again = [f"2024-10-27T02:{2 * i:02d}:00" for i in range(10)]
    rows = _rows().splitlines(keepends=True)
    return ("time," + HEADER + "".join(f"{t},{r}" for t, r in zip(first + again, rows))).encode()


FORMATS = {
    "excel-sep-line": (("sep=,\n" + HEADER + _rows()).encode(), "csv", ["sep=,", "Excel's separator hint"]),
    "comment-line": ((HEADER + _rows(10) + "# logger restarted\n" + _rows(30)).encode(), "csv",
                     ["line 12 is a comment"]),
    "whitespace-line": ((HEADER + _rows(10) + "   \t \n" + _rows(30)).encode(), "csv",
                        ["line 12 holds only spaces or tabs"]),
    "utf-16": ((HEADER + _rows()).encode("utf-16"), "csv", ["UTF-16", "save it as UTF-8"]),
    "latin-1": ((HEADER + _rows(5) + "5000,3.5,0.28,16.0,7.0 \xb5\n").encode("latin-1"), "csv",
                ["line 7 is not UTF-8", "0xb5", "Latin-1"]),
    "gzip-without-gz": (gzip.compress((HEADER + _rows()).encode()), "csv", ["gzip-compressed", "1f 8b"]),
    "parquet-named-csv": (None, "csv", ["is a Parquet file", "name it .parquet"]),
    "cr-only": ((HEADER + _rows()).replace("\n", "\r").encode(), "csv", ["carriage return only"]),
    "n-and-m": ((HEADER.replace("N,M", "n,m") + _rows()).encode(), "csv",
                ["N (did you mean 'n'?)", "M (did you mean 'm'?)"]),
    "naive-times-across-dst": (_dst_file(), "csv", ["goes backwards", "names no time zone", "daylight saving"]),
}


@pytest.mark.parametrize("case", FORMATS)
def test_file_formats_get_a_message_that_says_what_the_file_is(tmp_path, case):
    data, suffix, needles = FORMATS[case]
    path = tmp_path / f"in.{suffix}"
    if data is None:
        pd.read_csv(pd.io.common.StringIO(HEADER + _rows())).to_parquet(path)
    else:
        path.write_bytes(data)
    refused(invoke("calibrate", "--measurements", path, "--out", tmp_path / "cal"), *needles)
    assert not (tmp_path / "cal").exists()


def test_a_parquet_duration_time_is_read_in_seconds(tmp_path):
    from pumpdiag_cli.io.measurementfiles import read_measurements

    frame = healthy_frame(60)
    frame.insert(0, "time", pd.to_timedelta(np.arange(60) * 0.5, unit="s"))
    frame.to_parquet(tmp_path / "d.parquet")
    (run,) = read_measurements(tmp_path / "d.parquet")
    np.testing.assert_allclose(run.time, np.arange(60) * 0.5)


def test_a_loggers_retry_of_its_last_50_rows_is_refused_naming_the_rows(files, tmp_path):
    frame = healthy_frame(450)
    retried = pd.concat([frame, frame.iloc[400:450]], ignore_index=True)
    refused(diagnose(files, retried, tmp_path / "retry"), "rows 451–500 repeat rows 401–450 exactly",
            "logger's retry")
