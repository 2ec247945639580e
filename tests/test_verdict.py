"""The verdict core: alarm episodes on hand-made sequences, the alarm logic (identity when off,
less flicker when on), and the metrics of a held-state sequence through the paper's metric code."""

import numpy as np
import pytest

from pumpdiag_cli.config import Config, load_config
from pumpdiag_cli.diagnosis.metrics import single_fault_metrics
from pumpdiag_cli.diagnosis.probability import assess
from pumpdiag_cli.diagnosis.verdict import (
    UNKNOWN,
    changes_after,
    decision_p,
    episodes,
    held_states,
    truth_metrics,
    verdict,
)
from pumpdiag_cli.errors import ConfigError

U = UNKNOWN


def probs_of(states, m=3, high=0.97):
    """Probabilities whose Eq. 13 assessment is ``states`` (−1: all three at 1/3)."""
    states = np.asarray(states)
    p = np.full((*states.shape, m), (1 - high) / (m - 1))
    for i in range(m):
        p[states == i] = np.where(np.arange(m) == i, high, (1 - high) / (m - 1))
    p[states == U] = 1.0 / m
    return p


def test_episodes_of_a_hand_made_sequence():
    #        0  1  2  3  4  5  6  7  8  9
    held = [0, 0, 1, 1, U, 1, 0, 2, 2, 2]
    p = probs_of(held)
    p[3, 1] = 0.99     # the peak of the first S1 episode
    p[3, 0] = 0.005
    p[3, 2] = 0.005
    e = episodes(np.array([held]), p[None])
    assert e.start.tolist() == [2, 4, 5, 7]
    assert e.end.tolist() == [3, 4, 5, 9]
    assert e.state.tolist() == [1, U, 1, 2]
    assert e.alarm.tolist() == [1, 1, 1, 2]           # two stretches away from normal
    np.testing.assert_allclose(e.peak_p, [0.99, 1 / 3, 0.97, 0.97])
    v = verdict(np.array([held]), p[None], e)
    assert v.first_alarm.tolist() == [2] and v.episodes.tolist() == [4] and v.alarms.tolist() == [2]
    assert v.isolated.tolist() == [2] and v.isolated_step.tolist() == [7]   # the last fault held, from its first step
    assert v.final_state.tolist() == [2] and v.final_p.tolist() == [0.97]


def test_a_run_that_never_alarms_has_no_episode_and_no_isolation():
    held = np.zeros((2, 5), dtype=int)
    v = verdict(held, probs_of(held))
    assert v.first_alarm.tolist() == [-1, -1] and v.isolated.tolist() == [-1, -1]
    assert v.episodes.tolist() == [0, 0] and v.final_state.tolist() == [0, 0]


def test_alarm_logic_off_is_the_assessed_state():
    rng = np.random.default_rng(1)
    assessed = rng.integers(-1, 4, size=(3, 2, 50))
    np.testing.assert_array_equal(held_states(assessed, 1, None, 1), assessed)


def test_alarm_logic_with_k_equal_1_and_m_equal_1_but_wide_window_is_still_the_assessed_state():
    # n > 1 with k = 1 changes nothing: one sighting in the window is enough, the newest wins
    rng = np.random.default_rng(2)
    assessed = rng.integers(-1, 4, size=(4, 60))
    np.testing.assert_array_equal(held_states(assessed, 1, 5, 1), assessed)


def reference_held(assessed, confirm, window, clear):
    """The alarm logic step by step, one row at a time, straight from its definition."""
    out = []
    for row in np.asarray(assessed).reshape(-1, assessed.shape[-1]):
        held, states = 0, []
        for k, a in enumerate(row):
            seen = row[max(0, k - window + 1):k + 1]
            confirmed = a != 0 and (seen == a).sum() >= confirm
            if held == 0 and a != 0 and (seen != 0).sum() >= confirm:
                held = a if confirmed else U
            elif held != 0 and a != 0 and a != held and confirmed:
                held = a
            elif held != 0 and k + 1 >= clear and (row[k - clear + 1:k + 1] == 0).all():
                held = 0
            states.append(held)
        out.append(states)
    return np.array(out).reshape(assessed.shape)


@pytest.mark.parametrize("confirm, window, clear", [(2, 2, 1), (3, 3, 3), (3, 5, 2), (1, 4, 4), (4, 6, 1)])
def test_alarm_logic_equals_its_step_by_step_definition(confirm, window, clear):
    rng = np.random.default_rng(confirm * 100 + window * 10 + clear)
    # sticky random sequences: long stretches with blips, like real assessments
    change = rng.random((3, 4, 200)) < 0.2
    values = rng.choice([-1, 0, 0, 1, 2, 3], size=(3, 4, 200))
    index = np.maximum.accumulate(np.where(change, np.arange(200), 0), axis=-1)
    assessed = np.take_along_axis(values, index, axis=-1)
    np.testing.assert_array_equal(held_states(assessed, confirm, window, clear),
                                  reference_held(assessed, confirm, window, clear))


