"""The plant that makes the data, calibration from healthy data, and the general sweep."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import Config, load_config
from pumpdiag_cli.experiments.calibration import calibrate
from pumpdiag_cli.experiments.simulate import generator, healthy, plant_measurements, simulate, single_fault
from pumpdiag_cli.pump.model import effective_gains, mean_torque, measure, nominal_measurement, operating_state
from pumpdiag_cli.units import CHANNELS

runner = CliRunner()

#: A plant well off the model: geometry, losses, per-channel noise, bias-free, a wandering load.
MISMATCH = ["plant.pump.plunger_diameter_mm=6.12", "plant.pump.swash_angle_deg=15.3",
            "plant.pump.volumetric_efficiency=0.88", "plant.pump.hydromechanical_efficiency=0.9",
            "plant.relative_sigma=[0.005,0.03,0.01,0.02,0.015]", "plant.profile.load_wander=0.02",
            "plant.profile.speed_wander=0.005"]


def test_default_plant_draws_the_papers_data():
    """plant = pump: y = g(x₀, θ(k)) (1 + 0.01 ε) with ε from the scenario's keyed stream."""
    config = Config()
    scenario = single_fault(config, "S2")
    y = simulate(config, scenario, [3, 7])
    pump = config.pump
    for row, seed in enumerate((3, 7)):
        eps = generator(config.monte_carlo.base_seed, "S2", seed).standard_normal((scenario.steps, 5))
        expected = measure(operating_state(pump), scenario.theta, pump) * (1.0 + 0.01 * eps)
        np.testing.assert_array_equal(y[row], expected)


def test_efficiencies_scale_flow_and_torque():
    """q = η_v × geometric flow; M = geometric torque / η_hm; p_o at x₀ stays the load pressure."""
    base = Config().pump
    lossy = base.model_copy(update={"volumetric_efficiency": 0.9, "hydromechanical_efficiency": 0.8})
    y0, y1 = nominal_measurement(base), nominal_measurement(lossy)
    assert math.isclose(y1[4], 0.9 * y0[4], rel_tol=1e-12)
    assert math.isclose(mean_torque(lossy), mean_torque(base) / 0.8, rel_tol=1e-12)
    assert math.isclose(y1[3], base.outlet_pressure_mpa, rel_tol=1e-12)
    # the power balance picks up both losses: (p_o − p_i) q = η_v η_hm M ω
    omega = 2 * math.pi * base.speed_rpm / 60
    hydraulic = (y1[3] - y1[2]) * 1e6 * y1[4] / 60_000
    assert math.isclose(hydraulic / (y1[1] * omega), 0.9 * 0.8 * (y0[3] - y0[2]) * 1e6 * y0[4] / 60_000
                        / (y0[1] * omega), rel_tol=1e-12)


def test_per_channel_noise_and_bias():
    sigma = [0.005, 0.03, 0.01, 0.02, 0.015]
    config = load_config(None, [f"plant.relative_sigma={sigma}", "plant.bias_relative=[0,0,0,0.01,0]"])
    scenario = healthy(4000)
    y = simulate(config, scenario, [0])[0]
    clean = measure(operating_state(config.pump), np.zeros(4), config.pump)
    biased = clean + np.array([0, 0, 0, 0.01, 0]) * clean
    rel = y / biased - 1.0
    np.testing.assert_allclose(rel.std(axis=0), sigma, rtol=0.05)
    assert abs(rel[:, 3].mean()) < 3 * 0.02 / math.sqrt(4000)


def test_load_wander_has_its_own_stream():
    """A wandering load moves the true state but never the measurement noise ε."""
    still = load_config(None, [])
    wander = load_config(None, ["plant.profile.load_wander=0.02", "plant.profile.load_steps=[[50, 0.1]]"])
    scenario = single_fault(still, "S1")
    a = simulate(still, scenario, [0, 1]) / plant_measurements(still, scenario, [0, 1])
    b = simulate(wander, scenario, [0, 1]) / plant_measurements(wander, scenario, [0, 1])
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    p_o = plant_measurements(wander, scenario, [0])[0, :, 3]
    assert p_o[:50].std() > 0 and 1.05 < p_o[60:90].mean() / p_o[:40].mean() < 1.15


