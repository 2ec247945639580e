"""Bad input at every boundary: configs, --set overrides, measurement files, --units,
model files. Each must end in ``error: <message naming the culprit>`` and exit code 2,
never a traceback; good-but-awkward input (other units, missing cells) must still work.
"""

from __future__ import annotations

import collections
import json
import time
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from helpers import assert_error, manifest_paths
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import Config, load_config, parse_yaml, validate
from pumpdiag_cli.errors import ConfigError
from pumpdiag_cli.experiments import limits
from pumpdiag_cli.experiments.pipeline import diagnose, single_model_set
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.io import measurementfiles, modelfiles, runfolder, tablefiles
from pumpdiag_cli.report import tables
from pumpdiag_cli.units import CHANNELS, from_internal

#: Keeps SVM training cheap; a model file stores a config fingerprint, so every diagnose
#: with the session model passes the same override.
FAST = ["--set", "svm.train_steps_per_state=100"]
FAST_CONFIG = load_config(None, ["svm.train_steps_per_state=100"])

runner = CliRunner()


@pytest.fixture(autouse=True)
def _no_debug(monkeypatch):
    """PUMPDIAG_DEBUG would turn the error messages under test into tracebacks."""
    monkeypatch.delenv("PUMPDIAG_DEBUG", raising=False)


def invoke(*args: str):
    return runner.invoke(app, [str(a) for a in args])


# ====================================================================== 1. configs

def _ONLY(fault: str) -> str:
    """The scenarios of a one-fault catalogue."""
    return f"scenarios: {{single: [{fault}], pairs: [], unknown: {{}}}}\n"


BAD_CONFIGS = {
    # id: (YAML text, needles the message must contain)
    "misspelt-key": ("noise: {relative_sigm: 0.01}\n", ["noise.relative_sigm", "unknown key"]),
    "negative-noise": ("noise: {relative_sigma: -0.01}\n", ["noise.relative_sigma", "greater than 0"]),
    "alpha-above-1": ("diagnosis: {alpha_p: [1.5]}\n", ["diagnosis.alpha_p", "less than or equal to 1"]),
    "alpha-not-a-list": ("diagnosis: {alpha_p: 1.5}\n", ["diagnosis.alpha_p", "valid list"]),
    "threshold-1": ("diagnosis: {threshold: 1.0}\n", ["diagnosis.threshold", "less than 1"]),
    "string-for-number": ("pump: {speed_rpm: fast}\n", ["pump.speed_rpm", "valid number"]),
    "inlet-above-outlet": ("pump: {inlet_pressure_mpa: 20}\n", ["outlet_pressure_mpa must exceed inlet_pressure_mpa"]),
    "unknown-section": ("pumpp: {speed_rpm: 5000}\n", ["pumpp", "unknown key"]),
    "scenario-not-in-catalogue": ("scenarios: {single: [S1, S9]}\n", ["scenarios.single", "'S9'", "not a fault"]),
    "pair-not-in-catalogue": ("scenarios: {pairs: [[S1, S9]]}\n", ["scenarios.pairs", "'S9'"]),
    "fault-key-path": ('faults: {"../x": {name: x, change: {d_stroke: -0.01}}}\n', ["fault key '../x'", "path separators"]),
    "fault-key-reserved": ("faults: {S0: {name: x, change: {d_stroke: -0.01}}}\n", ["fault key 'S0'", "reserved"]),
    "fault-missing-name": ("faults: {S1: {change: {d_stroke: -0.01}}}\n", ["faults.S1.name", "required key is missing"]),
    "floor-too-large": ("diagnosis: {floor: 0.25}\n", ["diagnosis.floor", "less than 0.2"]),
    "malformed-yaml": ("noise: {relative_sigma: [0.01}\n", ["not valid YAML", "line 1"]),
    "tab-indent": ("noise:\n\trelative_sigma: 0.01\n", ["not valid YAML", "line 2"]),
    "impossible-date": ("noise: {relative_sigma: 2001-13-45}\n", ["not valid YAML", "month must be in 1..12"]),
    "bad-int-tag": ("schedule: {normal_steps: !!int abc}\n", ["not valid YAML"]),
    "unhashable-key": ("? [a, b]\n: 1\n", ["not valid YAML", "unhashable key"]),
    "python-tag": ('noise: !!python/object/apply:os.system ["echo hi"]\n',
                   ["refused", "python/object/apply:os.system", "never executed"]),
    "top-level-list": ("- noise\n", ["top level must be a mapping", "list"]),
    # issue 12: D5 duplicates, D8 impossible changes, D10 YAML that does not mean what it says, D16 the floor
    "D5-duplicate-alpha": ("diagnosis: {alpha_p: [0.95, 0.95]}\n", ["diagnosis.alpha_p", "0.95 is listed twice"]),
    "D5-duplicate-scenario": ("scenarios: {single: [S1, S1]}\n", ["scenarios.single", "'S1' is listed twice"]),
    "D5-duplicate-pair": ("scenarios: {pairs: [[S1, S2], [S1, S2]]}\n", ["scenarios.pairs", "'S1+S2' is listed twice"]),
    "D8-no-plungers-left": ("faults: {S3: {name: x, change: {d_plungers: -9}}}\n" + _ONLY("S3"),
                            ["faults.S3.change", "z + Δz = 0 plungers", "at least 1"]),
    "D8-swash-angle": ("faults: {S1: {name: x, change: {d_swash_angle_deg: -15}}}\n" + _ONLY("S1"), ["faults.S1.change", "(0°, 90°)"]),
    "D8-outlet-below-inlet": ("faults: {S2: {name: x, change: {d_outlet_pressure_mpa: -15.8}}}\n" + _ONLY("S2"),
                              ["faults.S2.change", "must exceed the inlet pressure 0.28 MPa"]),
    "D8-negative-stroke": ("faults: {S4: {name: x, change: {d_stroke: -0.3}}}\n" + _ONLY("S4"), ["faults.S4.change", "stroke", "positive"]),
    "D8-unknown-fault": ("scenarios: {unknown: {U1: {d_swash_angle_deg: 80}}}\n", ["scenarios.unknown.U1", "(0°, 90°)"]),
    "D8-combined-pair": ("faults:\n  S1: {name: a, change: {d_swash_angle_deg: -8}}\n  S2: {name: b, change: {d_swash_angle_deg: -8}}\n"
                         "scenarios: {single: [S1, S2], pairs: [[S1, S2]], unknown: {}}\n",
                         ["combined state S1+S2", "γ + Δγ = -1°"]),
    "D10-duplicate-key": ("noise:\n  relative_sigma: 0.01\n  relative_sigma: 0.02\n",
                          ["line 3", "duplicate key 'relative_sigma' (also at line 2)"]),
    "D10-duplicate-section": ("noise: {relative_sigma: 0.01}\nnoise: {relative_sigma: 0.02}\n", ["duplicate key 'noise'"]),
    "D10-yes-is-not-a-number": ("noise: {relative_sigma: yes}\n", ["noise.relative_sigma", "valid number"]),
    "D10-true-is-not-an-integer": ("pump: {plungers: true}\n", ["pump.plungers", "valid integer"]),
    "D12-no-single-scenario": ("scenarios: {single: []}\n", ["scenarios.single", "at least 1 item"]),
    "D16-floor-above-threshold": ("diagnosis: {floor: 0.19}\n",
                                  ["diagnosis.floor 0.19 with 5 states", "at 1 − 0.19·4 = 0.24", "not above diagnosis.threshold 0.95"]),
    "D7-alpha-grid-too-fine": ("sweep: {start: 0.0, stop: 1.0, step: 1.0e-9}\n", ["sweep", "grid points; at most 10,001"]),
}