def test_confirmation_ignores_one_step_blips_and_hysteresis_holds_through_dips():
    #           normal blip   fault with dips to unknown and to normal         cleared
    assessed = [0, 0, 1, 0, 0, 1, 1, 1, U, 1, 1, 0, 1, 1, U, U, U, 1, 0, 0, 0, 0]
    held = held_states(np.array(assessed), confirm=3, clear=3)
    #          blip ignored   raised after 3   held through the dips  unknown confirmed  cleared after 3 normals
    expected = [0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, U, U, U, U, 0, 0]
    assert held.tolist() == expected
    raw = episodes(np.array([assessed]), probs_of([assessed])).state
    logic = episodes(held[None], probs_of(held[None])).state
    assert len(raw) == 7 and len(logic) == 2


def test_k_of_n_raises_on_scattered_sightings():
    assessed = [0, 2, 0, 2, 0, 2, 0, 0, 0, 0]
    held = held_states(np.array(assessed), confirm=3, window=5, clear=2)
    assert held.tolist() == [0, 0, 0, 0, 0, 2, 2, 0, 0, 0]


def test_alarm_logic_reduces_flicker_and_false_alarms_on_noisy_sequences():
    # a true fault from step 100 whose assessment drops to unknown on 15 % of steps, and
    # one-step false alarms before onset on 3 % of steps
    rng = np.random.default_rng(7)
    runs, steps = 50, 300
    assessed = np.where(np.arange(steps) >= 100, 1, 0) * np.ones((runs, 1), dtype=int)
    assessed[:, 120:] = np.where(rng.random((runs, 180)) < 0.15, U, 1)
    assessed[:, :100] = np.where(rng.random((runs, 100)) < 0.03, 2, 0)
    held = held_states(assessed, confirm=3, clear=3)
    iso = np.full(runs, 100)
    assert changes_after(assessed, iso).mean() > 20
    assert changes_after(held, iso).max() <= changes_after(assessed, iso).min()
    assert (held[:, :100] != 0).sum() < (assessed[:, :100] != 0).sum() / 5
    # the price: raising takes k − 1 more steps
    assert (np.argmax(held[:, 100:] == 1, axis=1) == 2).all()


def test_decision_probabilities_give_the_same_metrics_as_the_probabilities():
    rng = np.random.default_rng(3)
    p = rng.dirichlet(np.full(4, 0.3), size=(6, 120))
    state = assess(p, 0.95)
    a = single_fault_metrics(p, 2, 40, 50, 0.95)
    b = single_fault_metrics(decision_p(state, 4), 2, 40, 50, 0.95)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_truth_metrics_follow_each_runs_own_truth():
    rng = np.random.default_rng(4)
    p = rng.dirichlet(np.full(4, 0.3), size=(5, 2, 90))
    true_index = np.array([1, 1, 3, -2, -1])
    onset = np.array([30, 30, 20, 0, 30])
    ramp = np.array([40, 40, 50, 1, 40])
    m = truth_metrics(p, None, true_index, onset, ramp, 0.95)
    for r in (0, 2):
        ref = single_fault_metrics(p[r], int(true_index[r]), int(onset[r]), int(ramp[r]), 0.95)
        np.testing.assert_array_equal(m["eps_d"][r], ref["eps_d"])
        np.testing.assert_array_equal(m["eps_i"][r], ref["eps_i"])
        det = np.where(np.isnan(ref["eps_d"]), np.nan, ref["eps_d"] * ramp[r] + onset[r])
        np.testing.assert_allclose(m["detection_step"][r], det)
    assert np.isnan(m["eps_d"][3]).all()                     # no truth: nothing measured
    assert np.isnan(m["eps_i"][4]).all() and not np.isnan(m["false_alarm_steps"][4]).any()


def test_alarm_config_is_validated_and_off_by_default():
    assert not Config().diagnosis.alarm.enabled
    on = load_config(None, ["diagnosis.alarm.confirm_steps=3", "diagnosis.alarm.clear_steps=5"]).diagnosis.alarm
    assert on.enabled and on.window == 3
    for bad in ("diagnosis.alarm.confirm_steps=0", "diagnosis.alarm.window_steps=2",
                "diagnosis.alarm.clear_step=2", "diagnosis.alarm.clear_steps=2.5"):
        with pytest.raises(ConfigError, match="diagnosis.alarm"):
            load_config(None, ["diagnosis.alarm.confirm_steps=3", bad])
