"""Issue 22, part C: every refusal up front, everywhere. Each case ends in exit 2 with one
``error: …`` line naming the field or option and the value, no traceback, and nothing
written, before any heavy work."""

from __future__ import annotations

import json
import time
import typing

import pytest
import yaml
from helpers import assert_error
from pydantic import BaseModel
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.commands.sweep_params import parse_param
from pumpdiag_cli.config import Config, load_config
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.experiments import limits

runner = CliRunner()


@pytest.fixture(autouse=True)
def _no_debug(monkeypatch):
    monkeypatch.delenv("PUMPDIAG_DEBUG", raising=False)


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


# ---------------------------------------------------------------- M1: one size check for every command

@pytest.mark.parametrize("command", [["sweep", "--param", "pump.speed_rpm=4900,5100"], ["compare"]])
def test_sweep_and_compare_refuse_a_trillion_seeds_up_front(tmp_path, command):
    out = tmp_path / "run"
    began = time.perf_counter()
    assert_error(invoke(*command, "--seeds", 10**12, "--out", out), 2, "--seeds 1,000,000,000,000", "at most")
    assert time.perf_counter() - began < 2.0
    assert not out.exists()


def test_a_grid_of_a_billion_points_is_refused_before_any_point_is_built(tmp_path):
    out = tmp_path / "run"
    began = time.perf_counter()
    result = invoke("sweep", "--param", "pump.speed_rpm=4000:4999:1", "--param", "pump.swash_angle_deg=10:10.999:0.001",
                    "--param", "noise.relative_sigma=0.001:1:0.001", "--out", out)
    assert_error(result, 2, "1,000,000,000 points", "at most")
    assert time.perf_counter() - began < 2.0   # 10⁹ validations would take hours
    assert not out.exists()


def test_compare_estimates_a_long_healthy_run_and_refuses_an_endless_one(tmp_path):
    cfg = load_config(None, ["compare.healthy_steps=100000000"])
    note = limits.check_run(cfg, "compare", 200, "compare.seeds", faults=4)
    assert note is not None and "days" in note and "100,000,000 healthy steps" in note
    out = tmp_path / "run"
    assert_error(invoke("compare", "--set", "compare.healthy_steps=100000000", "--seeds", 100_000, "--out", out), 2,
                 "compare.healthy_steps 100,000,000", "estimated")
    assert not out.exists()


# ---------------------------------------------------------------- M6: --resume reads its plan strictly

def _plan(out, **settings):
    base = {"scenarios": ["S1"], "seeds": 4, "alphas": [0.95, 0.98], "chunk_seeds": 250}
    base.update(settings)
    for key in [k for k, v in base.items() if v is None]:
        del base[key]
    out.mkdir()
    (out / "sweep_plan.json").write_text(json.dumps({"kind": "sweep-alpha", "config": Config().model_dump(mode="json"),
                                                     "settings": base}))
    return sorted(p.name for p in out.iterdir())


@pytest.mark.parametrize(("settings", "needles"), [
    ({"alphas": [0.95, 5.0]}, ["settings.alphas.1", "5.0"]),
    ({"scenarios": ["S9"]}, ["settings.scenarios", "'S9'"]),
    ({"seeds": "abc"}, ["settings.seeds", '"abc"']),
    ({"seeds": 10**12}, ["settings.seeds", "1000000000000"]),
    ({"alphas": None}, ["settings.alphas", "missing"]),
])
def test_resume_validates_the_plans_settings_like_the_command_line(tmp_path, settings, needles):
    out = tmp_path / "run"
    before = _plan(out, **settings)
    assert_error(invoke("sweep-alpha", "--resume", "--out", out), 2, "sweep_plan.json", *needles)
    assert sorted(p.name for p in out.iterdir()) == before


# ---------------------------------------------------------------- M3: strict numbers in every section

@pytest.mark.parametrize(("section", "text", "field"), [
    ({"calibration": {"noise_inflation": True}}, "calibration:\n  noise_inflation: yes\n", "calibration.noise_inflation"),
    ({}, "plant:\n  pump:\n    swash_angle_deg: yes\n", "plant.pump.swash_angle_deg"),
    ({}, "compare:\n  healthy_steps: '300'\n", "compare.healthy_steps"),
    ({}, "prognosis:\n  limit:\n    severity: on\n", "prognosis.limit"),
    ({}, "plant:\n  profile:\n    load_wander: '0.02'\n", "plant.profile.load_wander"),
    ({}, "scenarios:\n  unknown:\n    U1:\n      d_swash_angle_deg: yes\n", "scenarios.unknown.U1.d_swash_angle_deg"),
])
def test_yes_on_and_quoted_numbers_are_not_numbers(tmp_path, section, text, field):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    out = tmp_path / "run"
    assert_error(invoke("simulate", "--config", path, "--out", out), 2, field, "got")
    assert not out.exists()


def test_plain_yaml_numbers_still_work_where_they_did():
    cfg = load_config(None, ["monte_carlo.seeds=5", "calibration.noise_inflation=3", "noise.relative_sigma=1e-2",
                             "filter.measurement_noise_relative=[0.05,0.05,0.05,0.05,1]",
                             "plant.profile.speed_steps=[[10,0.1]]"])
    assert cfg.monte_carlo.seeds == 5 and cfg.calibration.noise_inflation == 3.0
    assert cfg.noise.relative_sigma == 0.01 and cfg.filter.measurement_noise_relative[-1] == 1.0
    assert cfg.plant.profile.speed_steps == [(10, 0.1)]


