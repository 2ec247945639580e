"""The stream's fast paths give the numbers of the plain ones: the compiled shared path
(:mod:`pumpdiag_cli.monitor.fastpath`) against the numpy path of ``stream._diagnose_group``
(with numba's loops, and with numpy's reference loops), and the bulk CSV parse against the
line-by-line one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pumpdiag_cli.config import load_config
from pumpdiag_cli.monitor.parse import Parser

pytest.importorskip("numba")

#: A small SVM, the alarm logic on (2 of 3, clear after 2), a plant a little noisier than
#: the model, a short NIS window, a status every 7 steps.
SETS = ["svm.train_steps_per_state=60", "schedule.normal_steps=30", "schedule.ramp_steps=50",
        "schedule.fault_steps=40", "diagnosis.alarm.confirm_steps=2", "diagnosis.alarm.window_steps=3",
        "diagnosis.alarm.clear_steps=2", "plant.relative_sigma=0.012", "monitor.nis_window=10",
        "monitor.nis_ratio=1.5", "monitor.report_every=7"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from pumpdiag_cli.commands.common import load_or_train, quiet
    from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate

    config = load_config(None, SETS)
    models = load_or_train(config, None, tmp_path_factory.mktemp("svm"), quiet)
    ys = [simulate(config, scenario_by_name(config, f), [i])[0] for i, f in enumerate(("S2", "S1", "S3"))]
    # a burst of 4 % noise on pump p0 while it is healthy: model_misfit, then model_fits
    ys[0][4:14] *= 1.0 + 0.04 * np.random.default_rng(1).standard_normal((10, 5))
    lines = ["run,time,N,M,p_i,p_o,q"]
    for k in range(len(ys[0])):
        lines += [f"p{i},{k * 0.5!r}," + ",".join(repr(float(v)) for v in y[k]) for i, y in enumerate(ys)]
    return config, models["S0"], lines


def _stream(config, model, lines, fast: bool, cuts, monkeypatch=None, extra=None):
    from pumpdiag_cli.monitor import fastpath
    from pumpdiag_cli.monitor.stream import Core, Fleet, advance

    core = Core(config, model, [0, 1, 2, 3], extra)
    if extra:
        core.event_methods = list(range(len(core.labels)))
    core.fast = fastpath.SharedPath(core)
    assert core.fast.usable or not fast
    core.fast.usable = fast
    fleet, parser, events, probabilities = Fleet.empty(core), Parser(np.ones(5)), [], []
    for a, b in zip(cuts[:-1], cuts[1:]):
        out = advance(core, fleet, parser.parse_many(lines[a:b]), keep_probabilities=True)
        events += out.events
        probabilities += out.probabilities
    return fleet, events, probabilities


def _cuts(n: int, seed: int) -> list[int]:
    """Batches of 1 to 20 lines, as a stream's reads come."""
    ends = np.cumsum(np.random.default_rng(seed).integers(1, 21, size=n))
    return [0, *ends[ends < n].tolist(), n]