def test_calibrate_recovers_the_truth():
    """600 healthy steps of a mismatched plant: gains within 0.5 %, each σ within 15 %."""
    config = load_config(None, MISMATCH)
    y = simulate(config, healthy(600, "truth"), [0])[0]
    cal = calibrate(config, y)
    k_q, k_p = effective_gains(config.plant_pump)
    assert abs(cal.flow_gain.value / k_q - 1) < 0.005
    assert abs(cal.pressure_gain.value / k_p - 1) < 0.005
    for est, true in zip(cal.sigma, config.plant_sigma):
        assert abs(est.value / true - 1) < 0.15, (est, true)
    # the calibrated model's healthy measurement is the plant's, so its filters start right
    assert np.allclose(nominal_measurement(cal.config.pump)[[0, 2, 3]], nominal_measurement(config.plant_pump)[[0, 2, 3]],
                       rtol=0.01)
    assert math.isclose(effective_gains(cal.config.pump)[0], cal.flow_gain.value, rel_tol=1e-6)


def _write(frame: pd.DataFrame, path):
    frame.to_csv(path, index=False)
    return path


def _healthy_frame(steps=600, overrides=()):
    config = load_config(None, list(overrides))
    y = simulate(config, healthy(steps, "file"), [0])[0]
    return pd.DataFrame(y, columns=CHANNELS)