@pytest.mark.parametrize("text, needles", list(BAD_CONFIGS.values()), ids=list(BAD_CONFIGS))
def test_bad_config_file(tmp_path, text, needles):
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    result = invoke("simulate", "--seeds", 1, "--fault", "S1", "--config", path, "--out", out)
    stderr = assert_error(result, 2, *needles)
    assert str(path) in stderr  # names the file
    assert not out.exists()     # validated before any work starts


BAD_OVERRIDES = {
    "no-equals": (["noise.relative_sigma"], ["--set 'noise.relative_sigma'", "expected dotted.key=value"]),
    "empty-key": (["=1"], ["--set '=1'", "dotted names"]),
    "empty-part": (["noise..relative_sigma=1"], ["dotted names"]),
    "unknown-key": (["noise.relative_sigm=0.1"], ["noise.relative_sigm", "unknown key", "--set overrides"]),
    "unknown-section": (["bogus.x=1"], ["bogus", "unknown key"]),
    "section-as-value": (["noise=1"], ["noise", "valid dictionary"]),
    "key-below-a-value": (["noise.relative_sigma.x=1"], ["noise.relative_sigma is not a section"]),
    "bad-value": (["diagnosis.alpha_p=[1.5]"], ["diagnosis.alpha_p", "less than or equal to 1"]),
    "malformed-value": (["noise.relative_sigma=[1"], ["--set 'noise.relative_sigma=[1'", "not valid YAML"]),
    "impossible-date": (["noise.relative_sigma=2001-13-45"], ["not valid YAML", "month must be in 1..12"]),
    "python-tag": (['noise.relative_sigma=!!python/object/apply:os.system ["echo hi"]'],
                   ["refused", "python/object/apply:os.system"]),
}


@pytest.mark.parametrize("overrides, needles", list(BAD_OVERRIDES.values()), ids=list(BAD_OVERRIDES))
def test_bad_set_override(tmp_path, overrides, needles):
    args = [a for o in overrides for a in ("--set", o)]
    out = tmp_path / "out"
    result = invoke("simulate", "--seeds", 1, "--fault", "S1", *args, "--out", out)
    assert_error(result, 2, *needles)
    assert not out.exists()


def test_override_into_a_non_section_of_a_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("noise: 5\n", encoding="utf-8")
    result = invoke("simulate", "--seeds", 1, "--fault", "S1", "--config", path,
                    "--set", "noise.relative_sigma=0.01", "--out", tmp_path / "out")
    assert_error(result, 2, "--set 'noise.relative_sigma=0.01'", "noise is not a section")


def test_missing_config_file(tmp_path):
    path = tmp_path / "nope.yaml"
    result = invoke("simulate", "--seeds", 1, "--fault", "S1", "--config", path, "--out", tmp_path / "out")
    assert_error(result, 2, "config file not found", str(path))


def test_config_that_is_a_folder(tmp_path):
    result = invoke("simulate", "--seeds", 1, "--fault", "S1", "--config", tmp_path, "--out", tmp_path / "out")
    assert_error(result, 2, f"config file {tmp_path} cannot be read")


