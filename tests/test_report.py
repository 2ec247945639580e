"""The REPORT's reading of the paper's claims: a tie is a tie, "never" is later than any
step, a row holds only where every case is strictly better, and the S4 → S3 count is the
plain count of steps it says it is."""

import math

import numpy as np
import pandas as pd

from pumpdiag_cli.report.report_md import (
    NO,
    TIE,
    YES,
    Cell,
    Check,
    checks_table,
    earlier,
    held_steps,
    more,
    single_fault_checks,
    verdict,
)


def test_earlier_orders_never_after_every_step_and_calls_equal_a_tie():
    assert earlier(0.1, 0.2).outcome == YES
    assert earlier(0.2, 0.1).outcome == NO
    assert earlier(0.15, 0.15).outcome == TIE
    assert earlier(0.9, math.nan).outcome == YES        # isolating beats never isolating
    assert earlier(math.nan, 0.9).outcome == NO
    assert earlier(math.nan, math.nan).outcome == TIE
    assert more(1.0, 1.0).outcome == TIE and more(2.0, 1.0).outcome == YES


def test_a_row_of_ties_is_not_reported_as_holding():
    tie = Check("c", {"S1": Cell("", TIE), "S2": Cell("", TIE)})
    mixed = Check("c", {"S1": Cell("", YES), "S2": Cell("", TIE), "S3": Cell("", NO)})
    assert verdict(Check("c", {"S1": Cell("", YES)})) == "**holds**"
    assert "tie" in verdict(tie) and "holds" not in verdict(tie)
    assert verdict(mixed) == "holds for S1; tie for S2; **not** for S3"


def _t3(d98, d95):
    rows = []
    for f, (a, b) in {"S1": (d98, d95), "S2": (d98, d95)}.items():
        for method, alpha, eps_d, fa in (("MM", 1.0, 0.5, 0.0), ("SVM", 0.0, 0.01, 8.0),
                                         ("SVM-MM", 0.98, a, 0.5), ("SVM-MM", 0.95, b, 1.0)):
            rows.append({"scenario": f, "method": method, "alpha_p": alpha, "eps_d_median": eps_d,
                         "eps_i_median": 0.7 if method != "MM" else 0.8, "false_alarm_steps_mean": fa})
    return pd.DataFrame(rows)


def test_more_so_at_095_with_equal_eps_d_is_a_tie_in_the_table():
    checks = single_fault_checks(_t3(0.2, 0.2), ["S1", "S2"], [0.98, 0.95])
    row = next(c for c in checks if c.claim.startswith("detection more so at 0.95"))
    assert verdict(row) == "**tie** (not confirmed)"
    assert "| 0.200 = 0.200 | 0.200 = 0.200 | **tie** (not confirmed) |" in checks_table([row], ["S1", "S2"])
    strict = single_fault_checks(_t3(0.2, 0.1), ["S1", "S2"], [0.98, 0.95])
    assert verdict(next(c for c in strict if c.claim.startswith("detection more so"))) == "**holds**"


def test_held_steps_counts_steps_after_onset_above_the_threshold():
    rng = np.random.default_rng(1)
    p = rng.dirichlet(np.ones(5) * 0.2, size=(3, 60))          # (seeds, steps, states)
    states = ("S0", "S1", "S2", "S3", "S4")
    got = held_steps(p, states, "S3", onset=20, threshold=0.6)
    want = [sum(1 for k in range(20, 60) if p[s, k, 3] > 0.6) for s in range(3)]
    assert got.tolist() == want and sum(want) > 0