def _same(a, b, tol: float) -> None:
    """Equal, floats to ``tol`` (relative to 1), everything else exactly."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k], tol)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y, tol)
    elif isinstance(a, float) and not isinstance(b, str):
        assert math.isclose(a, b, rel_tol=0, abs_tol=tol * max(1.0, abs(a))), (a, b)
    else:
        assert a == b


#: Every method of diagnose --method beside MM, SVM and SVM-MM (:mod:`pumpdiag_cli.monitor.methods`).
EXTRA = ["IMM", "log-linear", "chi2", "CUSUM", "GLR-mean", "GLR-ramp"]


@pytest.mark.parametrize("reference_loops, extra", [("numba", None), ("numpy", None), ("numba", EXTRA),
                                                    ("numpy", EXTRA)])
def test_fast_shared_path_equals_the_numpy_path(setup, monkeypatch, reference_loops, extra):
    """Events (alarms, held changes, status, model_misfit / model_fits), every sample's
    probabilities and the fleet's state after the stream: the same, states exactly and
    probabilities to 1e-12 (to the bit against the same numba loops); with IMM,
    log-linear and the detectors streamed too (each method's events)."""
    config, model, lines = setup
    cuts = _cuts(len(lines), 3)
    fleet, events, probabilities = _stream(config, model, lines, True, cuts, extra=extra)
    if reference_loops == "numpy":
        monkeypatch.setenv("PUMPDIAG_NUMBA", "0")
    ref_fleet, ref_events, ref_probabilities = _stream(config, model, lines, False, cuts, extra=extra)
    if extra:
        raised = {e["method"] for e in events if e["event"] == "alarm_raised"}
        assert {"IMM", "log-linear", "CUSUM", "GLR-mean"} <= raised, raised
        for name in ("ext_prior", "det_chi2", "det_cusum", "det_glr_mean", "det_glr_ramp"):
            np.testing.assert_allclose(getattr(fleet, name), getattr(ref_fleet, name), rtol=0, atol=tol_of(reference_loops),
                                       err_msg=name)
        np.testing.assert_array_equal(fleet.det_gate, ref_fleet.det_gate)
    tol = tol_of(reference_loops)
    kinds = {e["event"] for e in events}
    assert {"alarm_raised", "status", "model_misfit", "model_fits", "model_fit"} <= kinds, kinds
    # the severity filters' numpy batch and compiled loop agree to ~1e-12 in ŝ, which the RUL's
    # quadratic can amplify ×100: their events to 1e-9 against numpy's loops
    severity = [e for e in events if e["event"] == "severity"]
    ref_severity = [e for e in ref_events if e["event"] == "severity"]
    assert severity
    _same(severity, ref_severity, tol and 1e-9)
    _same([e for e in events if e["event"] != "severity"], [e for e in ref_events if e["event"] != "severity"], tol)
    _same(probabilities, ref_probabilities, tol)
    for name in ("status", "steps", "held", "alarms", "recent", "normal_run", "alarmed", "value", "misfit"):
        np.testing.assert_array_equal(getattr(fleet, name), getattr(ref_fleet, name), err_msg=name)
    for name in ("x", "prior", "held_p", "nis", "tail"):
        np.testing.assert_allclose(getattr(fleet, name), getattr(ref_fleet, name), rtol=0, atol=tol, err_msg=name)


def tol_of(reference_loops: str) -> float:
    return 0.0 if reference_loops == "numba" else 1e-12


def _p1_behind(lines: list[str], others: int, own: int) -> list[str]:
    """The stream ``lines`` (header first) with pump p1 falling behind: the other pumps'
    first ``others`` rows, then p1's first ``own``, then the rest of each."""
    header, rows = lines[0], lines[1:]
    late = [r for r in rows if r.startswith("p1,")]
    early = [r for r in rows if not r.startswith("p1,")]
    return [header, *early[:others], *late[:own], *early[others:], *late[own:]]


def test_fast_path_on_some_pumps_of_a_fleet(setup):
    """A pump that falls behind (its samples arrive later) is a group of its own, gathered
    and scattered by its slot: the same as the numpy path."""
    config, model, lines = setup
    shuffled = _p1_behind(lines, 90, 20)
    cuts = _cuts(len(shuffled), 5)
    fleet, events, probabilities = _stream(config, model, shuffled, True, cuts)
    ref_fleet, ref_events, ref_probabilities = _stream(config, model, shuffled, False, cuts)
    assert events == ref_events and probabilities == ref_probabilities
    np.testing.assert_array_equal(fleet.x, ref_fleet.x)
    np.testing.assert_array_equal(fleet.prior, ref_fleet.prior)


def test_bulk_parse_gives_each_lines_record():
    """A block of plain rows is converted in bulk; a block with any unusual line (bad
    number, missing or negative channel, bad pump, JSON, blank, another width, spaces)
    line by line: either way the records of :meth:`Parser.parse`."""
    rows = ["run,time,N,M,p_i,p_o,q", "p0,0.1,1450,12.5,0.28,16,7.1", "p1, 0.2 ,1450.5,12,0.3,16.5,7",
            "p0,0.3,1e3,12.5,0.28,16,7.5"]
    odd = ["p0,0.4,1450,,0.28,16,7", "p0,x,1450,12,0.28,16,7", "p0,0.5,1450,-1,0.28,16,7", "bad pump!,0.6,1,1,1,1,1",
           '{"run": "p2", "time": 0.7, "N": 1, "M": 2, "p_i": 3, "p_o": 4, "q": 5}', "", "p0,0.8,1", " p0,0.9,1,1,1,1,1",
           "p0,1.0,inf,1,1,1,1", "p0,1.1,nan,1,1,1,1"]
    factors = np.array([1.0, 2.0, 1e5, 1e5, 1.0 / 60000])
    for block in (rows[1:], rows[1:] + odd, odd[:1] + rows[1:], rows[1:] * 50):
        bulk, single = Parser(factors), Parser(factors)
        bulk.parse(rows[0])
        single.parse(rows[0])
        got = bulk.parse_many(block)
        expected = [r for r in map(single.parse, block) if r is not None]
        assert len(got) == len(expected)
        for g, e in zip(got, expected):
            assert (g.pump, g.time, g.label, g.problem, g.channels_dropped) == \
                   (e.pump, e.time, e.label, e.problem, e.channels_dropped)
            assert (g.y is None) == (e.y is None)
            if g.y is not None:
                np.testing.assert_array_equal(g.y, e.y)


@pytest.mark.parametrize("severity_from", ["start", "reported"])
def test_compiled_severity_step_equals_its_numpy_reference(setup, monkeypatch, severity_from):
    """The stream's severity step as one compiled call for all pumps × faults
    (:func:`severity_kernel._stream_rows`) against :func:`monitor.severity.advance_numpy` (the
    filters in numpy's batch, the reported fault, the limit and the RUL in numpy): the same
    severity events (reports and limit_reached, 1e-9: the RUL's quadratic amplifies the
    filters' rounding) and the same severity state after random batches, with a pump behind."""
    from pumpdiag_cli.monitor import severity as sev

    config, model, lines = setup
    config = load_config(None, [*SETS, "monitor.report_every=3", f"monitor.severity_from={severity_from}"])
    shuffled = _p1_behind(lines, 60, 15)
    cuts = _cuts(len(shuffled), 11)
    fleet, events, _ = _stream(config, model, shuffled, True, cuts)
    monkeypatch.setattr(sev, "advance", sev.advance_numpy)
    ref_fleet, ref_events, _ = _stream(config, model, shuffled, True, cuts)
    severity = [e for e in events if e["event"] == "severity"]
    assert {e["reason"] for e in severity} == {"report", "limit_reached"}
    assert {e["state"] for e in severity} >= {"S1", "S2"}
    _same(severity, [e for e in ref_events if e["event"] == "severity"], 1e-9)
    for name in ("sev_on", "sev_last", "sev_reached"):
        np.testing.assert_array_equal(getattr(fleet, name), getattr(ref_fleet, name), err_msg=name)
    for name in ("sev_x", "sev_P", "sev_mu", "sev_t0"):
        np.testing.assert_allclose(getattr(fleet, name), getattr(ref_fleet, name), rtol=0, atol=1e-9, err_msg=name)


def test_compiled_rul_quantile_equals_numpys():
    """:func:`severity_kernel._rul_quantile` (one number, compiled) against
    :func:`rul._quantile` (numpy) on growing, shrinking, still, already-past, unknown and
    degenerate (zero-variance) severities, at the median and both interval ends."""
    from pumpdiag_cli.prognosis.rul import _quantile
    from pumpdiag_cli.prognosis.severity_kernel import kernel

    kernel("stream")
    from pumpdiag_cli.prognosis.severity_kernel import _rul_quantile  # compiled by kernel()

    rng = np.random.default_rng(4)
    n = 400
    s = rng.uniform(-0.5, 1.5, n)
    rate = rng.normal(0.0, 0.02, n)
    C = rng.uniform(0.0, 0.05, n) ** 2
    A = rng.uniform(0.0, 0.01, n) ** 2
    B = rng.uniform(-0.9, 0.9, n) * np.sqrt(C * A)
    rate[:20], A[20:40], C[40:60], B[40:60], s[60:65] = 0.0, 0.0, 0.0, 0.0, np.nan
    s[65:80] = 1.2           # past the limit
    cov = np.stack([np.stack([C, B], -1), np.stack([B, A], -1)], -2)
    for z in (0.0, -1.6448536269514722, 1.6448536269514722):
        expected = _quantile(s, rate, cov, np.ones(n), z)
        got = np.array([_rul_quantile(*v, 1.0, z) for v in zip(s, rate, C, B, A)])
        assert np.isfinite(expected).any() and np.isinf(expected).any() and (expected == 0).any()
        np.testing.assert_array_equal(got, expected)
