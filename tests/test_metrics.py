"""ε_d, ε_i and the extra counts on hand-written probability sequences (SPEC §7)."""

import numpy as np

from pumpdiag_cli.diagnosis.metrics import single_fault_metrics, summarise


def sequence(steps, states, segments):
    """A probability sequence (steps, m) from (start, stop, dominant state, p) segments."""
    p = np.full((steps, states), 0.0)
    for start, stop, state, value in segments:
        p[start:stop] = (1 - value) / (states - 1)
        p[start:stop, state] = value
    return p


def test_detection_and_isolation_steps_from_onset():
    # onset 10, T = 20: normal until step 17, unknown 17–21, fault 2 from step 22
    p = sequence(40, 3, [(0, 17, 0, 0.96), (17, 22, 1, 0.5), (22, 40, 2, 0.97)])
    m = single_fault_metrics(p, 2, onset=10, ramp_steps=20, threshold=0.95)
    assert m["eps_d"] == (17 - 10) / 20
    assert m["eps_i"] == (22 - 10) / 20
    assert m["false_alarm_steps"] == 0 and m["wrong_isolation_steps"] == 0
    assert m["unknown_steps"] == 5


def test_never_detected_and_never_isolated_are_nan_not_numbers():
    p = sequence(30, 3, [(0, 30, 0, 0.97)])
    m = single_fault_metrics(p, 1, onset=10, ramp_steps=10, threshold=0.95)
    assert np.isnan(m["eps_d"]) and np.isnan(m["eps_i"])
    # detected but never isolated
    p = sequence(30, 3, [(0, 15, 0, 0.97), (15, 30, 1, 0.6)])
    m = single_fault_metrics(p, 1, onset=10, ramp_steps=10, threshold=0.95)
    assert m["eps_d"] == 0.5 and np.isnan(m["eps_i"])


def test_false_alarms_before_onset_and_detection_only_counts_from_onset():
    p = sequence(30, 3, [(0, 3, 0, 0.97), (3, 5, 1, 0.97), (5, 20, 0, 0.97), (20, 30, 1, 0.97)])
    m = single_fault_metrics(p, 1, onset=10, ramp_steps=10, threshold=0.95)
    assert m["false_alarm_steps"] == 2
    assert m["eps_d"] == 1.0 and m["eps_i"] == 1.0   # the alarm at step 3 is not a detection


def test_wrong_isolation_steps_count_another_fault_above_threshold():
    # the paper's S4 → S3 case: the wrong fault (1) is held for 6 steps, then the true one (2)
    p = sequence(40, 3, [(0, 12, 0, 0.96), (12, 18, 1, 0.97), (18, 40, 2, 0.97)])
    m = single_fault_metrics(p, 2, onset=10, ramp_steps=20, threshold=0.95)
    assert m["wrong_isolation_steps"] == 6
    assert m["eps_d"] == 0.1 and m["eps_i"] == 0.4


def test_fault_outside_the_model_set_has_no_isolation_and_every_fault_is_wrong():
    p = sequence(30, 3, [(0, 12, 0, 0.96), (12, 15, 2, 0.97), (15, 30, 1, 0.5)])
    m = single_fault_metrics(p, None, onset=10, ramp_steps=10, threshold=0.95)
    assert np.isnan(m["eps_i"]) and m["wrong_isolation_steps"] == 3 and m["unknown_steps"] == 15


def test_metrics_vectorise_over_leading_axes():
    a = sequence(30, 3, [(0, 15, 0, 0.97), (15, 30, 1, 0.97)])
    b = sequence(30, 3, [(0, 30, 0, 0.97)])
    m = single_fault_metrics(np.stack([a, b]), 1, onset=10, ramp_steps=10, threshold=0.95)
    np.testing.assert_array_equal(m["eps_d"], [0.5, np.nan])


def test_summary_ignores_never_in_the_median_and_counts_it():
    s = summarise(np.array([0.1, 0.2, 0.3, np.nan]))
    assert s["median"] == 0.2 and s["never"] == 1 and s["n"] == 4
    s = summarise(np.array([np.nan, np.nan]))
    assert np.isnan(s["median"]) and s["never"] == 2


def test_online_metrics_equal_the_batch_metrics():
    from pumpdiag_cli.diagnosis.metrics import OnlineMetrics

    rng = np.random.default_rng(4)
    # sticky random sequences so that crossings, alarms and wrong isolations all occur
    logits = np.cumsum(rng.normal(scale=0.8, size=(6, 3, 60, 4)), axis=2)
    p = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    for true_index in (2, None):
        batch = single_fault_metrics(p, true_index, onset=15, ramp_steps=20, threshold=0.9)
        online = OnlineMetrics((6, 3), true_index, onset=15, ramp_steps=20, threshold=0.9)
        for k in range(60):
            online.update(k, np.moveaxis(p[:, :, k], -1, 0))
        got = online.result()
        for key, value in batch.items():
            np.testing.assert_array_equal(got[key], value, err_msg=key)
        assert np.nansum(batch["eps_d"]) > 0 and batch["false_alarm_steps"].sum() > 0


def test_summary_of_equal_groups_equals_the_per_group_summary():
    """sweep-alpha's one-array summary (every α_p has the same seeds) gives the same columns
    and numbers as the per-group pandas summary it replaced, never-reached seeds included."""
    import pandas as pd

    from pumpdiag_cli.report.tables import summary_frame, summary_of_groups

    rng = np.random.default_rng(7)
    groups, seeds = 5, 37
    values = {"eps_d": rng.uniform(0, 1, (groups, seeds)), "eps_i": rng.uniform(0.5, 1.5, (groups, seeds)),
              "false_alarm_steps": rng.integers(0, 9, (groups, seeds)).astype(float),
              "wrong_isolation_steps": rng.integers(0, 90, (groups, seeds)).astype(float)}
    values["eps_i"][rng.uniform(size=(groups, seeds)) < 0.2] = np.nan
    values["eps_d"][3] = np.nan                                   # a group that never detects
    alphas = [0.9, 0.925, 0.95, 0.975, 1.0]
    long = pd.DataFrame({"scenario": "S2", "alpha_p": np.repeat(alphas, seeds),
                         **{k: v.reshape(-1) for k, v in values.items()}})
    expected = summary_frame(long, keys=("scenario", "alpha_p"))
    got = summary_of_groups({"scenario": ["S2"] * groups, "alpha_p": alphas}, values)
    pd.testing.assert_frame_equal(got, expected, check_exact=True)