# ---------------------------------------------------------------- M4 and L2: --param values and grids

def test_param_values_are_read_like_set_values():
    assert parse_param("noise.relative_sigma=1e-2,2e-2").values == (0.01, 0.02)
    assert parse_param("filter.measurement_noise_relative=[0.05,0.05,0.05,0.05,0.05],0.03").values == (
        [0.05] * 5, 0.03)


@pytest.mark.parametrize(("param", "needles"), [
    ("plant={pump: {speed_rpm: 4900}, pump: {speed_rpm: 5100}}", ["duplicate key 'pump'"]),
    ("pump.speed_rpm=2024-01-01", ["'2024-01-01'", "date"]),
    ("pump.speed_rpm=5100:4900:100", ["inverted", "5100", "4900"]),
    ("pump.speed_rpm=4000:5000:300", ["4900", "does not divide"]),
    ("pump.speed_rpm=4900,5100,4900", ["4900", "listed twice"]),
])
def test_bad_param_values_are_refused_naming_them(tmp_path, param, needles):
    out = tmp_path / "run"
    assert_error(invoke("sweep", "--param", param, "--out", out), 2, "--param", *needles)
    assert not out.exists()


def test_tiny_grid_values_keep_their_precision():
    assert parse_param("compare.imm_floor=1e-12:3e-12:1e-12").values == (1e-12, 2e-12, 3e-12)
    assert parse_param("pump.speed_rpm=4000:5000:250").values == (4000, 4250, 4500, 4750, 5000)
    assert parse_param("pump.swash_angle_deg=14.7:15.3:0.1").values == (14.7, 14.8, 14.9, 15.0, 15.1, 15.2, 15.3)


# ---------------------------------------------------------------- M15: keys a sweep point never reads

@pytest.mark.parametrize("param", ["monte_carlo.seeds=5,10", "scenarios.single=[S1],[S2]",
                                   "diagnosis.alarm.confirm_steps=1,3", "prognosis.alpha=0.1,0.2",
                                   "sweep.chunk_seeds=10,20", "compare.seeds=5,10",
                                   "calibration.min_steps=100,200", "diagnosis.detectors.cusum.drift=0.5,1",
                                   "diagnosis.target_arl0=100,1000"])
def test_param_keys_a_sweep_never_reads_are_refused(tmp_path, param):
    out = tmp_path / "run"
    key = param.partition("=")[0]
    assert_error(invoke("sweep", "--param", param, "--out", out), 2, f"--param {key}", "never reads")
    assert not out.exists()


# ---------------------------------------------------------------- M7: fault changes on the plant's pump

@pytest.mark.parametrize(("overrides", "needles"), [
    (["plant.pump.swash_angle_deg=44", "faults.S1.change.d_swash_angle_deg=50"],
     ["faults.S1.change", "d_swash_angle_deg", "plant.pump", "94°"]),
    (["plant.pump.outlet_pressure_mpa=1"], ["faults.S2.change", "d_outlet_pressure_mpa", "plant.pump", "-1 MPa"]),
])
def test_fault_changes_are_checked_against_the_plants_pump(tmp_path, overrides, needles):
    out = tmp_path / "run"
    args = [a for o in overrides for a in ("--set", o)]
    assert_error(invoke("simulate", *args, "--out", out), 2, *needles)
    assert not out.exists()


# ---------------------------------------------------------------- M10: no pairs for --scenario two-fault

@pytest.mark.parametrize("scenario", ["two-fault", "all"])
def test_two_fault_scenario_without_pairs_is_refused_up_front(tmp_path, scenario):
    out = tmp_path / "run"
    began = time.perf_counter()
    assert_error(invoke("diagnose", "--scenario", scenario, "--set", "scenarios.pairs=[]", "--out", out), 2,
                 f"--scenario {scenario}", "scenarios.pairs")
    assert time.perf_counter() - began < 2.0   # before any SVM is trained
    assert not out.exists()


# ---------------------------------------------------------------- L9: an IMM floor that always alarms

def test_an_imm_floor_that_caps_p_s0_below_its_thresholds_is_refused(tmp_path):
    out = tmp_path / "run"
    assert_error(invoke("compare", "--set", "compare.imm_floor=0.19", "--out", out), 2, "compare.imm_floor 0.19",
                 "every healthy step")
    assert not out.exists()
    # a floor below the cap of the grid stays accepted
    assert load_config(None, ["compare.imm_floor=1e-5"]).compare.imm_floor == 1e-5


# ---------------------------------------------------------------- issue 23: every key has a meaning

def _leaves(model: type[BaseModel], path: str = ""):
    for name, info in model.model_fields.items():
        dotted = f"{path}.{name}" if path else name
        yield dotted, info
        args = typing.get_args(info.annotation) or (info.annotation,)
        stack = list(args)
        while stack:
            tp = stack.pop()
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                yield from _leaves(tp, dotted)
            else:
                stack.extend(typing.get_args(tp))


def test_every_config_field_has_a_description():
    fields = list(_leaves(Config))
    assert len(fields) > 100
    missing = [p for p, info in fields if not (info.description or "").strip()]
    assert not missing, missing


def test_limits_refuse_unknown_kinds_and_name_the_option():
    with pytest.raises(InputError, match="--seeds 20,000,000"):
        limits.check_run(Config(), "sweep", 20_000_000, "--seeds")
    with pytest.raises(ValueError):
        limits.check_run(Config(), "nonsense", 1, "--seeds")
    assert yaml.safe_load("1e-2") == "1e-2"   # why the config's own reader is needed (YAML 1.1)