def test_config_not_utf8(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("noise: {relative_sigma: 0.01}  # \xe9\n".encode("latin-1"))
    result = invoke("simulate", "--seeds", 1, "--fault", "S1", "--config", path, "--out", tmp_path / "out")
    assert_error(result, 2, str(path), "cannot be read", "UnicodeDecodeError")


def test_python_tag_is_never_executed(tmp_path):
    marker = tmp_path / "EXECUTED"
    for cmd in ("os.system", "subprocess.call"):
        path = tmp_path / "evil.yaml"
        path.write_text(f'noise: !!python/object/apply:{cmd} ["touch {marker}"]\n', encoding="utf-8")
        result = invoke("simulate", "--seeds", 1, "--fault", "S1", "--config", path, "--out", tmp_path / "out")
        assert_error(result, 2, "refused", cmd)
        result = invoke("simulate", "--seeds", 1, "--fault", "S1", "--out", tmp_path / "out",
                        "--set", f'noise.relative_sigma=!!python/object/apply:{cmd} ["touch {marker}"]')
        assert_error(result, 2, "refused", cmd)
    assert not marker.exists()


def test_bad_fault_option(tmp_path):
    result = invoke("simulate", "--seeds", 1, "--fault", "../S1", "--out", tmp_path / "out")
    assert_error(result, 2, "--fault '../S1'", "not a scenario", "S1+S2")


# ====================================================================== 2. measurement files

@pytest.fixture(scope="session")
def model_path(tmp_path_factory) -> Path:
    """One cheap SVM model file for the whole session (train-svm through the CLI)."""
    out = tmp_path_factory.mktemp("model")
    result = invoke("train-svm", *FAST, "--out", out)
    assert result.exit_code == 0, result.output
    path = out / "svm.skops"
    assert path.is_file()
    return path


@pytest.fixture(scope="session")
def s1_y() -> np.ndarray:
    """Simulated S1 measurements (2 seeds × 400 steps × 5), internal units."""
    return simulate(FAST_CONFIG, single_fault(FAST_CONFIG, "S1"), [0, 1])


def base_frame(s1_y: np.ndarray, steps: int = 60) -> pd.DataFrame:
    frame = pd.DataFrame(s1_y[0, :steps], columns=list(CHANNELS))
    frame.insert(0, "time", np.round(np.arange(steps) * 0.1, 3))
    return frame


def _set(frame: pd.DataFrame, row: int, column: str, value) -> pd.DataFrame:
    frame = frame.astype({column: object})
    frame.loc[row, column] = value
    return frame


def _with(frame: pd.DataFrame, column: str, values, at: int = 0) -> pd.DataFrame:
    frame = frame.copy()
    frame.insert(at, column, values)
    return frame


# Each case: (how to build the file from the base frame, extra CLI args, needles, names the file).
# A builder returns a DataFrame (written as CSV), a str (written as text) or bytes.
BAD_MEASUREMENTS = {
    "missing-channel": (lambda f: f.drop(columns=["q"]), [], ["missing channel column(s): q"], True),
    "misspelt-channel": (lambda f: f.rename(columns={"p_o": "p_0"}), [],
                         ["missing channel column(s): p_o", "did you mean 'p_0'?"], True),
    "non-numeric-cell": (lambda f: _set(f, 7, "M", "abc"), [], ["row 8, column M", "'abc' is not a number"], True),
    "infinite-cell": (lambda f: _set(f, 4, "q", "1e400"), [], ["row 5, column q", "infinite"], True),
    "constant-channel": (lambda f: f.assign(p_i=0.28), [], ["column p_i is constant (0.28 MPa)"], True),
    "all-nan-channel": (lambda f: f.assign(p_i=np.nan), [], ["column p_i has no values"], True),
    "duplicate-times": (lambda f: _set(f, 10, "time", 0.9), [], ["row 11, column time", "duplicate time 0.9"], True),
    "non-monotonic-times": (lambda f: _set(f, 10, "time", 0.05), [], ["row 11, column time", "not monotonic"], True),
    "non-numeric-time": (lambda f: _set(f, 5, "time", "noon"), [], ["row 6, column time", "not a number"], True),
    "backwards-step": (lambda f: _with(f, "step", [*range(59), 0]), [], ["row 60, column step", "not monotonic"], True),
    "too-few-steps": (lambda f: f.iloc[:20], [], ["20 steps", "fewer than the 30"], True),
    "short-run": (lambda f: _with(f, "run", ["a"] * 40 + ["b"] * 20), [], ["run b", "20 steps"], True),
    "negative-speed": (lambda f: _set(f, 4, "N", -5.0), [], ["row 5, column N", "negative value -5 r/min"], True),
    "negative-pressure": (lambda f: _set(f, 4, "p_o", -16.0), [], ["row 5, column p_o", "negative value -16"], True),
    "negative-pressure-in-bar": (lambda f: _set(f.assign(p_o=f["p_o"] * 10), 4, "p_o", -160.0), ["--units", "p_o=bar"],
                                 ["row 5, column p_o", "negative value -160 bar"], True),
    "duplicate-column": (lambda f: f.assign(x=f["q"]).rename(columns={"x": "q"}), [],
                         ["column(s) q appear more than once"], True),
    "semicolon-separated": (lambda f: f.to_csv(index=False, sep=";"), [], ["missing channel", "';'-separated"], True),
    "run-id-path": (lambda f: _with(f, "run", "../evil"), [], ["column run", "run id '../evil' is not allowed"], True),
    "empty-run-id": (lambda f: _set(_with(f, "run", "a"), 5, "run", np.nan), [], ["row 6, column run", "empty cell"], True),
    "scenario-path": (lambda f: _with(_with(f, "scenario", "../x"), "seed", 0, 1), [],
                      ["column scenario", "'../x' is not allowed"], True),
    "empty-scenario": (lambda f: _set(_with(_with(f, "scenario", "S1"), "seed", 0, 1), 5, "scenario", np.nan), [],
                       ["row 6, column scenario", "empty cell"], True),
    "fractional-seed": (lambda f: _set(_with(_with(f, "scenario", "S1"), "seed", 0, 1), 3, "seed", 1.5), [],
                        ["row 4, column seed", "not a whole number"], True),
    "empty-true-state": (lambda f: _set(_with(f, "true_state", "S0"), 5, "true_state", np.nan), [],
                         ["row 6, column true_state", "empty cell"], True),
    "never-normal": (lambda f: _with(f, "true_state", "S1"), [], ["true_state never shows the normal state S0"], True),
    "non-numeric-ramp": (lambda f: _set(_with(f, "ramp", 0.0), 2, "ramp", "x"), [], ["row 3, column ramp"], True),
    "unknown-unit": (lambda f: f, ["--units", "p_o=furlong"], ["--units", "unknown unit 'furlong' for channel p_o", "bar"], False),
    "unit-of-wrong-quantity": (lambda f: f, ["--units", "q=bar"], ["unknown unit 'bar' for channel q", "L/min"], False),
    "unknown-unit-channel": (lambda f: f, ["--units", "x=bar"], ["--units", "unknown channel 'x'"], False),
    "malformed-units": (lambda f: f, ["--units", "p_o"], ["--units 'p_o'", "expected CHANNEL=UNIT"], False),
    "malformed-units-empty": (lambda f: f, ["--units", "p_o="], ["--units 'p_o='", "expected CHANNEL=UNIT"], False),
    "empty-file": (lambda f: "", [], ["the file is empty"], True),
    "blank-lines": (lambda f: "\n\n\n", [], ["cannot be read as a table", "EmptyDataError"], True),
    "header-only": (lambda f: "time,N,M,p_i,p_o,q\n", [], ["the file has no data rows"], True),
    "ragged-rows": (lambda f: "time,N,M,p_i,p_o,q\n1,2,3,4,5,6\n1,2,3,4,5,6,7,8\n", [],
                    ["row 2 (line 3) has 8 fields but the header has 6"], True),
    "not-utf8": (lambda f: "time,N,M,p_i,p_o,q\n\xe9,1,2,3,4,5\n".encode("latin-1"), [],
                 ["line 2 is not UTF-8", "0xe9", "save the file as UTF-8"], True),
}


def _write(path: Path, content) -> None:
    if isinstance(content, pd.DataFrame):
        content.to_csv(path, index=False)
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")


@pytest.mark.parametrize("build, extra, needles, names_file", list(BAD_MEASUREMENTS.values()), ids=list(BAD_MEASUREMENTS))
def test_bad_measurement_file(tmp_path, model_path, s1_y, build, extra, needles, names_file):
    path = tmp_path / "bad.csv"
    _write(path, build(base_frame(s1_y)))
    result = invoke("diagnose", "--model", model_path, "--measurements", path, *FAST, *extra, "--out", tmp_path / "out")
    stderr = assert_error(result, 2, *needles)
    if names_file:
        assert str(path) in stderr
    assert not (tmp_path / "out" / "probabilities.csv").exists()


def test_measurement_file_does_not_exist(tmp_path, model_path):
    path = tmp_path / "nothere.csv"
    result = invoke("diagnose", "--model", model_path, "--measurements", path, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, "measurement file not found", str(path))


def test_measurement_file_is_a_folder(tmp_path, model_path):
    result = invoke("diagnose", "--model", model_path, "--measurements", tmp_path, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, "measurement file is not a file", str(tmp_path))


def test_bad_parquet(tmp_path, model_path, s1_y):
    garbage = tmp_path / "bad.parquet"
    garbage.write_text("not parquet", encoding="utf-8")
    result = invoke("diagnose", "--model", model_path, "--measurements", garbage, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, str(garbage), "cannot be read as a table")
    misspelt = tmp_path / "misspelt.parquet"
    base_frame(s1_y).rename(columns={"p_o": "p_0"}).to_parquet(misspelt)  # validated like a CSV
    result = invoke("diagnose", "--model", model_path, "--measurements", misspelt, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, str(misspelt), "did you mean 'p_0'?")


# ====================================================================== 3. config fuzzing

_DEFAULT = Config().model_dump(mode="json")
_RAW = "__PUMPDIAG_RAW_YAML__"
#: Raw YAML put where a value was: tags, anchors, dates and numbers YAML itself may choke on.
_RAW_SNIPPETS = ["2001-13-45", "2001-02-30", "2001-02-29", "1999-00-10", "!!int abc", "!!int 1.5", "!!float x",
                 "!!timestamp 2001-02-30T25:00:00", "!!binary '@@'", "!!set {a, b}",
                 "!!timestamp 2020-01-01", "!!python/name:os.system", "!!python/object/apply:os.getcwd []",
                 "!custom 1", "&a [*a]", ".inf", "-.inf", ".nan", "1e999", "0x1F", "0o17", "~", "[", "{a: 1",
                 "'unterminated", "\"\\x\"", "*undefined", "{[a]: 1}", "1_000", "+12", "null", "{a: 1, a: 2}"]
_values = st.one_of(
    st.none(), st.booleans(), st.integers(-10**20, 10**20),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.lists(st.one_of(st.floats(-5, 5), st.text(max_size=3), st.integers()), max_size=4),
    st.dictionaries(st.text(max_size=6), st.integers(), max_size=3),
    st.sets(st.integers(0, 5), max_size=3), st.binary(max_size=4), st.dates(),
    st.just(_RAW),
)
_mutation = st.tuples(
    st.sampled_from(["retype", "negate", "delete", "add", "rename", "raw"]),
    st.lists(st.integers(0, 50), min_size=1, max_size=5),   # picks a nested path
    _values,
    st.text(min_size=1, max_size=10),                       # a new key
)


def _walk(data, choice):
    """Follow ``choice`` into ``data`` (dicts by key, lists by index): (container, key) or (data, None)."""
    node, key = data, None
    for pick in choice:
        container = node if key is None else node[key]
        if isinstance(container, dict) and container:
            node, key = container, list(container)[pick % len(container)]
        elif isinstance(container, list) and container:
            node, key = container, pick % len(container)
        else:
            break
    return node, key


def _apply(data: dict, mutation) -> None:
    kind, choice, value, new_key = mutation
    node, key = _walk(data, choice)
    if key is None:
        node[new_key] = value
        return
    old = node[key]
    if kind == "raw":  # replaced by a raw YAML snippet once dumped
        node[key] = _RAW
    elif kind == "retype":
        node[key] = value
    elif kind == "negate":
        if isinstance(old, bool):
            node[key] = not old
        elif isinstance(old, (int, float)):
            node[key] = -old if old else -1
        else:
            node[key] = value
    elif kind == "delete" and isinstance(node, dict):
        del node[key]
    elif kind == "delete":
        node.pop(key)
    elif kind == "add" and isinstance(node[key], dict):
        node[key][new_key] = value
    elif kind == "add" and isinstance(node[key], list):
        node[key].append(value)
    elif kind == "rename" and isinstance(node, dict):
        node[new_key] = node.pop(key)
    else:
        node[key] = value


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=st.lists(_mutation, min_size=1, max_size=4), raw=st.sampled_from(_RAW_SNIPPETS))
def test_mutated_config_is_a_config_or_a_config_error(mutations, raw):
    data = json.loads(json.dumps(_DEFAULT))  # a deep copy
    for mutation in mutations:
        _apply(data, mutation)
    try:
        text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
    except yaml.YAMLError:
        return  # not representable as YAML: nothing a user could write
    text = text.replace(_RAW, raw)
    try:
        config = validate(parse_yaml(text, "fuzz.yaml"), "fuzz.yaml")
    except ConfigError as exc:
        message = str(exc)
        assert message and "Traceback" not in message
        assert "fuzz.yaml" in message
    else:
        assert isinstance(config, Config)
        # a config that validates is usable: its dump reloads to the same config
        assert validate(parse_yaml(yaml.safe_dump(config.model_dump(mode="json")), "again"), "again") == config


