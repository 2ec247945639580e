"""The paper's single-fault claims over many seeds of the default config (issue #2, point 5;
issue #3's α_p monotonicity). These reproduce figures, they do not copy our own output:
the bounds are the paper's (Table 3, Section 4.1)."""

import numpy as np
import pytest
from helpers import default_svm

from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis.metrics import single_fault_metrics
from pumpdiag_cli.experiments.pipeline import diagnose, single_model_set, sweep_chunk
from pumpdiag_cli.experiments.simulate import simulate, single_fault

SEEDS = 24


@pytest.fixture(scope="module")
def medians():
    config = Config()
    model, _ = default_svm()
    ms = single_model_set(config)
    out = {}
    for fault in config.faults:
        scenario = single_fault(config, fault)
        d = diagnose(config, simulate(config, scenario, range(SEEDS)), ms, model, [0.98, 0.95])
        i = ms.states.index(fault)
        for label, p in (("MM", d.p_mm), ("0.98", d.p_fused[:, 0]), ("0.95", d.p_fused[:, 1])):
            m = single_fault_metrics(p, i, scenario.onsets[0], scenario.ramp_steps, config.diagnosis.threshold)
            # a never-reached seed counts as later than any step
            out[fault, label] = {k: np.median(np.where(np.isnan(m[k]), np.inf, m[k])) for k in ("eps_d", "eps_i")}
    return out


@pytest.mark.parametrize("fault", ["S1", "S2", "S3", "S4"])
def test_mm_detects_in_the_papers_regime(medians, fault):
    assert 0.2 <= medians[fault, "MM"]["eps_d"] <= 0.8


@pytest.mark.parametrize("fault", ["S1", "S2", "S3", "S4"])
def test_svm_mm_detects_no_later_and_more_so_at_smaller_alpha(medians, fault):
    assert medians[fault, "0.95"]["eps_d"] <= medians[fault, "0.98"]["eps_d"] <= medians[fault, "MM"]["eps_d"]
    # and strictly earlier than the MM: the SVM's help is real, not a tie
    assert medians[fault, "0.98"]["eps_d"] < medians[fault, "MM"]["eps_d"]


@pytest.mark.parametrize("fault", ["S1", "S2", "S3", "S4"])
def test_svm_mm_isolates_no_later_than_mm(medians, fault):
    assert medians[fault, "0.98"]["eps_i"] <= medians[fault, "MM"]["eps_i"]


def test_median_detection_does_not_increase_as_alpha_decreases():
    config = Config()
    model, _ = default_svm()
    alphas = [round(1.0 - 0.005 * i, 3) for i in range(11)]   # 1.00 down to 0.95
    for fault in config.faults:
        frame = sweep_chunk(config, model, fault, list(range(50)), alphas)
        med = frame.assign(eps_d=frame["eps_d"].fillna(np.inf)).groupby("alpha_p")["eps_d"].median()
        series = med.sort_index(ascending=False).to_numpy()   # α_p from 1.0 down
        assert np.all(np.diff(series) <= 1e-12), f"{fault}: {dict(med)}"
