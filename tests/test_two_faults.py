"""Two faults in sequence with the model-set update (SPEC §8), and faults outside the
catalogue (the paper's unknown-state claim)."""

import math

import numpy as np
import pytest

from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis.metrics import isolation_step, two_fault_metrics
from pumpdiag_cli.experiments.pipeline import (
    diagnose,
    diagnose_two_faults,
    model_sets_needed,
    single_model_set,
    train_svm,
    updated_model_set,
)
from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate, two_faults
from pumpdiag_cli.pump.faults import combined_theta
from pumpdiag_cli.pump.model import measure, operating_state
from pumpdiag_cli.report.tables import metrics_frame

SEEDS = 20


def g_by_hand(pump, x, d_gamma_deg=0.0, d_po=0.0, d_z=0.0, d_s=0.0):
    """Eq. 21 written out independently, in SI, for one state and one change."""
    n, m, p_i = x
    d, r = pump.plunger_diameter_mm / 1000, pump.distribution_radius_mm / 1000
    gamma = math.radians(pump.swash_angle_deg + d_gamma_deg)
    z = pump.plungers + d_z
    q = math.pi * d**2 * z * (n / 60) * 2 * r * (math.tan(gamma) + d_s) / 4 * 60_000
    p_o = 2 * (2 * math.pi / z) * m / (math.pi * d**2 * r * math.tan(gamma)) / 1e6 + p_i + d_po
    return np.array([n, m, p_i, p_o, q])


@pytest.mark.parametrize("first,second", [("S1", "S2"), ("S3", "S4"), ("S1", "S3"), ("S2", "S4"), ("S4", "S1")])
def test_combined_fault_model_is_the_composition_of_both_changes(first, second):
    config = Config()
    x = operating_state(config.pump) * np.array([1.01, 0.98, 1.03])
    changes = {f: config.faults[f].change for f in (first, second)}
    both = {
        "d_gamma_deg": sum(c.d_swash_angle_deg for c in changes.values()),
        "d_po": sum(c.d_outlet_pressure_mpa for c in changes.values()),
        "d_z": sum(c.d_plungers for c in changes.values()),
        "d_s": sum(c.d_stroke for c in changes.values()),
    }
    expected = g_by_hand(config.pump, x, **both)
    got = measure(x, combined_theta(config, (first, second)), config.pump)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    # and the updated model set holds exactly these combined models
    ms = updated_model_set(config, first)
    assert ms.states[0] == first and f"{first}+{second}" in ms.states
    np.testing.assert_allclose(ms.thetas[ms.states.index(f"{first}+{second}")],
                               combined_theta(config, (first, second)))


@pytest.fixture(scope="module")
def svms():
    config = Config()
    return {ms.key: train_svm(config, ms)[0] for ms in model_sets_needed(config)}


@pytest.fixture(scope="module", params=[("S1", "S2"), ("S3", "S4")], ids=["S1+S2", "S3+S4"])
def two_fault_run(request, svms):
    config = Config()
    first, second = request.param
    scenario = two_faults(config, first, second)
    y = simulate(config, scenario, range(SEEDS))
    d = diagnose_two_faults(config, y, first, svms, [0.98])
    m = two_fault_metrics(d.p, d.states, first, second, d.switch, scenario.onsets, scenario.ramp_steps,
                          config.diagnosis.threshold)
    return config, scenario, d, m


def test_two_fault_schedule_is_100_200_100_200_100():
    config = Config()
    s = two_faults(config, "S1", "S2")
    assert s.steps == 700 and s.onsets == (100, 400)
    clean = measure(operating_state(config.pump), s.theta, config.pump)
    assert np.allclose(clean[399], measure(operating_state(config.pump), combined_theta(config, ("S1",)), config.pump))
    assert np.allclose(clean[699], measure(operating_state(config.pump), combined_theta(config, ("S1", "S2")), config.pump))
    assert s.true_state[99] == "S0" and s.true_state[100] == "S1" and s.true_state[400] == "S1+S2"


