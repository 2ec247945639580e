"""The configuration: the shipped paper.yaml is the built-in default; validation rules."""

from pathlib import Path

import pytest

from pumpdiag_cli.config import Config, alpha_grid, load_config
from pumpdiag_cli.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_paper_yaml_is_the_built_in_default():
    assert load_config(ROOT / "configs" / "paper.yaml") == Config()


def test_paper_defaults_match_the_paper():
    c = Config()
    assert (c.schedule.normal_steps, c.schedule.ramp_steps, c.schedule.fault_steps) == (100, 200, 100)
    assert c.noise.relative_sigma == 0.01 and c.diagnosis.alpha_p == [0.98, 0.95]
    assert c.diagnosis.threshold == 0.95 and c.diagnosis.floor == 0.01
    assert c.faults["S1"].change.d_swash_angle_deg == -2 and c.faults["S3"].change.d_plungers == -1


def test_alpha_grid_has_21_clean_values():
    grid = alpha_grid(0.90, 1.00, 0.005)
    assert len(grid) == 21 and grid[0] == 0.9 and grid[-1] == 1.0 and grid[10] == 0.95


@pytest.mark.parametrize("override,field", [
    ("diagnosis.threshold=1.0", "diagnosis.threshold"),
    ("diagnosis.floor=0.25", "diagnosis.floor"),
    ("pump.inlet_pressure_mpa=20", "outlet_pressure_mpa"),
    ("scenarios.single=[S9]", "S9"),
    ("filter.measurement_noise_relative=[0.05,0.05]", "filter.measurement_noise_relative"),
])
def test_invalid_values_raise_config_error_naming_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config(None, [override])