def test_unmutated_default_round_trips(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(_DEFAULT), encoding="utf-8")
    assert load_config(path) == Config()


# ====================================================================== 4. round trips

def _probabilities(path: Path) -> pd.DataFrame:
    frame = pd.read_csv(path)
    if "run" in frame:   # a file's runs are reported as run <scenario>_<seed>
        parts = frame["run"].str.rsplit("_", n=1, expand=True)
        frame["scenario"], frame["seed"] = parts[0], parts[1].astype(int)
    return frame.sort_values(["seed", "method", "alpha_p", "step"], kind="stable").reset_index(drop=True)


def test_units_round_trip_matches_direct_diagnosis(tmp_path, model_path, s1_y):
    seeds = [0, 1]
    steps = s1_y.shape[1]
    frame = pd.DataFrame({"scenario": "S1", "seed": np.repeat(seeds, steps), "step": np.tile(np.arange(steps), 2)})
    units = {"N": "r/min", "M": "N·m", "p_i": "bar", "p_o": "bar", "q": "m3/s"}
    for c, name in enumerate(CHANNELS):
        frame[name] = from_internal(s1_y[..., c].reshape(-1), name, units[name])
    assert frame["p_o"].iloc[0] > 100 and frame["q"].iloc[0] < 1e-3  # really bar and m³/s
    path = tmp_path / "s1_bar_m3s.csv"
    frame.to_csv(path, index=False, float_format="%.17g")
    out = tmp_path / "out"
    result = invoke("diagnose", "--measurements", path, "--units", "p_i=bar", "--units", "p_o=bar",
                    "--units", "q=m3/s", "--model", model_path, *FAST, "--out", out)
    assert result.exit_code == 0, result.output

    models = modelfiles.load_models(model_path, FAST_CONFIG)
    model_set = single_model_set(FAST_CONFIG)
    d = diagnose(FAST_CONFIG, s1_y, model_set, models[model_set.key]["model"], FAST_CONFIG.diagnosis.alpha_p)
    expected = tables.probabilities_frame("S1", seeds, d, FAST_CONFIG.diagnosis.threshold)
    expected = expected.sort_values(["seed", "method", "alpha_p", "step"], kind="stable").reset_index(drop=True)
    got = _probabilities(out / "probabilities.csv")

    assert len(got) == len(expected) == 2 * steps * (2 + len(FAST_CONFIG.diagnosis.alpha_p))
    p_cols = [f"p_{s}" for s in model_set.states]
    for col in ("scenario", "seed", "step", "method"):
        assert got[col].astype(str).tolist() == expected[col].astype(str).tolist()
    np.testing.assert_allclose(got["alpha_p"], expected["alpha_p"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[p_cols].to_numpy(), expected[p_cols].to_numpy(), rtol=0, atol=1e-9)
    assert got["state"].tolist() == expected["state"].tolist()
    assert not got["missing"].any()


def test_hand_written_csv_in_bar_and_lmin(tmp_path, model_path):
    # 60 plain-number rows near the operating point: 5000 r/min, 3.5 N·m, 2.8 / 160 bar, 7.03 L/min.
    lines = ["time,N,M,p_i,p_o,q"]
    for k in range(60):
        w = ((k * 7) % 11 - 5) / 5.0  # a deterministic wiggle in [-1, 1]
        lines.append(f"{k * 0.05:.2f},{5000 + 40 * w:.1f},{3.50 + 0.03 * w:.3f},{2.80 - 0.02 * w:.3f},"
                     f"{160.0 + 1.5 * w:.2f},{7.03 - 0.06 * w:.3f}")
    path = tmp_path / "hand.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "out"
    result = invoke("diagnose", "--measurements", path, "--units", "p_i=bar", "--units", "p_o=bar",
                    "--units", "q=L/min", "--model", model_path, *FAST, "--out", out)
    assert result.exit_code == 0, result.output
    probs = pd.read_csv(out / "probabilities.csv")
    p_cols = [c for c in probs.columns if c.startswith("p_")]
    assert p_cols == [f"p_{s}" for s in FAST_CONFIG.states]
    assert len(probs) == 60 * (2 + len(FAST_CONFIG.diagnosis.alpha_p))
    p = probs[p_cols].to_numpy()
    assert np.isfinite(p).all()
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-6)


# ====================================================================== 5. model files

def test_model_with_untrusted_type_is_refused(tmp_path, model_path, s1_y):
    import skops.io as sio

    counter = tmp_path / "counter.skops"
    sio.dump({"payload": collections.Counter(a=1)}, counter)
    assert "collections.Counter" in sio.get_untrusted_types(file=counter)  # skops does not trust it

    # a real pumpdiag model file with one foreign object slipped in
    sets = modelfiles.load_models(model_path, FAST_CONFIG)
    tampered = tmp_path / "bad.skops"
    sio.dump({"format": modelfiles.MODEL_FORMAT, "format_version": modelfiles.MODEL_FORMAT_VERSION,
              "fingerprint": modelfiles.config_fingerprint(FAST_CONFIG), "sets": sets,
              "extra": collections.Counter(a=1)}, tampered)
    measurements = tmp_path / "m.csv"
    base_frame(s1_y).to_csv(measurements, index=False)
    result = invoke("diagnose", "--model", tampered, "--measurements", measurements, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, str(tampered), "collections.Counter", "not on pumpdiag's trusted list", "refusing")
    assert not (tmp_path / "out" / "probabilities.csv").exists()