def test_calibrate_writes_a_config_every_command_accepts(tmp_path):
    path = _write(_healthy_frame(300, MISMATCH), tmp_path / "healthy.csv")
    out = tmp_path / "cal"
    result = runner.invoke(app, ["calibrate", "--measurements", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    calibrated = load_config(out / "config.yaml")
    assert calibrated.pump.volumetric_efficiency < 1 and len(calibrated.noise.relative_sigma) == 5
    assert calibrated.filter.measurement_noise_relative == pytest.approx(
        [5 * s for s in calibrated.noise.relative_sigma], rel=1e-6)
    md = (out / "calibration.md").read_text()
    assert "NIS" in md and "lag-1" in md and "trend" in md and (out / "calibration_residuals.png").exists()
    sim = runner.invoke(app, ["simulate", "--config", str(out / "config.yaml"), "--fault", "S1", "--seeds", "1",
                              "--out", str(tmp_path / "sim")])
    assert sim.exit_code == 0, sim.output


def _refused(tmp_path, frame, *args, message):
    path = _write(frame, tmp_path / "in.csv")
    out = tmp_path / "never"
    result = runner.invoke(app, ["calibrate", "--measurements", str(path), "--out", str(out), *args])
    assert result.exit_code == 2, result.output
    for part in message:
        assert part in result.output, result.output
    assert "Traceback" not in result.output
    assert not out.exists()
    return result.output


def test_calibrate_refuses_a_short_file(tmp_path):
    _refused(tmp_path, _healthy_frame(120), message=["120 complete steps", "fewer than the 200"])


def test_calibrate_refuses_a_drifting_gain(tmp_path):
    frame = _healthy_frame()
    frame["q"] *= np.linspace(1.0, 0.96, len(frame))
    output = _refused(tmp_path, frame, message=["q/N drifts by -", "% over the file", "not a healthy recording"])
    import re

    assert abs(float(re.search(r"drifts by (-[0-9.]+) %", output).group(1)) + 4.0) < 0.4


def test_calibrate_refuses_a_step_in_a_gain(tmp_path):
    frame = _healthy_frame()
    frame.loc[350:, "p_o"] *= 1.03
    _refused(tmp_path, frame, message=["(p_o − p_i)/M steps by +3.", "at step 350", "not a healthy recording"])


def test_calibrate_refuses_a_missing_channel(tmp_path):
    _refused(tmp_path, _healthy_frame().drop(columns=["q"]), message=["missing channel column(s): q"])


def test_calibrate_refuses_several_runs_and_takes_one(tmp_path):
    a, b = _healthy_frame(), _healthy_frame()
    a.insert(0, "run", "A")
    b.insert(0, "run", "B")
    both = pd.concat([a, b], ignore_index=True)
    _refused(tmp_path, both, message=["holds 2 runs (A, B)", "--run"])
    result = runner.invoke(app, ["calibrate", "--measurements", str(tmp_path / "in.csv"), "--run", "B",
                                 "--out", str(tmp_path / "one")])
    assert result.exit_code == 0, result.output


def test_calibrate_refuses_a_recorded_fault(tmp_path):
    frame = _healthy_frame()
    frame["true_state"] = ["S0"] * 300 + ["S2"] * 300
    _refused(tmp_path, frame, message=["true_state shows S2 from step 300"])


def test_sweep_is_the_same_at_one_and_two_jobs(tmp_path, monkeypatch):
    """... and a second sweep takes each point's SVM from the trained-SVM cache."""
    from pumpdiag_cli.experiments import pipeline as experiment

    monkeypatch.setenv("PUMPDIAG_CACHE_DIR", str(tmp_path / "cache"))
    trained = []
    real = experiment.train_svm
    monkeypatch.setattr(experiment, "train_svm", lambda *a, **k: trained.append(1) or real(*a, **k))
    args = ["sweep", "--param", "plant.pump.swash_angle_deg=15.3", "--fault", "S4", "--seeds", "4",
            "--calibrate", "--set", "sweep.chunk_seeds=2", "--set", "svm.train_steps_per_state=60",
            "--set", "calibration.healthy_steps=300"]
    one = runner.invoke(app, [*args, "--out", str(tmp_path / "one"), "--keep-chunks"])
    assert len(trained) == 2                                     # the point's config, and calibrated
    two = runner.invoke(app, [*args, "--jobs", "2", "--out", str(tmp_path / "two")])
    assert one.exit_code == 0 and two.exit_code == 0, one.output + two.output
    assert len(trained) == 2 and "from the cache" in two.output
    assert (tmp_path / "one" / "sweep.csv").read_bytes() == (tmp_path / "two" / "sweep.csv").read_bytes()
    sweep = pd.read_csv(tmp_path / "one" / "sweep.csv")
    assert set(sweep["variant"]) == {"uncalibrated", "calibrated"}
    assert len(sweep) == 2 * 4 * 4   # variants × methods (MM, 2 SVM-MM, SVM) × seeds
    summary = pd.read_csv(tmp_path / "one" / "sweep_summary.csv")
    assert {"false_alarm_steps_lo", "false_alarm_steps_hi", "eps_i_median"} <= set(summary.columns)
    # --resume needs no option repeated: a lost chunk is run again from the plan's settings
    first = sorted((tmp_path / "one" / "chunks").glob("*.json"))[0]
    first.unlink()
    first.with_suffix(".csv").unlink()
    resumed = runner.invoke(app, ["sweep", "--out", str(tmp_path / "one"), "--resume"])
    assert resumed.exit_code == 0, resumed.output
    assert "already done" in resumed.output
    assert (tmp_path / "one" / "sweep.csv").read_bytes() == (tmp_path / "two" / "sweep.csv").read_bytes()
    conflict = runner.invoke(app, ["sweep", "--seeds", "5", "--out", str(tmp_path / "one"), "--resume"])
    assert conflict.exit_code == 2 and "--seeds 5 conflicts" in conflict.output and "seeds = 4" in conflict.output


@pytest.mark.parametrize("param, message", [
    ("plant.pump.swash_angle_deg", "expected dotted.key=start:stop:step"),
    ("plant.pump.swash_angle_deg=15.3:14.7:0.1", "the range is inverted: stop 14.7 is below start 15.3"),
    ("plant.pump.swash_angle_deg=50", "plant.pump.swash_angle_deg"),
    ("plant.pump.swash_angel_deg=15", "unknown key"),
])
def test_sweep_refuses_bad_params(tmp_path, param, message):
    result = runner.invoke(app, ["sweep", "--param", param, "--seeds", "2", "--out", str(tmp_path / "s")])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert not (tmp_path / "s").exists()


def test_plant_config_validates():
    with pytest.raises(Exception, match="plant.pump"):
        load_config(None, ["plant.pump.inlet_pressure_mpa=20"])
    with pytest.raises(Exception, match="noise.relative_sigma"):
        load_config(None, ["noise.relative_sigma=[0.01,0.01]"])