def test_svm_mm_isolates_both_faults_in_most_seeds(two_fault_run):
    config, scenario, d, m = two_fault_run
    svm_mm = d.labels.index(("SVM-MM", 0.98))
    assert np.mean(~np.isnan(m["eps_i_1"][:, svm_mm])) >= 0.8
    assert np.mean(~np.isnan(m["eps_i_2"][:, svm_mm])) >= 0.8


def test_second_fault_is_measured_from_the_second_onset(two_fault_run):
    config, scenario, d, m = two_fault_run
    first, second = scenario.faults
    fg = d.states.index(f"{first}+{second}")
    for mi in range(len(d.labels)):
        for seed in range(SEEDS):
            eps = m["eps_i_2"][seed, mi]
            if np.isnan(eps):
                continue
            k = int(round(eps * scenario.ramp_steps)) + scenario.onsets[1]
            assert d.p[seed, mi, k, fg] > config.diagnosis.threshold
            assert k >= scenario.onsets[1]
            earlier = d.p[seed, mi, scenario.onsets[1]:k, fg]
            assert not np.any(earlier > config.diagnosis.threshold)


def test_model_set_switches_once_at_the_isolation_step(two_fault_run):
    config, scenario, d, m = two_fault_run
    first = scenario.faults[0]
    set1 = list(d.first_set.states)
    set2 = list(d.second_set.states)
    only1 = [d.states.index(s) for s in set1 if s not in set2]
    only2 = [d.states.index(s) for s in set2 if s not in set1]
    cols2 = [d.states.index(s) for s in set2]
    for mi in range(len(d.labels)):
        for seed in range(SEEDS):
            p = d.p[seed, mi]
            s = d.switch[seed, mi]
            uses_set2 = ~np.isnan(p[:, only2[0]])
            # exactly one change of set, right after the first fault's isolation step
            assert np.count_nonzero(np.diff(uses_set2.astype(int))) == (1 if s >= 0 else 0)
            if s < 0:
                continue
            assert p[s, d.states.index(first)] > config.diagnosis.threshold
            assert not np.any(p[scenario.onsets[0]:s, d.states.index(first)] > config.diagnosis.threshold)
            assert not uses_set2[: s + 1].any() and uses_set2[s + 1:].all()
            after = p[s + 1:]
            assert np.isnan(after[:, only1]).all()
            np.testing.assert_allclose(after[:, cols2].sum(axis=1), 1.0, rtol=1e-12)
            assert after[:, cols2].min() >= config.diagnosis.floor * 0.98 - 1e-12   # α_p · floor for SVM-MM
            np.testing.assert_allclose(np.nansum(p[: s + 1], axis=1), 1.0, rtol=1e-12)


def test_mm_switch_is_its_own_isolation_of_the_first_fault(two_fault_run):
    config, scenario, d, m = two_fault_run
    first = scenario.faults[0]
    mm = d.labels.index(("MM", 1.0))
    p_first = d.p[:, mm, :, d.states.index(first)]
    expected = isolation_step(np.nan_to_num(p_first), scenario.onsets[0], config.diagnosis.threshold)
    np.testing.assert_array_equal(d.switch[:, mm], expected)


def test_out_of_catalogue_fault_gives_unknown_steps_that_are_counted(svms):
    config = Config()
    scenario = scenario_by_name(config, "U1")
    assert scenario.true_state[-1] == "U1"
    d = diagnose(config, simulate(config, scenario, range(SEEDS)), single_model_set(config), svms["S0"], [0.98])
    frame = metrics_frame(scenario, range(SEEDS), d, config.diagnosis.threshold)
    assert frame["eps_i"].isna().all()             # no catalogued state is the truth
    # count "unknown" steps by hand from the probabilities and compare with the table
    for method, p in (("MM", d.p_mm), ("SVM-MM", d.p_fused[:, 0])):
        by_hand = (p[:, scenario.onsets[0]:] <= config.diagnosis.threshold).all(axis=-1).sum(axis=-1)
        counted = frame[frame["method"] == method]["unknown_steps"].to_numpy()
        np.testing.assert_array_equal(counted, by_hand)
        assert counted.sum() > 0