def _zip(path: Path, members: dict[str, str]) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, text in members.items():
            z.writestr(name, text)
    return path


def _bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _skops(path: Path, obj) -> Path:
    import skops.io as sio

    sio.dump(obj, path)
    return path


BAD_MODELS = {
    "garbage": (lambda p: _bytes(p, b"this is not a zip file\n" * 10), ["is not a skops model file", "BadZipFile"]),
    "empty": (lambda p: _bytes(p, b""), ["is not a skops model file"]),
    "zip-without-schema": (lambda p: _zip(p, {"a.txt": "x"}), ["is not a skops model file"]),
    "zip-bad-json": (lambda p: _zip(p, {"schema.json": "{not json"}), ["is not a skops model file"]),
    "zip-schema-a-list": (lambda p: _zip(p, {"schema.json": "[1, 2]"}), ["is not a skops model file"]),
    "zip-schema-no-protocol": (lambda p: _zip(p, {"schema.json": '{"__class__": "dict"}'}), ["is not a skops model file"]),
    "not-pumpdiag": (lambda p: _skops(p, [1, 2, 3]), ["is not a pumpdiag model file"]),
    "wrong-version": (lambda p: _skops(p, {"format": modelfiles.MODEL_FORMAT, "format_version": 99}), ["format version 99"]),
    "no-sets": (lambda p: _skops(p, {"format": modelfiles.MODEL_FORMAT, "format_version": modelfiles.MODEL_FORMAT_VERSION,
                                     "fingerprint": modelfiles.config_fingerprint(FAST_CONFIG)}),
                ["is not a pumpdiag model file", "model sets"]),
    "sets-without-models": (lambda p: _skops(p, {"format": modelfiles.MODEL_FORMAT, "format_version": modelfiles.MODEL_FORMAT_VERSION,
                                                 "fingerprint": modelfiles.config_fingerprint(FAST_CONFIG),
                                                 "sets": {"S0": {"states": ["S0"], "model": 3}}}),
                            ["is not a pumpdiag model file", "model sets"]),
}


@pytest.mark.parametrize("build, needles", list(BAD_MODELS.values()), ids=list(BAD_MODELS))
def test_bad_model_file(tmp_path, build, needles):
    path = tmp_path / "bad.skops"
    build(path)
    assert path.is_file()
    result = invoke("diagnose", "--model", path, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, str(path), *needles)


def test_model_file_not_found(tmp_path):
    path = tmp_path / "nothere.skops"
    result = invoke("diagnose", "--model", path, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, "model file not found", str(path))


@pytest.mark.parametrize("other", [["--set", "svm.C=3.0"], ["--set", "noise.relative_sigma=0.02"]],
                         ids=["svm.C", "noise"])
def test_model_for_another_config_is_refused(tmp_path, model_path, s1_y, other):
    measurements = tmp_path / "m.csv"
    base_frame(s1_y).to_csv(measurements, index=False)
    result = invoke("diagnose", "--model", model_path, "--measurements", measurements, *FAST, *other,
                    "--out", tmp_path / "out")
    assert_error(result, 2, str(model_path), "trained for another configuration", "train-svm")


# ====================================================================== 6. missing data

def test_missing_cells_are_diagnosed_and_marked(tmp_path, model_path, s1_y):
    frame = base_frame(s1_y, steps=80)
    holes = {10: ["M"], 20: ["p_o", "q"], 21: ["N"], 35: ["p_i"], 50: list(CHANNELS), 79: ["q"]}
    lines = [",".join(frame.columns)]
    for k, row in frame.iterrows():  # by hand, so the holes are truly empty cells
        cells = [f"{row['time']:g}"] + ["" if name in holes.get(k, []) else repr(float(row[name])) for name in CHANNELS]
        lines.append(",".join(cells))
    path = tmp_path / "holes.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    assert ",,,,," in path.read_text()  # the all-empty row

    out = tmp_path / "out"
    result = invoke("diagnose", "--measurements", path, "--model", model_path, *FAST, "--out", out)
    assert result.exit_code == 0, result.output
    probs = pd.read_csv(out / "probabilities.csv")
    p = probs[[f"p_{s}" for s in FAST_CONFIG.states]].to_numpy()
    assert np.isfinite(p).all()
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-6)
    n_methods = 2 + len(FAST_CONFIG.diagnosis.alpha_p)
    assert len(probs) == 80 * n_methods
    for (method, alpha), part in probs.groupby(["method", "alpha_p"]):
        assert sorted(part.loc[part["missing"].astype(bool), "step"].tolist()) == sorted(holes), (method, alpha)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["missing_steps"] == len(holes)


def test_refused_measurements_leave_no_run_folder(tmp_path):
    from typer.testing import CliRunner

    from pumpdiag_cli.cli.app import app

    bad = tmp_path / "bad.csv"
    bad.write_text("N,M,p_i,p_o\n" + "5000,3.5,0.28,16\n" * 40)
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["diagnose", "--measurements", str(bad), "--out", str(out)])
    assert result.exit_code == 2 and "q" in result.stderr
    assert not out.exists()


def test_channel_with_a_single_value_is_refused(tmp_path):
    from pumpdiag_cli.errors import InputError
    from pumpdiag_cli.io.measurementfiles import read_measurements

    rows = ["N,M,p_i,p_o,q"] + [f"{5000 + i},{3.5 + 0.01 * i},{'' if i else 0.28},{16 + 0.01 * i},{7 + 0.01 * i}"
                                for i in range(40)]
    path = tmp_path / "one.csv"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(InputError, match="p_i has a single value"):
        read_measurements(path)


# ====================================================================== 7. issue 12: hostile inputs, cause by cause

def _csv_lines(s1_y: np.ndarray, steps: int = 40, fmt=lambda k, row: ",".join(f"{v:.6g}" for v in row)) -> str:
    lines = ["time,N,M,p_i,p_o,q"] + [f"{k * 0.1:.1f}," + fmt(k, s1_y[0, k]) for k in range(steps)]
    return "\n".join(lines) + "\n"


# D1: a row whose field count differs from the header is refused, naming the row and both counts
RAGGED = {
    "thousands-separator": (lambda y: _csv_lines(y, fmt=lambda k, r: f"{r[0]:,.1f},{r[1]:.4f},{r[2]:.4f},{r[3]:.3f},{r[4]:.3f}"),
                            ["row 1 (line 2) has 7 fields but the header has 6", "'5,0", "' looks like a number with a "
                             "thousands separator"]),
    "decimal-commas": (lambda y: _csv_lines(y, fmt=lambda k, r: ",".join(f"{v:.2f}".replace(".", ",") for v in r))
                       .replace("0.0,", "0,", 1).replace("\n0.", "\n0,"),
                       ["row 1 (line 2) has 11 fields but the header has 6", "decimal commas"]),
    "trailing-comma": (lambda y: _csv_lines(y).replace("\n", ",\n").replace("q,\n", "q\n"),
                       ["row 1 (line 2) has 7 fields but the header has 6", "every row ends with a comma"]),
    "short-row": (lambda y: _csv_lines(y).replace("\n0.3,", "\n", 1).replace(",", ",", 1),
                  ["has 5 fields but the header has 6"]),
}


