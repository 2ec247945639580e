"""The Python API (``import pumpdiag_cli as pdg``): the documented notebook example runs end to
end and its frames are the CLI's files, byte for byte through the same CSV writer; `train`
with a warm cache trains nothing; importing the package stays light."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest
from helpers import run_cli
from typer.testing import CliRunner

import pumpdiag_cli as pdg
from pumpdiag_cli.cli.app import app
from pumpdiag_cli.errors import ConfigError, InputError
from pumpdiag_cli.experiments import pipeline
from pumpdiag_cli.io.tablefiles import csv_text

SETTINGS = {"svm__train_steps_per_state": 100, "schedule__normal_steps": 40, "schedule__ramp_steps": 60,
            "schedule__fault_steps": 20, "monte_carlo__seeds": 2, "sweep__seeds": 3}
SET = [arg for key, value in SETTINGS.items() for arg in ("--set", f"{key.replace('__', '.')}={value}")]


def invoke(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result


def same_bytes(frame: pd.DataFrame, path) -> bool:
    """The frame, written by the CLI's own CSV writer, is the file the CLI wrote."""
    return csv_text(frame)[0] == path.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def notebook(tmp_path_factory):
    """The README's notebook example, on a short schedule, next to the CLI on the same file."""
    folder = tmp_path_factory.mktemp("api")
    config = pdg.load_config(None, **SETTINGS)
    recording = pdg.simulate(config, "S2", seeds=2)
    recording.to_csv(folder / "recording.csv", index=False)
    models = pdg.train(config)
    result = pdg.diagnose(config, folder / "recording.csv", models)
    cli = invoke("diagnose", *SET, "--measurements", folder / "recording.csv", "--out", folder / "cli",
                 "--no-figures")
    invoke("simulate", *SET, "--fault", "S2", "--seeds", 2, "--out", folder / "sim")
    return config, recording, result, cli, folder


def test_the_notebook_frames_are_the_cli_files(notebook):
    config, recording, result, cli, folder = notebook
    out = folder / "cli"
    assert same_bytes(recording, folder / "sim" / "measurements.csv")
    assert same_bytes(result.alarms, out / "alarms.csv")
    assert same_bytes(result.probabilities, out / "probabilities.csv")
    assert same_bytes(result.metrics, out / "metrics.csv")
    assert same_bytes(result.severity, out / "severity.csv")
    assert same_bytes(result.prognosis, out / "prognosis.csv")
    assert result.summary == json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert result.lines == cli.stdout.strip().splitlines()[:-1]   # the run folder is printed last


def test_the_frames_are_named_by_run(notebook):
    _, _, result, _, _ = notebook
    runs = {"S2_0", "S2_1"}
    for frame in (result.verdicts, result.probabilities, result.severity, result.alarms):
        assert "run" in frame.columns and set(frame["run"]) <= runs
    assert set(result.verdicts["run"]) == runs
    assert set(result.verdicts["method"]) == {"MM", "SVM", "SVM-MM"}


def test_a_warm_cache_trains_nothing(notebook, monkeypatch):
    config = notebook[0]
    trained = []
    real = pipeline.train_svm
    monkeypatch.setattr(pipeline, "train_svm", lambda *a, **k: trained.append(1) or real(*a, **k))
    models = pdg.train(config)
    assert trained == [] and set(models) == {s.key for s in pipeline.model_sets_needed(config)}
    pdg.train(config, cache=False)
    assert len(trained) == len(models)   # without the cache: every set trained again


def test_sweep_is_sweep_alpha_s_table(notebook):
    config, *_, folder = notebook
    frame = pdg.sweep(config, alphas=[0.9, 0.98], faults=["S3"])
    invoke("sweep-alpha", *SET, "--alphas", "0.9,0.98", "--fault", "S3", "--out", folder / "sweep", "--no-figures")
    assert len(frame) == 2 * 3   # α_p × seeds
    assert same_bytes(frame, folder / "sweep" / "sweep.csv")


def test_calibrate_returns_the_config_the_command_writes(notebook, tmp_path):
    config, *_ = notebook
    healthy = pdg.simulate(config, "S0", seeds=1, steps=400)
    healthy.to_csv(tmp_path / "healthy.csv", index=False)
    cal = pdg.calibrate(config, healthy)
    invoke("calibrate", "--measurements", tmp_path / "healthy.csv", "--out", tmp_path / "cal", *SET)
    written = pdg.load_config(tmp_path / "cal" / "config.yaml")
    assert cal.config == written


def test_bad_input_is_a_typed_error_naming_what(notebook):
    config, *_ = notebook
    with pytest.raises(ConfigError, match="monte_carlo.seeds"):
        pdg.load_config(None, monte_carlo__seeds="many")
    with pytest.raises(InputError, match="missing.csv"):
        pdg.diagnose(config, "missing.csv", {})
    with pytest.raises(InputError, match="probabilities='some'"):
        pdg.diagnose(config, pd.DataFrame(), {}, probabilities="some")


def test_importing_the_package_loads_no_heavy_module():
    code = "import sys, pumpdiag_cli as p; print(p.__version__, sorted(m for m in ('pandas', 'sklearn', 'numpy', 'matplotlib') if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    version, loaded = done.stdout.split(" ", 1)
    assert version == pdg.__version__ and loaded.strip() == "[]"


def test_the_monitor_class_gives_the_commands_events(notebook, tmp_path):
    """pdg.Monitor fed the recording's lines in two parts raises the events `pumpdiag monitor`
    prints for the same stream (its filters and alarm logic carried across the calls)."""
    config, recording, *_ , folder = notebook
    stream = recording.assign(pump=recording["scenario"] + "_" + recording["seed"].astype(str))
    stream = stream.iloc[stream.groupby("pump").cumcount().argsort(kind="stable")]   # the two pumps interleaved
    stream.to_csv(tmp_path / "stream.csv", index=False)
    text = (tmp_path / "stream.csv").read_text(encoding="utf-8").splitlines()
    monitor = pdg.Monitor(config, pdg.train(config))
    half = len(text) // 2
    events = monitor.feed(text[:half]) + monitor.feed("\n".join(text[half:]))
    assert set(monitor.pumps) == {"S2_0", "S2_1"} and any(e["event"] == "alarm_raised" for e in events)
    cli = run_cli(["monitor", "--source", tmp_path / "stream.csv", *SET, "-q"])
    assert cli.returncode == 0, cli.stderr
    printed = [json.loads(line) for line in cli.stdout.splitlines()]
    alarms = ("alarm_raised", "held_changed", "alarm_cleared")
    assert [e for e in events if e["event"] in alarms] == [e for e in printed if e["event"] in alarms]