@pytest.mark.parametrize("build, needles", list(RAGGED.values()), ids=list(RAGGED))
def test_D1_ragged_rows_are_refused_not_shifted(tmp_path, s1_y, build, needles):
    path = tmp_path / "bad.csv"
    path.write_text(build(s1_y), encoding="utf-8")
    result = invoke("diagnose", "--measurements", path, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, str(path), *needles)
    assert not (tmp_path / "out").exists()


def _reordered_config(tmp_path: Path) -> Path:
    data = Config().model_dump(mode="json")
    data["faults"] = {k: data["faults"][k] for k in ("S2", "S1", "S3", "S4")}
    data["svm"]["train_steps_per_state"] = 100
    path = tmp_path / "reordered.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def test_D2_a_model_for_another_fault_order_is_refused(tmp_path, model_path, s1_y):
    config = _reordered_config(tmp_path)
    assert modelfiles.config_fingerprint(load_config(config)) != modelfiles.config_fingerprint(FAST_CONFIG)   # order counts
    measurements = tmp_path / "m.csv"
    base_frame(s1_y).to_csv(measurements, index=False)
    result = invoke("diagnose", "--model", model_path, "--measurements", measurements, "--config", config,
                    "--out", tmp_path / "out")
    assert_error(result, 2, str(model_path), "trained for the states S0, S1, S2, S3, S4 in that order",
                 "this config's are S0, S2, S1, S3, S4", "train-svm")
    assert not (tmp_path / "out").exists()


def _dead_pid() -> int:
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _lock(folder: Path, pid: int) -> Path:
    import platform

    folder.mkdir(parents=True, exist_ok=True)
    lock = folder / runfolder.LOCK_FILE
    lock.write_text(json.dumps({"pid": pid, "host": platform.node(), "command": "sweep-alpha", "started": "t"}))
    return lock


SIM = ["simulate", "--seeds", 1, "--set", "schedule.ramp_steps=20", "--set", "schedule.fault_steps=5"]


def test_D3_a_locked_run_folder_is_refused_and_a_dead_runs_lock_cleared(tmp_path):
    import os

    live = tmp_path / "live"
    _lock(live, os.getppid())   # a process that is alive while the test runs
    result = invoke(*SIM, "--fault", "S1", "--out", live)
    assert_error(result, 2, f"--out {live} is locked by a running pumpdiag", f"pid {os.getppid()}")
    assert sorted(p.name for p in live.iterdir()) == [runfolder.LOCK_FILE]
    stale = tmp_path / "stale"
    lock = _lock(stale, _dead_pid())
    result = invoke(*SIM, "--fault", "S1", "--out", stale)
    assert result.exit_code == 0, result.output
    assert not lock.exists() and (stale / "manifest.json").is_file()


def test_D4_out_dot_with_the_users_own_config_is_refused(tmp_path, monkeypatch):
    own = "# my commented config\nnoise: {relative_sigma: 0.01}\n"
    (tmp_path / "config.yaml").write_text(own, encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    result = invoke(*SIM, "--fault", "S1", "--config", "config.yaml", "--out", ".")
    assert_error(result, 2, "--out . already holds files: config.yaml", "--force")
    result = invoke(*SIM, "--fault", "S1", "--config", "config.yaml", "--out", ".", "--force")
    assert_error(result, 2, "config.yaml there was not written by a pumpdiag run", "will not overwrite it")
    assert (tmp_path / "config.yaml").read_text(encoding="utf-8") == own
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.yaml"]


def test_D4_empty_and_root_out_are_refused(tmp_path):
    result = invoke(*SIM, "--fault", "S1", "--out", "")
    assert result.exit_code == 2 and "empty folder name" in result.output and "Traceback" not in result.output
    result = invoke(*SIM, "--fault", "S1", "--out", "/")
    assert_error(result, 2, "--out /", "filesystem root")


def _names(folder: Path) -> list[str]:
    """The files of a run folder but run.log, which the CLI writes after the manifest."""
    return sorted(p.name for p in folder.iterdir() if p.name != "run.log")


def test_D4_force_replaces_only_the_earlier_runs_files(tmp_path):
    out = tmp_path / "run"
    assert invoke(*SIM, "--fault", "S1", "--out", out).exit_code == 0
    first = manifest_paths(out)
    assert first == _names(out) and "measurements_S1.png" in first
    (out / "notes.txt").write_text("mine", encoding="utf-8")
    result = invoke(*SIM, "--fault", "S2", "--out", out)
    assert_error(result, 2, f"--out {out} already holds files", "--force")
    assert invoke(*SIM, "--fault", "S2", "--out", out, "--force").exit_code == 0
    names = _names(out)
    assert "measurements_S1.png" not in names and "measurements_S2.png" in names     # the old run's files went
    assert (out / "notes.txt").read_text(encoding="utf-8") == "mine"                 # the user's file stayed
    assert manifest_paths(out) == [n for n in names if n != "notes.txt"]
    assert set(pd.read_csv(out / "measurements.csv")["scenario"]) == {"S2"}


def test_D4_a_failed_run_leaves_its_folder_marked_incomplete(tmp_path, monkeypatch):
    out = tmp_path / "run"

    def broken(path, frame):
        raise RuntimeError("disk full")

    monkeypatch.setattr(tablefiles, "write_csv", broken)
    result = invoke(*SIM, "--fault", "S1", "--out", out)
    assert result.exit_code == 1 and "disk full" in result.output
    names = sorted(p.name for p in out.iterdir())
    assert "manifest.json" not in names and runfolder.INCOMPLETE_FILE in names and runfolder.LOCK_FILE not in names
    assert "measurements_S1.png" in (out / runfolder.INCOMPLETE_FILE).read_text()   # what it wrote is recorded
    monkeypatch.undo()
    result = invoke(*SIM, "--fault", "S1", "--out", out)
    assert_error(result, 2, "(an incomplete run)")


def _frame_with(s1_y, **columns) -> pd.DataFrame:
    frame = base_frame(s1_y)
    for name, value in columns.items():
        frame[name] = value
    return frame


def test_D6_bar_read_as_mpa_is_refused_with_the_unit_to_pass(tmp_path, s1_y):
    path = tmp_path / "bar.csv"
    frame = base_frame(s1_y)
    _frame_with(s1_y, p_o=frame["p_o"] * 10).to_csv(path, index=False)
    result = invoke("diagnose", "--measurements", path, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, str(path), "p_o: median 16", "is 10× the configured 16 MPa", "is it in bar? pass --units p_o=bar")
    assert not (tmp_path / "out").exists()


def test_D6_implausible_magnitudes_and_dtypes_are_refused(tmp_path, s1_y):
    from pumpdiag_cli.errors import InputError

    frame = base_frame(s1_y)
    tiny = tmp_path / "tiny.csv"
    _frame_with(s1_y, M=frame["M"] * 1e-300).to_csv(tiny, index=False)
    with pytest.raises(InputError, match=r"M: median 3\.\d+e-300 is .*× the configured 3\.51\d* N·m"):
        measurementfiles.read_measurements(tiny, config=FAST_CONFIG)
    stamps = tmp_path / "stamps.parquet"
    _frame_with(s1_y, N=pd.date_range("2026-01-01", periods=len(frame), freq="s")).to_parquet(stamps)
    with pytest.raises(InputError, match="column N holds date/time values"):
        measurementfiles.read_measurements(stamps, config=FAST_CONFIG)
    flags = tmp_path / "flags.parquet"
    _frame_with(s1_y, p_o=np.arange(len(frame)) % 2 == 0).to_parquet(flags)
    with pytest.raises(InputError, match="column p_o holds boolean values"):
        measurementfiles.read_measurements(flags, config=FAST_CONFIG)


def test_D6_a_mild_mismatch_warns_and_suggests_calibrate(tmp_path, model_path, s1_y):
    path = tmp_path / "mild.csv"
    _frame_with(s1_y, q=base_frame(s1_y)["q"] * 1.2).to_csv(path, index=False)
    result = invoke("diagnose", "--model", model_path, "--measurements", path, *FAST, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "warning:" in result.stderr and "q: median" in result.stderr and "+20 %" in result.stderr
    assert "pumpdiag calibrate" in result.stderr
    warnings: list[str] = []
    measurementfiles.read_measurements(path, config=FAST_CONFIG, warn=warnings.append)
    assert len(warnings) == 1 and "q: median" in warnings[0]


def test_D7_bounds_are_checked_before_anything_is_allocated(tmp_path, monkeypatch):
    out = tmp_path / "out"
    result = invoke("simulate", "--seeds", 10**12, "--out", out)
    assert_error(result, 2, "--seeds 1,000,000,000,000: at most 10,000,000 seeds")
    monkeypatch.setattr(limits, "available_memory", lambda: 8 << 30)
    result = invoke("diagnose", "--set", "monte_carlo.seeds=1000000", "--out", out)
    assert_error(result, 2, "monte_carlo.seeds 1,000,000 needs about", "GB of memory", "8.0 GB available", "sweep-alpha")
    for grid in ("0:1:1e-9", "0:1:1e-300"):
        result = invoke("sweep-alpha", "--alphas", grid, "--out", out)
        assert_error(result, 2, f"--alphas '{grid}'", "grid points; at most 10,001")
    result = invoke("simulate", "--config", "/dev/zero", "--out", out)
    assert_error(result, 2, "config file /dev/zero is larger than 1024 kB")
    assert not out.exists()


def test_D7_a_zip_bomb_model_is_refused_before_it_inflates(tmp_path, monkeypatch):
    monkeypatch.setattr(modelfiles, "MAX_MODEL_BYTES", 1 << 20)
    bomb = tmp_path / "bomb.skops"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("schema.json", b" " * (3 << 20))
    assert bomb.stat().st_size < 100_000
    result = invoke("diagnose", "--model", bomb, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, str(bomb), "would inflate to 3 MB", "refusing to load it")


def test_D7_many_interleaved_runs_split_in_one_pass_keeping_row_order(s1_y):
    from pumpdiag_cli.io.ingest import validate_measurements

    runs, steps = 2000, 30
    ids = np.array([f"r{i:04d}" for i in range(runs)])
    frame = pd.DataFrame(np.tile(s1_y[0, :steps], (runs, 1)) * (1 + 1e-4 * np.repeat(np.arange(runs), steps))[:, None],
                         columns=list(CHANNELS))
    frame.insert(0, "run", np.repeat(ids, steps))
    frame = frame.iloc[np.argsort(np.tile(np.arange(steps), runs), kind="stable")].reset_index(drop=True)  # interleaved
    got = validate_measurements(frame, "many.csv")
    assert [r.run for r in got] == list(ids)
    for i in (0, 777, runs - 1):
        np.testing.assert_array_equal(got[i].y, frame[frame["run"] == ids[i]][list(CHANNELS)].to_numpy())


def test_D8_D10_set_merges_into_the_built_in_catalogue():
    config = load_config(None, ["faults.S3.change.d_plungers=-0.5"])
    assert list(config.faults) == ["S1", "S2", "S3", "S4"]
    assert config.faults["S3"].name == "piston sticking" and config.faults["S3"].change.d_plungers == -0.5
    assert config.faults["S1"] == Config().faults["S1"]
    assert load_config(None, ["noise.relative_sigma=2e-2"]).noise.relative_sigma == 0.02   # YAML 1.2 numbers
    with pytest.raises(ConfigError, match=r"faults\.S3\.change: d_plungers: after the change the pump has z \+ Δz = 0 plungers"):
        load_config(None, ["faults.S3.change.d_plungers=-9"])


def test_D9_run_ids_are_text(tmp_path, s1_y):
    frame = pd.concat([base_frame(s1_y, 40).assign(run=r) for r in ("007", "7")], ignore_index=True)
    path = tmp_path / "ids.csv"
    frame.to_csv(path, index=False)
    runs = measurementfiles.read_measurements(path)
    assert [r.run for r in runs] == ["007", "7"] and all(len(r.y) == 40 for r in runs)
    big = pd.concat([base_frame(s1_y, 40).assign(scenario="S1", seed=s) for s in ("100000000000000000000",
                                                                                   "200000000000000000000")])
    big.to_csv(path, index=False)
    runs = measurementfiles.read_measurements(path)
    assert [(r.scenario, r.seed) for r in runs] == [("S1", "100000000000000000000"), ("S1", "200000000000000000000")]
    big.assign(seed="1e20").to_csv(path, index=False)
    from pumpdiag_cli.errors import InputError

    with pytest.raises(InputError, match="row 1, column seed: '1e20' is not a whole number"):
        measurementfiles.read_measurements(path)


def _tampered_model(tmp_path: Path, model_path: Path, change) -> Path:
    import skops.io as sio

    sets = modelfiles.load_models(model_path, FAST_CONFIG)
    change(sets["S0"]["model"])
    path = tmp_path / "tampered.skops"
    sio.dump({"format": modelfiles.MODEL_FORMAT, "format_version": modelfiles.MODEL_FORMAT_VERSION,
              "fingerprint": modelfiles.config_fingerprint(FAST_CONFIG), "sets": sets}, path)
    return path


def _svc(model):
    return model.named_steps["svm"].calibrated_classifiers_[0].estimator


TAMPERED = {
    "nan-support-vectors": (lambda m: _svc(m).support_vectors_.__setitem__((0, 0), np.nan), ["support vectors holds NaN"]),
    "classes-out-of-range": (lambda m: setattr(m.named_steps["svm"], "classes_", np.array([0, 1, 2, 3, 7])),
                             ["classes [0, 1, 2, 3, 7] are not distinct state indices in 0…4"]),
    "wrong-shape": (lambda m: setattr(m.named_steps["scale"], "mean_", np.zeros(3)), ["mean has shape (3,), expected (5,)"]),
}


@pytest.mark.parametrize("change, needles", list(TAMPERED.values()), ids=list(TAMPERED))
def test_D11_model_contents_are_validated_on_load(tmp_path, model_path, change, needles):
    path = _tampered_model(tmp_path, model_path, change)
    result = invoke("diagnose", "--model", path, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, str(path), "the SVM of model set S0 is not usable", *needles)


def test_D11_the_plain_mm_never_depends_on_the_svm():
    from pumpdiag_cli.diagnosis.probability import mm_recursion

    rng = np.random.default_rng(1)
    loglik = rng.normal(size=(3, 50, 5))
    p_svm = np.full_like(loglik, np.nan)
    rec = mm_recursion(loglik, 0.01, p_svm, np.array([1.0, 0.95]))
    plain = mm_recursion(loglik, 0.01)
    np.testing.assert_array_equal(rec.p_fused[:, 0], plain.p_fused[:, 0])
    # a NaN p_SVM is "no SVM evidence" (a step missing a channel): Eq. 12 keeps the MM's update
    assert np.isfinite(rec.p_fused).all()
    np.testing.assert_allclose(rec.p_fused[:, 1], plain.p_fused[:, 0], rtol=0, atol=1e-15)


def test_D12_unusable_out_and_values_are_exit_2_up_front(tmp_path, s1_y):
    result = invoke("sweep-alpha", "--alphas", "0:inf:0.1", "--out", tmp_path / "out")
    assert_error(result, 2, "--alphas '0:inf:0.1'", "must be finite numbers")
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    result = invoke(*SIM, "--fault", "S1", "--out", blocker / "run")
    assert_error(result, 2, f"--out {blocker / 'run'} cannot be created", "is not a writable folder")
    result = invoke(*SIM, "--fault", "S1", "--out", tmp_path / ("x" * 300))
    assert_error(result, 2, "has 300 bytes; at most 255")
    path = tmp_path / "huge.csv"
    _frame_with(s1_y, q=base_frame(s1_y)["q"] * 1e303).to_csv(path, index=False)
    result = invoke("diagnose", "--measurements", path, "--units", "q=m3/s", *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, "row 1, column q", "m3/s is out of range", "overflows when converted to L/min")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600)])
def test_D14_files_honour_the_umask(tmp_path, umask, mode):
    import os

    old = os.umask(umask)
    try:
        assert invoke(*SIM, "--fault", "S1", "--out", tmp_path / "run").exit_code == 0
    finally:
        os.umask(old)
    files = [p for p in (tmp_path / "run").iterdir()]
    assert files and {p.stat().st_mode & 0o777 for p in files} == {mode}


def test_D15_sigterm_exits_143_and_removes_temporary_files(tmp_path, monkeypatch):
    import os
    import signal

    from matplotlib.figure import Figure

    run = os.getpid()

    def killed(self, *args, **kwargs):   # SIGTERM to the run while a figure is saved, here or in a forked process
        os.kill(run, signal.SIGTERM)
        time.sleep(30)                   # (a forked one: the run stops it)

    monkeypatch.setattr(Figure, "savefig", killed)
    out = tmp_path / "run"
    started = time.monotonic()
    result = invoke(*SIM, "--fault", "S1", "--out", out)
    assert result.exit_code == 143 and "terminated (SIGTERM)" in result.stderr
    assert time.monotonic() - started < 20                          # the figure's process was stopped, not waited for
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")] and not (out / runfolder.LOCK_FILE).exists()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL       # the handler is not left behind


def test_D15_a_sigterm_the_moment_a_temporary_file_is_made_leaves_none(tmp_path, monkeypatch):
    """The signal comes as mkstemp returns, before its name is kept for the removal: held until
    the name is kept (a leftover .tmp in CI's runs before)."""
    import os
    import signal
    import tempfile

    real, calls = tempfile.mkstemp, []

    def made_then_killed(*args, **kwargs):
        made = real(*args, **kwargs)
        if not calls:   # the run's first file
            calls.append(made)
            os.kill(os.getpid(), signal.SIGTERM)   # handled (raised) at once unless held
        return made

    monkeypatch.setattr(tempfile, "mkstemp", made_then_killed)
    out = tmp_path / "run"
    result = invoke(*SIM, "--fault", "S1", "--out", out, "--no-figures")
    assert result.exit_code == 143 and "terminated (SIGTERM)" in result.stderr
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


def test_D15_a_killed_runs_stale_files_are_cleaned(tmp_path):
    out = tmp_path / "run"
    _lock(out, _dead_pid())
    (out / ".measurements.csv.a1b2c3d4.tmp").write_text("half")
    import hashlib

    digest = hashlib.sha256(b"old").hexdigest()
    (out / runfolder.INCOMPLETE_FILE).write_text(f"# pumpdiag simulate (run 0123456789abcdef, pid 1): killed\n"
                                                 f"{digest} 3 measurements_S1.png\nnotes.md\n")
    (out / "measurements_S1.png").write_bytes(b"old")
    (out / "notes.md").write_text("listed without a hash: not provably pumpdiag's")
    result = invoke(*SIM, "--fault", "S2", "--out", out)
    assert_error(result, 2, "(an incomplete run)")
    result = invoke(*SIM, "--fault", "S2", "--out", out, "--force")
    assert result.exit_code == 0, result.output
    assert "left in place 1 file(s)" in result.stderr and "notes.md (its record has no size and SHA-256" in result.stderr
    assert _names(out) == sorted([*manifest_paths(out), "notes.md"])
    assert "measurements_S1.png" not in manifest_paths(out)


def test_D17_pumpdiag_debug_0_keeps_tracebacks_off(tmp_path, monkeypatch):
    monkeypatch.setenv("PUMPDIAG_DEBUG", "0")
    result = invoke("simulate", "--set", "noise.relative_sigma=-1", "--out", tmp_path / "out")
    assert_error(result, 2, "noise.relative_sigma")


def _truth_frame(s1_y, ramp) -> pd.DataFrame:
    frame = pd.DataFrame(s1_y[0], columns=list(CHANNELS))
    frame.insert(0, "true_state", ["S0"] * 100 + ["S1"] * 300)
    frame.insert(1, "ramp", ramp)
    return frame


def test_D18_time_and_ramp_columns(tmp_path, s1_y):
    from pumpdiag_cli.errors import InputError

    frame = base_frame(s1_y)
    frame["time"] = [f"2026-03-01T08:00:{k // 10:02d}.{k % 10}00+01:00" for k in range(len(frame))]
    path = tmp_path / "iso.csv"
    frame.to_csv(path, index=False)
    (run,) = measurementfiles.read_measurements(path)
    np.testing.assert_allclose(np.diff(run.time), 0.1, atol=1e-6)
    assert run.time[0] == pd.Timestamp("2026-03-01T07:00:00Z").timestamp() and run.time_labels[0] == frame["time"][0]

    indexed = tmp_path / "indexed.parquet"
    base_frame(s1_y).assign(time=lambda f: f["time"].where(f.index != 10, 0.9)).set_index("time").to_parquet(indexed)
    with pytest.raises(InputError, match="row 11, column time: duplicate time 0.9"):
        measurementfiles.read_measurements(indexed)

    paper = np.concatenate([np.zeros(100), np.arange(1, 201) / 200, np.ones(100)])
    shifted = np.concatenate([np.zeros(101), np.arange(1, 201) / 200, np.ones(99)])   # 0 on the first fault step
    for ramp in (paper, shifted):
        path = tmp_path / "truth.csv"
        _truth_frame(s1_y, ramp).to_csv(path, index=False)
        (run,) = measurementfiles.read_measurements(path)
        assert (run.onset, run.ramp_steps) == (100, 200)
    for ramp, message in ((np.where(paper == 1, 1.5, paper), "row 300, column ramp: 1.5 is outside 0…1"),
                          (np.where(np.arange(400) == 50, 0.2, paper), "row 51, column ramp: 0.2 before the onset")):
        _truth_frame(s1_y, ramp).to_csv(path, index=False)
        with pytest.raises(InputError, match=message):
            measurementfiles.read_measurements(path)
