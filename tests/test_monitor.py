"""`pumpdiag monitor`: a stream gives diagnose's numbers (to 1e-12, the same alarms) through
stdin, --follow and an MQTT broker; survives SIGKILL with --state; bad input never stops it."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import run_cli

from pumpdiag_cli.config import load_config
from pumpdiag_cli.monitor.alarm import initial_alarm, run_held

ROOT = Path(__file__).resolve().parents[1]
#: Short runs (140 steps), a small SVM, the alarm logic on (2 of 3, clear after 2), and data
#: from a plant that is not the model's twin (its noise 1.3 % instead of 1 %, a bias on M).
SETS = ["svm.train_steps_per_state=100", "schedule.normal_steps=40", "schedule.ramp_steps=60",
        "schedule.fault_steps=40", "diagnosis.alarm.confirm_steps=2", "diagnosis.alarm.window_steps=3",
        "diagnosis.alarm.clear_steps=2", "plant.relative_sigma=0.013", "plant.bias_relative=[0, 0.004, 0, 0, 0]",
        "monitor.history_probabilities=true", "monitor.batch_records=37", "monitor.checkpoint_every=50"]
FAULTS = ("S2", "S1", "S3", "S4", "S2")
ALARMS = ("alarm_raised", "held_changed", "alarm_cleared")


def _sets(extra=()):
    return [a for s in [*SETS, *extra] for a in ("--set", s)]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """The model file, and recordings of 1 and 5 interleaved pumps (CSV, a `run` column)."""
    from pumpdiag_cli.commands.train_svm import run_train_svm
    from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate

    root = tmp_path_factory.mktemp("monitor")
    config = load_config(None, SETS)
    run_train_svm(config=config, out=root / "svm")
    frames = []
    for i, fault in enumerate(FAULTS):
        y = simulate(config, scenario_by_name(config, fault), [i])[0]
        steps = np.arange(len(y))
        frames.append(pd.DataFrame({"run": f"p{i}", "step": steps, "time": np.round(steps * 0.1, 1),
                                    **{c: y[:, j] for j, c in enumerate(("N", "M", "p_i", "p_o", "q"))}}))
    fleet = pd.concat(frames).sort_values(["step", "run"], kind="stable").drop(columns="step")
    fleet.to_csv(root / "fleet.csv", index=False, float_format="%.17g")
    frames[0].drop(columns="step").to_csv(root / "one.csv", index=False, float_format="%.17g")
    return root


def _diagnose(work: Path, name: str, extra=(), tag: str = "") -> Path:
    """diagnose --measurements on the recording: probabilities.parquet (full precision), alarms.csv."""
    from pumpdiag_cli.commands.diagnose import run_diagnose

    out = work / f"diagnose-{name}{tag}"
    if not out.exists():
        run_diagnose(config=load_config(None, [*SETS, *extra]), out=out, model=work / "svm" / "svm.skops",
                     measurements=work / f"{name}.csv", fmt="parquet", figures=False)
    return out


def _monitor(work: Path, *args, stdin=None, env=None, extra=(), timeout=120):
    """``pumpdiag monitor`` with the test's sets and model: in this process (:func:`run_cli`),
    or with ``env`` (``PUMPDIAG_MONITOR_KILL_AFTER``: it SIGKILLs itself) a process of its own."""
    argv = ["monitor", *_sets(extra), "--model", str(work / "svm" / "svm.skops"), "--method", "all", *args]
    if not env:
        return run_cli(argv, stdin=stdin, cwd=work)
    return subprocess.run([sys.executable, "-m", "pumpdiag_cli", *argv], input=stdin,
                          capture_output=True, text=True, timeout=timeout, cwd=work,
                          env={**os.environ, "PYTHONPATH": str(ROOT), **env})


def _events(stdout: str) -> list[dict]:
    return [json.loads(line) for line in stdout.splitlines() if line.strip()]


def _episodes(events: list[dict], steps: dict[str, int]) -> pd.DataFrame:
    """Alarm episodes (as alarms.csv has them) from the alarm events."""
    rows = []
    open_: dict = {}
    for e in sorted((e for e in events if e["event"] in ALARMS), key=lambda e: e["seq"]):
        key = (e["pump"], e["method"], e["alpha_p"])
        if key in open_:
            state, start = open_.pop(key)
            rows.append((*key, state, start, e["step"] - 1))
        if e["event"] != "alarm_cleared":
            open_[key] = (e["state"], e["step"])
    for key, (state, start) in open_.items():
        rows.append((*key, state, start, steps[key[0]] - 1))
    cols = ["run", "method", "alpha_p", "state", "start_step", "end_step"]
    return pd.DataFrame(rows, columns=cols).sort_values(cols).reset_index(drop=True)


def assert_same_as_diagnose(reference: Path, history: Path, events: list[dict], each_method: bool = False) -> None:
    ref = pd.read_parquet(reference / "probabilities.parquet")
    with sqlite3.connect(history) as db:
        got = pd.read_sql("SELECT * FROM probabilities", db).rename(columns={"pump": "run"})
    both = ref.merge(got, on=["run", "step", "method", "alpha_p"], suffixes=("", "_stream"))
    assert len(both) == len(ref) == len(got)
    p_cols = [c for c in ref if c.startswith("p_")]
    worst = max(float(np.abs(both[c] - both[f"{c}_stream"]).max()) for c in p_cols)
    assert worst <= 1e-12, worst
    assert (both["state"] == both["state_stream"]).all()
    assert (both["held"] == both["held_stream"]).all()
    alarms = pd.read_csv(reference / "alarms.csv")
    cols = ["run", "method", "alpha_p", "state", "start_step", "end_step"]
    expected = alarms[cols].sort_values(cols).reset_index(drop=True)
    steps = ref.groupby("run")["step"].max().add(1).to_dict()
    pd.testing.assert_frame_equal(_episodes(events, steps), expected, check_dtype=False)
    assert len(expected) > 3   # the recordings do raise alarms
    if each_method:   # and every method does
        assert set(expected["method"]) == set(ref["method"]), set(ref["method"]) - set(expected["method"])


# ---------------------------------------------------------------- the alarm logic, one step at a time

@pytest.mark.parametrize("k, n, m", [(1, 1, 1), (2, 3, 2), (3, 5, 4), (1, 4, 3), (2, 2, 1)])
def test_stepped_alarm_logic_equals_held_states(k, n, m):
    from pumpdiag_cli.diagnosis.verdict import held_states

    rng = np.random.default_rng(k * 100 + n * 10 + m)
    assessed = rng.choice([-1, 0, 0, 0, 1, 2], size=(40, 120), p=[0.1, 0.2, 0.3, 0.1, 0.2, 0.1])
    expected = held_states(assessed, k, n, m)
    state = initial_alarm((40,), n)
    pieces = []
    cuts = [0, 1, 7, 8, 50, 51, 120]
    for a, b in zip(cuts[:-1], cuts[1:]):   # in uneven pieces, as batches arrive
        state, held = run_held(state, assessed[:, a:b], k, n, m)
        pieces.append(held)
    np.testing.assert_array_equal(np.concatenate(pieces, axis=1), expected)


# ---------------------------------------------------------------- the same numbers as diagnose

@pytest.mark.parametrize("name", ["one", "fleet", "joined"])
def test_stdin_equals_diagnose(work, name):
    """1 pump, 5 interleaved, and 5 of which one joins half-way (its first sample at step 70)."""
    if name == "joined" and not (work / "joined.csv").exists():
        frame = pd.read_csv(work / "fleet.csv", dtype={"run": str})
        late = frame["run"] == "p4"
        frame = frame[~late | (frame["time"] >= 7.0)]
        frame.to_csv(work / "joined.csv", index=False, float_format="%.17g")
    reference = _diagnose(work, name)
    history = work / f"stdin-{name}.sqlite"
    history.unlink(missing_ok=True)
    run = _monitor(work, "--source", "-", "--history", str(history), stdin=(work / f"{name}.csv").read_text())
    assert run.returncode == 0, run.stderr
    assert "monitor's filters count samples" in run.stderr   # a stream's Δt does not scale Q (issue 25)
    events = _events(run.stdout)
    assert_same_as_diagnose(reference, history, events)
    assert not [e for e in events if e["event"] == "sample_dropped"]


def test_stdin_equals_diagnose_with_missing_channels(work):
    """Empty cells (a channel missing; a whole row missing): the pumps concerned leave the
    shared covariances for their own, as diagnose's general path does; reported, not dropped."""
    frame = pd.read_csv(work / "fleet.csv", dtype={"run": str})
    rows = frame.index[frame["run"] == "p1"]
    frame.loc[rows[50:53], "q"] = np.nan
    frame.loc[rows[90], ["N", "M", "p_i", "p_o", "q"]] = np.nan
    frame.loc[frame.index[frame["run"] == "p3"][70], "p_i"] = np.nan
    frame.to_csv(work / "gaps.csv", index=False, float_format="%.17g")
    reference = _diagnose(work, "gaps")
    history = work / "stdin-gaps.sqlite"
    history.unlink(missing_ok=True)
    run = _monitor(work, "--source", "-", "--history", str(history), stdin=(work / "gaps.csv").read_text())
    assert run.returncode == 0, run.stderr
    events = _events(run.stdout)
    assert_same_as_diagnose(reference, history, events)
    dropped = [e for e in events if e["event"] == "sample_dropped"]
    assert len(dropped) == 5 and {e["what"] for e in dropped} == {"channels"}


def test_stdin_equals_diagnose_with_a_residual_window(work, tmp_path_factory):
    """svm.residual_window = 3: the SVM's mean of the last residuals runs across batches."""
    from pumpdiag_cli.commands.diagnose import run_diagnose
    from pumpdiag_cli.commands.train_svm import run_train_svm

    root = tmp_path_factory.mktemp("window")
    sets = [*SETS, "svm.residual_window=3"]
    config = load_config(None, sets)
    run_train_svm(config=config, out=root / "svm")
    source = work / "fleet.csv"
    run_diagnose(config=config, out=root / "diagnose", model=root / "svm" / "svm.skops", measurements=source,
                 fmt="parquet", figures=False)
    history = root / "history.sqlite"
    run = run_cli(["monitor", *[a for x in sets for a in ("--set", x)], "--model", root / "svm" / "svm.skops",
                   "--method", "all", "--source", "-", "--history", history], stdin=source.read_text())
    assert run.returncode == 0, run.stderr
    assert_same_as_diagnose(root / "diagnose", history, _events(run.stdout))


#: Every method of diagnose --method, streamed.
ALL_METHODS = ["diagnosis.methods=[MM, SVM, SVM-MM, IMM, log-linear, chi2, CUSUM, GLR-mean, GLR-ramp]",
               "prognosis.write=false"]


@pytest.mark.parametrize("name", ["one", "fleet", "gaps"])
def test_every_method_equals_diagnose_method(work, name):
    """IMM, log-linear and the four detectors (diagnose --method's): each method's
    probabilities equal probabilities.parquet's to 1e-12 and its alarm episodes alarms.csv's,
    for 1 pump, 5 interleaved and 5 with missing channels (the general path)."""
    if name == "gaps" and not (work / "gaps.csv").exists():
        test_stdin_equals_diagnose_with_missing_channels(work)
    reference = _diagnose(work, name, ALL_METHODS, "-methods")
    history = work / f"methods-{name}.sqlite"
    history.unlink(missing_ok=True)
    run = _monitor(work, "--source", "-", "--history", str(history), stdin=(work / f"{name}.csv").read_text(),
                   extra=ALL_METHODS)
    assert run.returncode == 0, run.stderr
    events = _events(run.stdout)
    assert_same_as_diagnose(reference, history, events, each_method=name != "one")
    assert {e["method"] for e in events if e["event"] in ALARMS} >= {"IMM", "chi2", "CUSUM", "GLR-mean", "GLR-ramp"}


def test_method_option_streams_a_detector_and_a_restart_under_another_set_is_refused(work):
    """--method CUSUM alone streams it (diagnosis.methods left as it is): its events are
    diagnose --method CUSUM's; a checkpoint made with CUSUM is refused without it, naming it."""
    reference = _diagnose(work, "fleet", ["diagnosis.methods=[CUSUM]"], "-cusum")
    state = work / "state-cusum"
    shutil.rmtree(state, ignore_errors=True)
    text = (work / "fleet.csv").read_text()
    run = run_cli(["monitor", *_sets(), "--model", work / "svm" / "svm.skops", "--method", "cusum", "--source", "-",
                   "--state", state], stdin=text, cwd=work)
    assert run.returncode == 0, run.stderr
    events = [e for e in _events(run.stdout) if e["event"] in ALARMS]
    assert events and {e["method"] for e in events} == {"CUSUM"}
    alarms = pd.read_csv(reference / "alarms.csv")
    cols = ["run", "method", "alpha_p", "state", "start_step", "end_step"]
    steps = pd.read_parquet(reference / "probabilities.parquet").groupby("run")["step"].max().add(1).to_dict()
    pd.testing.assert_frame_equal(_episodes(events, steps), alarms[cols].sort_values(cols).reset_index(drop=True),
                                  check_dtype=False)
    again = _monitor(work, "--source", "-", "--state", str(state), stdin=text)
    assert again.returncode == 2 and "Traceback" not in again.stderr
    assert "methods streamed is" in again.stderr and '"CUSUM"' in again.stderr, again.stderr
    bad = _monitor(work, "--source", "-", "--method", "CUSUMM", stdin=text)
    assert bad.returncode == 2 and "CUSUMM" in bad.stderr and "Traceback" not in bad.stderr, bad.stderr


@pytest.mark.parametrize("name, extra", [("fleet", ()), ("gaps", ()),
                                         ("twin", ("plant.relative_sigma=0.01", "plant.bias_relative=[0, 0, 0, 0, 0]",
                                                   "schedule.normal_steps=130"))])
def test_model_fit_event_per_pump_equals_summary_json(work, name, extra):
    """One model_fit event per pump at its step 119 (the end of the check's window), with
    summary.json's model_fit numbers for that file: the test plant's noise (1.3 %, with a
    bias on M) fails it, with calibrate's advice in --format text; the model's twin, healthy
    through the window, passes."""
    if name == "gaps" and not (work / "gaps.csv").exists():
        test_stdin_equals_diagnose_with_missing_channels(work)
    if name == "twin" and not (work / "twin.csv").exists():   # a recording of the model's twin
        from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate

        config = load_config(None, [*SETS, *extra])
        y = simulate(config, scenario_by_name(config, "S2"), [0])[0]
        frame = pd.DataFrame({"run": "p0", "time": np.round(np.arange(len(y)) * 0.1, 1),
                              **{c: y[:, j] for j, c in enumerate(("N", "M", "p_i", "p_o", "q"))}})
        frame.to_csv(work / "twin.csv", index=False, float_format="%.17g")
    reference = _diagnose(work, name, extra)
    summary = {r["run"]: r["model_fit"] for r in json.loads((reference / "summary.json").read_text())["runs"]}
    text = (work / f"{name}.csv").read_text()
    run = _monitor(work, "--source", "-", stdin=text, extra=extra)
    assert run.returncode == 0, run.stderr
    fits = [e for e in _events(run.stdout) if e["event"] == "model_fit"]
    assert sorted(e["pump"] for e in fits) == sorted(summary)
    for e in fits:
        expected = summary[e["pump"]]
        assert e["step"] == 119 and (e["method"], e["alpha_p"]) == ("SVM-MM", 0.98)
        for key, value in expected.items():
            if isinstance(value, float):
                assert e[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
            else:
                assert e[key] == value, key
    assert {e["ok"] for e in fits} == ({True} if extra else {False})
    shown = _monitor(work, "--source", "-", "--format", "text", stdin=text, extra=extra)
    lines = [line for line in shown.stdout.splitlines() if " model_fit " in line]
    assert len(lines) == len(fits)
    if extra:
        assert all(line.endswith("model fit: ok") for line in lines), lines
    else:
        assert all("model fit: poor (NIS" in line and "run `pumpdiag calibrate --measurements" in line
                   for line in lines), lines


@pytest.mark.parametrize("name", ["one", "gaps"])
def test_severity_events_equal_diagnoses_severity_rows(work, name):
    """With a severity event at every step (monitor.report_every=1), the events are
    severity.csv's rows of the event methods, one for one (the same pumps, steps, methods
    and faults), with ŝ, its interval, ṡ and the RUL (steps, interval, time) to 1e-9, and
    limit_reached_step the first step so far whose ŝ reached the limit; "gaps" has
    missing channels, so some pumps' filters leave the shared covariances."""
    if name == "gaps" and not (work / "gaps.csv").exists():
        test_stdin_equals_diagnose_with_missing_channels(work)
    reference = _diagnose(work, name)
    rows = pd.read_parquet(reference / "severity.parquet")
    run = _monitor(work, "--source", "-", stdin=(work / f"{name}.csv").read_text(), extra=["monitor.report_every=1"])
    assert run.returncode == 0, run.stderr
    got = pd.DataFrame([{"run": e["pump"], "step": e["step"], "method": e["method"], "alpha_p": e["alpha_p"],
                         "state": e["state"], "s_hat_m": e["estimate"], "s_lo_m": e["lo"], "s_hi_m": e["hi"],
                         "s_rate_m": e["rate"], **{f"rul_{k}_m": e["rul"][k] for k in ("steps", "lo", "hi", "time")},
                         "reached_m": e["rul"]["limit_reached_step"], "reason": e["reason"]}
                        for e in _events(run.stdout) if e["event"] == "severity"])
    both = rows.merge(got, on=["run", "step", "method", "alpha_p"], how="outer", indicator=True)
    assert (both["_merge"] == "both").all(), both["_merge"].value_counts()
    assert len(both) > 200 and (both["fault"] == both["state"]).all()
    for col, mine in (("s_hat", "s_hat_m"), ("s_lo", "s_lo_m"), ("s_hi", "s_hi_m"), ("s_rate", "s_rate_m"),
                      ("rul_steps", "rul_steps_m"), ("rul_lo", "rul_lo_m"), ("rul_hi", "rul_hi_m"),
                      ("rul_time", "rul_time_m")):
        expected = both[col].to_numpy(dtype=float)
        value = both[mine].to_numpy(dtype=float)          # null (∞) → NaN
        finite = np.isfinite(expected)
        assert np.array_equal(finite, np.isfinite(value)), col
        assert np.abs(value[finite] - expected[finite]).max() <= 1e-9 * max(1.0, np.abs(expected[finite]).max()), col
    # limit_reached_step: the first step so far on which the method's ŝ of that fault reached s = 1
    hit = rows[rows["s_hat"] >= 1.0].groupby(["run", "method", "alpha_p", "fault"])["step"].min()
    first = [hit.get((r.run, r.method, r.alpha_p, r.fault), np.nan) for r in both.itertuples()]
    expected = np.where(np.asarray(first) <= both["step"].to_numpy(), first, np.nan)
    assert np.array_equal(expected, both["reached_m"].to_numpy(dtype=float), equal_nan=True)
    assert (both["reason"] == "limit_reached").sum() == len(hit) > 0
    assert (both["rul_steps"] > 0).any() and (both["rul_steps"] == 0).any()   # forecasts, and limits reached


def test_severity_from_reported_starts_each_faults_filter_where_it_is_first_reported(work):
    """monitor.severity_from=reported: a fault's filter starts at the step an event method
    first reports it; its events equal the batch filter of the file started there."""
    from pumpdiag_cli.prognosis.severity import estimate_severity
    from pumpdiag_cli.pump.faults import combined_theta

    extra = ["monitor.report_every=1", "monitor.severity_from=reported"]
    run = _monitor(work, "--source", "-", stdin=(work / "one.csv").read_text(), extra=extra)
    assert run.returncode == 0, run.stderr
    events = [e for e in _events(run.stdout) if e["event"] == "severity"]
    config = load_config(None, SETS)
    y = pd.read_csv(work / "one.csv")[["N", "M", "p_i", "p_o", "q"]].to_numpy()[None]
    faults = sorted({e["state"] for e in events})
    assert len(faults) >= 2
    for fault in faults:
        mine = [e for e in events if e["state"] == fault]
        first = min(e["step"] for e in mine)
        ref = estimate_severity(config, y, np.zeros((1, 4)), combined_theta(config, (fault,))[None],
                                np.array([first]))
        steps = np.array([e["step"] for e in mine])
        np.testing.assert_allclose([e["estimate"] for e in mine], ref.s[0, steps], rtol=0, atol=1e-9)
    # it changes the severity numbers: a checkpoint made under the other is refused
    state = work / "state-severity-from"
    shutil.rmtree(state, ignore_errors=True)
    assert _monitor(work, "--source", "-", "--state", str(state), stdin="N,M,p_i,p_o,q\n").returncode == 0
    again = _monitor(work, "--source", "-", "--state", str(state), stdin="N,M,p_i,p_o,q\n", extra=extra)
    assert again.returncode == 2 and 'monitor.severity_from is "start" there, "reported" now' in again.stderr


@pytest.mark.parametrize("name", ["one", "fleet"])
def test_follow_equals_diagnose_through_rotation(work, name):
    """A file of 1 or 5 pumps written while monitor follows it, rotated half-way (renamed, a
    new file at the path)."""
    reference = _diagnose(work, name)
    lines = (work / f"{name}.csv").read_text().splitlines(keepends=True)
    live = work / f"live-{name}.csv"
    live.unlink(missing_ok=True)
    history = work / f"follow-{name}.sqlite"
    history.unlink(missing_ok=True)
    proc = subprocess.Popen([sys.executable, "-m", "pumpdiag_cli", "monitor", *_sets(), "--model",
                             str(work / "svm" / "svm.skops"), "--method", "all", "--source", str(live), "--follow",
                             "--idle-exit", "2", "--history", str(history)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=work, env={**os.environ, "PYTHONPATH": str(ROOT)})
    _wait_for(proc, "watching")
    half = len(lines) // 2
    with open(live, "w") as fh:
        step = max(half // 8, 1)   # in pieces, as a logger writes
        for i in range(0, half, step):
            fh.write("".join(lines[i:min(i + step, half)]))
            fh.flush()
            time.sleep(0.2)
    _poll(lambda: _records_in(history) == half - 1, "the first half taken in", proc)   # then rotated
    live.rename(work / f"live-{name}.csv.1")
    with open(live, "w") as fh:   # the new file starts with its own header
        fh.write(lines[0] + "".join(lines[half:]))
    out, err = _communicate(proc, 120)
    assert proc.returncode == 0, err
    assert_same_as_diagnose(reference, history, _events(out))


# ---------------------------------------------------------------- restarts

@pytest.fixture(scope="module")
def uninterrupted(work):
    """An uninterrupted run of the 5-pump recording on stdin with --state and the ``--set``
    values ``extra`` (its folder and the finished process): run once per ``extra`` and shared by
    the restart tests below, which only read it."""
    runs = {}

    def run(extra=()):
        if extra not in runs:
            whole = work / f"whole-{len(runs)}"
            shutil.rmtree(whole, ignore_errors=True)
            done = _monitor(work, "--source", "-", "--state", str(whole), stdin=(work / "fleet.csv").read_text(),
                            extra=extra)
            assert done.returncode == 0, done.stderr
            runs[extra] = whole, done
        return runs[extra]
    return run


def test_sigterm_checkpoints_and_a_restart_goes_on_from_there(work, uninterrupted):
    """--follow with --state: SIGTERM stops it between batches with a checkpoint (exit 0); the
    restart reads on from the file offset, and the history equals an uninterrupted run's. A
    pump that sends nothing for monitor.stale_after seconds is reported stale."""
    whole, _ = uninterrupted()
    text = (work / "fleet.csv").read_text()
    lines = text.splitlines(keepends=True)
    live = work / "term.csv"
    live.write_text("".join(lines[:400]))
    state = work / "term-state"
    shutil.rmtree(state, ignore_errors=True)
    args = [sys.executable, "-m", "pumpdiag_cli", "monitor", *_sets(["monitor.stale_after=1"]), "--model",
            str(work / "svm" / "svm.skops"), "--method", "all", "--source", str(live), "--follow", "--state", str(state)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=work, env=env)
    _wait_for(proc, "watching")
    _poll(lambda: _read_available(proc, "stdout").count('"event": "stale"') == 5, "every pump reported stale", proc)
    proc.send_signal(signal.SIGTERM)
    out, err = _communicate(proc, 60)
    assert proc.returncode == 0, err
    assert "stopped by SIGTERM; checkpoint written" in err
    first = _events(out)
    assert {e["pump"] for e in first if e["event"] == "stale"} == {f"p{i}" for i in range(5)}
    stored = _table(state / "history.sqlite", "events")   # the history holds each pump's, as stdout
    assert sorted(stored.loc[stored["event"] == "stale", "pump"]) == [f"p{i}" for i in range(5)]
    with open(live, "a") as fh:
        fh.write("".join(lines[400:]))
    # the file is whole already: the restart (in this process) reads it to its end, then stops
    again = run_cli([*args[3:], "--idle-exit", "0.5"], cwd=work)
    assert again.returncode == 0, again.stderr
    assert "resuming from" in again.stderr
    for table in ("events", "probabilities"):
        got = _table(state / "history.sqlite", table)
        expected = _table(whole / "history.sqlite", table)
        if table == "events":
            got = got[got["event"] != "stale"].reset_index(drop=True)   # wall-clock events: not in the other run
        pd.testing.assert_frame_equal(got, expected)


def _table(history: Path, name: str) -> pd.DataFrame:
    with sqlite3.connect(history) as db:
        frame = pd.read_sql(f"SELECT * FROM {name}", db)
    return frame.sort_values(list(frame.columns[:2])).reset_index(drop=True)


@pytest.mark.parametrize("kill_after, methods", [(30, ()), (100, ()), (333, ()), (520, ()), (333, ALL_METHODS[:1])])
def test_resume_after_sigkill_gives_the_uninterrupted_events_and_history(work, uninterrupted, kill_after, methods):
    """The severity events too (one every 10 steps of a pump holding a fault, and when ŝ
    reaches the limit): the severity filters are in the checkpoint; and with every method
    of diagnose --method (the detectors' carries and the recursions' priors are in it too)."""
    text = (work / "fleet.csv").read_text()
    every = ["monitor.report_every=10", *methods]
    tag = f"{kill_after}-methods" if methods else str(kill_after)
    whole, uninterrupted = uninterrupted(tuple(every))
    state = work / f"killed-{tag}"
    shutil.rmtree(state, ignore_errors=True)
    killed = _monitor(work, "--source", "-", "--state", str(state), stdin=text, extra=every,
                      env={"PUMPDIAG_MONITOR_KILL_AFTER": str(kill_after)})
    assert killed.returncode == -signal.SIGKILL
    resumed = _monitor(work, "--source", "-", "--state", str(state), stdin=text, extra=every)
    assert resumed.returncode == 0, resumed.stderr
    assert ("resuming from" in resumed.stderr) == (kill_after > 50)   # a checkpoint every 50 records
    assert _events(killed.stdout) + _events(resumed.stdout) == _events(uninterrupted.stdout)
    if methods:
        after = {e["method"] for e in _events(resumed.stdout) if e["event"] in ALARMS}
        assert {"CUSUM", "chi2", "GLR-mean", "IMM"} <= after, after
    fits = [e for e in _events(uninterrupted.stdout) if e["event"] == "model_fit"]
    assert len(fits) == 5   # at step 119 of each pump: after the kill at 30–520, from the checkpoint's window
    severity = [e for e in _events(resumed.stdout) if e["event"] == "severity"]
    assert len(severity) > 20 and {e["reason"] for e in severity} == {"report", "limit_reached"}
    for table in ("events", "probabilities", "pumps"):
        pd.testing.assert_frame_equal(_table(state / "history.sqlite", table), _table(whole / "history.sqlite", table))


def test_a_pump_held_for_its_unit_check_at_a_sigkill_gets_its_events_after_the_restart(work):
    """A new pump's first 30 samples wait for the unit check, so its first events carry the
    seq of records read before later pumps' events were printed. p0 runs alone for 40
    records, then p1 joins; the monitor is SIGKILLed (records 60–79 read after the
    checkpoint at 60) while p1 still waits. The restart must print p1's early events, which
    no run printed, though their seq is below the last stored one (before: every event up to
    the history's last seq was taken as printed, and they were lost)."""
    frame = pd.read_csv(work / "fleet.csv")
    p0, p1 = frame[frame["run"] == "p0"], frame[frame["run"] == "p1"]
    rows = [p0.iloc[:40]]
    for k in range(40, len(p0)):
        rows += [p0.iloc[k:k + 1], p1.iloc[k - 40:k - 39]]
    text = pd.concat(rows).to_csv(index=False, float_format="%.17g")
    extra = ["monitor.batch_records=20"]
    state, whole = work / "late-killed", work / "late-whole"
    for folder in (state, whole):
        shutil.rmtree(folder, ignore_errors=True)
    done = _monitor(work, "--source", "-", "--state", str(whole), stdin=text, extra=extra)
    assert done.returncode == 0, done.stderr
    expected = _events(done.stdout)
    held = [e for e in expected if e["pump"] == "p1" and 41 < e["seq"] < 80 and e["event"] != "pump_joined"]
    assert held, "p1 has no event while it waits: the case is not made"
    killed = _monitor(work, "--source", "-", "--state", str(state), stdin=text, extra=extra,
                      env={"PUMPDIAG_MONITOR_KILL_AFTER": "70"})
    assert killed.returncode == -signal.SIGKILL
    assert not [e for e in _events(killed.stdout) if e in held]   # p1 still waited at the kill
    resumed = _monitor(work, "--source", "-", "--state", str(state), stdin=text, extra=extra)
    assert resumed.returncode == 0 and "resuming from" in resumed.stderr, resumed.stderr
    got = _events(killed.stdout) + _events(resumed.stdout)
    assert sorted(got, key=lambda e: e["seq"]) == sorted(expected, key=lambda e: e["seq"])


def test_state_of_another_config_is_refused_naming_what_differs(work):
    state = work / "state-config"
    shutil.rmtree(state, ignore_errors=True)
    text = (work / "one.csv").read_text()
    assert _monitor(work, "--source", "-", "--state", str(state), stdin=text).returncode == 0
    again = _monitor(work, "--source", "-", "--state", str(state), stdin=text, extra=["diagnosis.threshold=0.9"])
    assert again.returncode == 2
    assert "another config" in again.stderr and "diagnosis.threshold is 0.95 there, 0.9 now" in again.stderr
    assert "Traceback" not in again.stderr
    # the monitor section changes no number: a checkpoint resumes under another one
    assert _monitor(work, "--source", "-", "--state", str(state), stdin=text,
                    extra=["monitor.report_every=7"]).returncode == 0


def test_report_gives_each_pumps_state_now(work):
    history = work / "stdin-fleet.sqlite"
    if not history.exists():
        test_stdin_equals_diagnose(work, "fleet")
    run = run_cli(["monitor", "--report", history, "--format", "json"])
    assert run.returncode == 0, run.stderr
    rows = {r["pump"]: r for r in json.loads(run.stdout)}
    assert sorted(rows) == [f"p{i}" for i in range(5)]
    probabilities = pd.read_parquet(_diagnose(work, "fleet") / "probabilities.parquet")
    last = probabilities[(probabilities["method"] == "SVM-MM") & (probabilities["alpha_p"] == 0.98)]
    last = last.sort_values("step").groupby("run").tail(1).set_index("run")
    for pump, r in rows.items():
        assert r["step"] == 140 and r["status"] == "active"
        assert r["held"]["SVM-MM(0.98)"]["state"] == last.loc[pump, "held"]


# ---------------------------------------------------------------- bad input never stops a stream

BAD_LINES = [
    ("p0,not-a-time,1,2,3,4,5", "time 'not-a-time' is not a number"),
    ("p0,1.0,2.0", "malformed line: 3 fields"),
    ('{"run": "p0", "time": 3', "malformed JSON"),
    ("bad pump!,9.9,4900,3.5,0.28,16,7", "not a safe name"),
]


def test_each_bad_input_is_dropped_and_reported_and_the_stream_goes_on(work):
    lines = (work / "one.csv").read_text().splitlines()
    header, rows = lines[0], lines[1:]
    stream = [header, *rows[:20]]
    stream += [bad for bad, _ in BAD_LINES]
    stream.append(rows[5])                                                   # time goes backwards
    stream.append(rows[19])                                                  # the same time again
    cells = rows[20].split(",")
    stream.append(",".join(cells[:5] + ["abc"] + cells[6:]))                 # p_o not a number: dropped channel
    cells = rows[21].split(",")
    stream.append(",".join(cells[:6] + [""]))                                # q missing
    stream += rows[22:]
    run = _monitor(work, "--source", "-", stdin="\n".join(stream) + "\n", extra=["monitor.report_every=10"])
    assert run.returncode == 0, run.stderr
    events = _events(run.stdout)
    dropped = [e for e in events if e["event"] == "sample_dropped"]
    reasons = [e["reason"] for e in dropped]
    for _, reason in BAD_LINES:
        assert any(reason in r for r in reasons), (reason, reasons)
    assert any("goes backwards" in r for r in reasons) and any("duplicate time" in r for r in reasons)
    assert any(r == "p_o 'abc' is not a number" for r in reasons) and any(r == "q missing" for r in reasons)
    assert len(dropped) == len(BAD_LINES) + 4
    # every good sample made a step (the two with a channel dropped too): 140 steps, alarms after the bad lines
    status = [e for e in events if e["event"] == "status"]
    assert status[-1]["step"] == 139 and status[-1]["samples_dropped"] == 3   # pump p0's own: bad time, backwards, duplicate
    assert any(e["event"] == "alarm_raised" and e["seq"] > 30 for e in events)


def test_wrong_units_refuse_one_pump_once_and_the_others_go_on(work):
    frame = pd.read_csv(work / "fleet.csv")
    frame.loc[frame["run"] == "p3", "p_o"] *= 10.0            # pump p3 reports p_o in bar
    run = _monitor(work, "--source", "-", stdin=frame.to_csv(index=False))
    assert run.returncode == 0, run.stderr
    events = _events(run.stdout)
    wrong = [e for e in events if e["event"] == "wrong_units"]
    assert len(wrong) == 1 and wrong[0]["pump"] == "p3"
    assert "p_o" in wrong[0]["message"] and "--units p_o=bar" in wrong[0]["message"]
    assert not [e for e in events if e["pump"] == "p3" and e["event"] in ALARMS]
    assert {e["pump"] for e in events if e["event"] == "alarm_raised"} >= {"p0", "p1", "p2", "p4"}


def test_a_plant_far_from_the_model_is_reported_as_model_misfit(work):
    """A healthy pump with 3 × the sensor noise the model assumes: its normal model's NIS
    leaves its band; a healthy pump of the plant of the other tests (1.3 % noise, a bias on M) does not."""
    from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate

    def healthy(*sets):
        config = load_config(None, [*SETS, "schedule.normal_steps=300", *sets])
        y = simulate(config, scenario_by_name(config, "S2"), [0])[0][:300]
        frame = pd.DataFrame({c: y[:, j] for j, c in enumerate(("N", "M", "p_i", "p_o", "q"))})
        run = _monitor(work, "--source", "-", stdin=frame.to_csv(index=False), extra=["monitor.nis_window=50"])
        assert run.returncode == 0, run.stderr
        return [e for e in _events(run.stdout) if e["event"] == "model_misfit"]

    misfit = healthy("plant.relative_sigma=0.03")
    assert misfit and misfit[0]["message"] == "model no longer fits: recalibrate"
    assert misfit[0]["nis"] > misfit[0]["bound"]
    assert not healthy()


def test_quiet_prints_only_alarms_and_text_is_readable(work):
    text = (work / "one.csv").read_text()
    quiet = _monitor(work, "--source", "-", "-q", stdin=text)
    events = _events(quiet.stdout)
    assert events and all(e["event"] in ALARMS for e in events)
    readable = _monitor(work, "--source", "-", "-q", "--format", "text", stdin=text)
    first = readable.stdout.splitlines()[0]
    assert " p0 alarm_raised [" in first and "S0 →" in first and "p = " in first
    severity = _monitor(work, "--source", "-", "--format", "text", stdin=text, extra=["monitor.report_every=20"])
    lines = [line for line in severity.stdout.splitlines() if " severity [" in line]
    assert lines and all(" S2 severity " in line and " to s = 1" in line and "rate " in line for line in lines)
    assert any(" RUL " in line and " steps [" in line for line in lines)


def test_replay_plays_the_recording_back_line_for_line(work):
    run = run_cli(["replay", work / "one.csv", "--rate", "2000"])
    assert run.returncode == 0, run.stderr
    assert run.stdout == (work / "one.csv").read_text()
    assert run_cli(["replay", work / "nope.csv"]).returncode == 2


# ---------------------------------------------------------------- a real MQTT broker

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _mosquitto() -> str:
    exe = shutil.which("mosquitto") or next((p for p in ("/usr/sbin/mosquitto",) if Path(p).exists()), None)
    if exe is None:
        pytest.skip("mosquitto is not installed (.ci/run installs it with apt-get)")
    pytest.importorskip("paho.mqtt.client")
    return exe


def _start_broker(exe: str, folder: Path, settings: str, port: int | None = None) -> tuple[subprocess.Popen, int]:
    """Mosquitto with ``settings`` on 127.0.0.1, its config and log in ``folder``: the process
    and its port, once its own log says it is running. Without ``port``, a free one is chosen
    (and another if a concurrent session bound it first: the broker says "Address already
    in use" and exits); a connect alone could reach that session's broker on the port."""
    log = folder / "mosquitto.log"
    for _ in range(20):
        chosen = port or _free_port()
        conf = folder / "mosquitto.conf"
        conf.write_text(f"listener {chosen} 127.0.0.1\n{settings}log_dest stderr\nlog_type error\n"
                        "log_type warning\nlog_type notice\nlog_type information\n")
        with open(log, "w") as err:   # a file, not a pipe: a full pipe would hold the broker up
            proc = subprocess.Popen([exe, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=err)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            text = log.read_text()
            if " running" in text and proc.poll() is None:
                return proc, chosen
            if proc.poll() is not None:
                break
            time.sleep(0.02)
        proc.kill()
        proc.wait(timeout=10)
        text = log.read_text()
        if port is not None or "Address already in use" not in text:
            pytest.fail(f"mosquitto did not start on port {chosen}: {text}")
    pytest.fail("mosquitto found no free port in 20 tries")


@pytest.fixture
def broker(tmp_path):
    """A Mosquitto process of its own on 127.0.0.1 (installed by .ci/run)."""
    exe = _mosquitto()
    proc, port = _start_broker(exe, tmp_path, "allow_anonymous true\npersistence false\nmax_queued_messages 0\n")
    yield f"mqtt://127.0.0.1:{port}"
    proc.terminate()
    proc.wait(timeout=10)


def test_a_broker_whose_port_another_session_took_starts_on_another(tmp_path, monkeypatch):
    """Two test sessions at once: the port chosen for this broker is bound by someone else
    (a listener of another session) before Mosquitto starts. The broker is started on another
    port, and it is ours that answers there, not the other session's listener."""
    exe = _mosquitto()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        ports = iter([busy])
        real = _free_port
        monkeypatch.setattr(sys.modules[__name__], "_free_port", lambda: next(ports, None) or real())
        proc, port = _start_broker(exe, tmp_path, "allow_anonymous true\npersistence false\n")
        try:
            assert port != busy and proc.poll() is None
            import paho.mqtt.client as mqtt

            client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
            assert client.connect("127.0.0.1", port) == 0
            client.disconnect()
        finally:
            proc.terminate()
            proc.wait(timeout=10)


@pytest.mark.parametrize("name", ["one", "fleet"])
def test_broker_recording_gives_diagnoses_alarms(work, broker, name):
    """replay publishes the recording of 1 or 5 pumps into the broker (a topic per pump, QoS 1);
    monitor, subscribed first, gives diagnose's probabilities and alarm episodes."""
    reference = _diagnose(work, name)
    history = work / f"broker-{name}.sqlite"
    history.unlink(missing_ok=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "pumpdiag_cli", "monitor", *_sets(), "--model",
                             str(work / "svm" / "svm.skops"), "--method", "all", "--source", broker,
                             "--history", str(history), "--client-id", f"pumpdiag-test-{name}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=work, env=env)
    _wait_for(proc, "mqtt: subscribed")
    pub = run_cli(["replay", work / f"{name}.csv", "--rate", "0", "--to", broker])
    assert pub.returncode == 0, pub.stderr
    rows = len((work / f"{name}.csv").read_text().splitlines()) - 1
    _poll(lambda: _records_in(history) == rows, "every record taken in", proc)
    proc.send_signal(signal.SIGTERM)            # stops between batches, its events written
    out, err = _communicate(proc, 120)
    assert proc.returncode == 0, err
    events = _events(out)
    assert any(e["event"] == "alarm_raised" for e in events)
    assert_same_as_diagnose(reference, history, events)


def test_broker_keeps_what_is_published_while_the_monitor_is_down(work, broker):
    """QoS 1 in a persistent session: SIGTERM the monitor half-way (a checkpoint), publish the
    rest while it is down, restart it: the history is diagnose's, nothing lost or doubled."""
    reference = _diagnose(work, "fleet")
    lines = (work / "fleet.csv").read_text().splitlines(keepends=True)
    half = len(lines) // 2
    (work / "fleet_a.csv").write_text("".join(lines[:half]))
    (work / "fleet_b.csv").write_text(lines[0] + "".join(lines[half:]))
    state = work / "broker-state"
    shutil.rmtree(state, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [sys.executable, "-m", "pumpdiag_cli", "monitor", *_sets(), "--model", str(work / "svm" / "svm.skops"),
            "--method", "all", "--source", broker, "--state", str(state), "--client-id", "pumpdiag-down"]

    def publish(name):
        pub = run_cli(["replay", work / name, "--rate", "0", "--to", broker])
        assert pub.returncode == 0, pub.stderr

    first = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=work, env=env)
    _wait_for(first, "mqtt: subscribed")
    publish("fleet_a.csv")
    _poll(lambda: _records_in(state / "history.sqlite") == half - 1, "the first half taken in", first)
    first.send_signal(signal.SIGTERM)
    out_a, err_a = _communicate(first, 60)
    assert first.returncode == 0, err_a
    publish("fleet_b.csv")                      # while no monitor is connected
    second = run_cli([*args[3:], "--idle-exit", "3"], cwd=work)   # the restart, in this process
    assert second.returncode == 0, second.stderr
    assert "resuming from" in second.stderr
    assert_same_as_diagnose(reference, state / "history.sqlite", _events(out_a) + _events(second.stdout))


def _saved_twice(db: Path, seconds: float = 30) -> None:
    """Wait until Mosquitto has saved its in-memory state twice from now (it writes
    ``mosquitto.db.new`` and renames it: a new inode). The second save began after the first
    ended, so after now: whatever the broker had acknowledged before this call is on disk."""
    def inode():
        try:
            return db.stat().st_ino
        except FileNotFoundError:
            return None

    deadline = time.monotonic() + seconds
    seen = [inode()]
    while len(seen) < 3:
        assert time.monotonic() < deadline, f"the broker saved no state in {db} (persistence not writable?)"
        time.sleep(0.05)
        now = inode()
        if now is not None and now != seen[-1]:
            seen.append(now)


def _records_in(history: Path) -> int:
    """How many records the monitor has taken in (the history holds every sample's probabilities)."""
    try:
        with sqlite3.connect(f"file:{history}?mode=ro", uri=True, timeout=5) as db:
            return db.execute("SELECT COUNT(*) FROM (SELECT DISTINCT pump, step FROM probabilities)").fetchone()[0]
    except sqlite3.OperationalError:   # not made yet
        return 0


def _poll(condition, what: str, proc, seconds: float = 60) -> None:
    """Wait (polling every 50 ms) until ``condition()`` holds; fail after ``seconds`` or if
    ``proc`` ends first. ``proc``'s pipes are drained meanwhile (a full pipe would hold the
    monitor up: 5 pumps' events are ~50 kB); :func:`_communicate` gives all it wrote."""
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline and proc.poll() is None, f"{what}: {_seen_stderr.get(proc.pid)}"
        _read_available(proc, "stdout")
        _read_available(proc, "stderr")
        time.sleep(0.05)


def _communicate(proc, timeout: float) -> tuple[str, str]:
    """``proc.communicate``, with what :func:`_poll` and :func:`_wait_for` read before."""
    out, err = proc.communicate(timeout=timeout)
    return _seen_stdout.pop(proc.pid, "") + out, _seen_stderr.pop(proc.pid, "") + err


def test_broker_that_goes_away_is_reconnected_and_nothing_is_lost_or_doubled(work, tmp_path):
    """QoS 1, a persistent session, and a broker (persistence on, saved every second) SIGKILLed
    mid-stream and restarted on the same port. What the protocol guarantees: a message the
    broker acknowledged to the publisher and saved before it died is delivered at least once,
    and a message it had sent but not seen acknowledged is sent again (DUP) — the monitor takes
    each in exactly once. So: part A is taken in and acknowledged; the monitor is then paused
    (SIGSTOP) and part B published, so that the broker holds B's first messages in flight
    (sent, unacknowledged) and the rest queued; once the broker has saved that, it is
    SIGKILLed and the monitor resumed (it takes in what reached its socket, and is told again
    after the restart); part C is published into the restarted broker. The monitor reconnects
    by itself, resumes its session, and its events and history equal an uninterrupted run's
    and diagnose's numbers: nothing lost, nothing doubled, no dropped-sample events."""
    import getpass

    exe = _mosquitto()
    reference = _diagnose(work, "fleet")
    lines = (work / "fleet.csv").read_text().splitlines(keepends=True)
    cut_b, cut_c = len(lines) // 3, 2 * len(lines) // 3
    for name, part in (("part_a", lines[1:cut_b]), ("part_b", lines[cut_b:cut_c]), ("part_c", lines[cut_c:])):
        (tmp_path / f"{name}.csv").write_text(lines[0] + "".join(part))
    # `user`: Mosquitto started as root would switch to the user mosquitto, which cannot write
    # its state into this test's private folder (and would silently save nothing)
    settings = (f"allow_anonymous true\nuser {getpass.getuser()}\npersistence true\n"
                f"persistence_location {tmp_path}/\nautosave_interval 1\nmax_inflight_messages 20\n"
                "max_queued_messages 0\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    history = tmp_path / "history.sqlite"
    uninterrupted = _monitor(work, "--source", "-", stdin=(work / "fleet.csv").read_text())
    assert uninterrupted.returncode == 0, uninterrupted.stderr

    def publish(name):
        pub = run_cli(["replay", tmp_path / f"{name}.csv", "--rate", "0", "--to", url])
        assert pub.returncode == 0, pub.stderr

    def wait_until(condition, what, seconds=60):
        deadline = time.monotonic() + seconds
        while not condition():
            assert time.monotonic() < deadline and proc.poll() is None, f"{what}: {_seen_stderr.get(proc.pid)}"
            time.sleep(0.05)

    broker, port = _start_broker(exe, tmp_path, settings)
    url = f"mqtt://127.0.0.1:{port}"
    stdout = (tmp_path / "events.jsonl").open("w")     # a file: a full pipe would hold the monitor up
    proc = subprocess.Popen([sys.executable, "-m", "pumpdiag_cli", "monitor", *_sets(), "--model",
                             str(work / "svm" / "svm.skops"), "--method", "all", "--source", url,
                             "--history", str(history), "--client-id", "pumpdiag-reconnect"],
                            stdout=stdout, stderr=subprocess.PIPE, text=True, cwd=work, env=env)
    try:
        _wait_for(proc, "mqtt: subscribed")
        publish("part_a")
        wait_until(lambda: _records_in(history) == cut_b - 1, "part A taken in")
        proc.send_signal(signal.SIGSTOP)
        publish("part_b")                              # 20 in flight to the paused monitor, the rest queued
        _saved_twice(tmp_path / "mosquitto.db")
        broker.kill()
        broker.wait(timeout=10)
        proc.send_signal(signal.SIGCONT)
        _wait_for(proc, "reconnecting")
        broker, _ = _start_broker(exe, tmp_path, settings, port)   # the same port: the session's broker again
        publish("part_c")                              # into the session, the monitor back or not
        wait_until(lambda: _records_in(history) == len(lines) - 1, "every record taken in")
        proc.send_signal(signal.SIGTERM)               # stops between batches, its events written
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
        stdout.close()
        broker.terminate()
        broker.wait(timeout=10)
    err = _seen_stderr[proc.pid] + err
    assert proc.returncode == 0, err
    events = _events((tmp_path / "events.jsonl").read_text())
    assert not [e for e in events if e["event"] == "sample_dropped"], err
    # the same events of the same records (their order across pumps follows how the records were batched)
    assert sorted(events, key=lambda e: e["seq"]) == sorted(_events(uninterrupted.stdout), key=lambda e: e["seq"])
    assert_same_as_diagnose(reference, history, events)
    assert err.count("mqtt: connected") == 2 and err.count("(session resumed)") == 1, err
    # the paused monitor took in what reached its socket; the broker sent it again after the restart
    assert "message(s) sent again by the broker, taken in already: skipped" in err, err


@pytest.mark.parametrize("kill_after", [130, 444])
def test_broker_monitor_sigkilled_with_state_resumes_exactly(work, broker, uninterrupted, kill_after):
    """--state over MQTT: a message is acknowledged only once a checkpoint holds it, so the
    samples taken in between the last checkpoint and a SIGKILL are sent again by the broker
    (QoS 1, the persistent session) and the restarted monitor takes them in from the
    checkpoint's filters: the events (by seq) and the history equal an uninterrupted run's,
    nothing lost or doubled. (The pumps table's ``seq`` is the batch's last record, and a
    broker's batches are not stdin's: it is left out.)"""
    whole, done = uninterrupted()
    state = work / f"broker-killed-{kill_after}"
    shutil.rmtree(state, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [sys.executable, "-m", "pumpdiag_cli", "monitor", *_sets(), "--model", str(work / "svm" / "svm.skops"),
            "--method", "all", "--source", broker, "--state", str(state), "--client-id", f"pumpdiag-kill-{kill_after}"]
    killed = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=work,
                              env={**env, "PUMPDIAG_MONITOR_KILL_AFTER": str(kill_after)})
    _wait_for(killed, "mqtt: subscribed")
    pub = run_cli(["replay", work / "fleet.csv", "--rate", "0", "--to", broker])
    assert pub.returncode == 0, pub.stderr
    out_killed, _ = killed.communicate(timeout=120)
    assert killed.returncode == -signal.SIGKILL
    resumed = run_cli([*args[3:], "--idle-exit", "3"], cwd=work)   # the restart, in this process
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming from" in resumed.stderr and "(session resumed)" in resumed.stderr, resumed.stderr
    events = _events(out_killed) + _events(resumed.stdout)
    assert not [e for e in events if e["event"] == "sample_dropped"], resumed.stderr
    assert sorted(events, key=lambda e: e["seq"]) == sorted(_events(done.stdout), key=lambda e: e["seq"])
    for table in ("events", "probabilities", "pumps"):
        got, expected = _table(state / "history.sqlite", table), _table(whole / "history.sqlite", table)
        if table == "pumps":
            got, expected = got.drop(columns="seq"), expected.drop(columns="seq")
        pd.testing.assert_frame_equal(got, expected)


_seen_stderr: dict[int, str] = {}
_seen_stdout: dict[int, str] = {}


def _wait_for(proc, text: str, seconds: float = 60) -> None:
    deadline = time.monotonic() + seconds
    while text not in _read_available(proc):
        assert time.monotonic() < deadline and proc.poll() is None, _seen_stderr.get(proc.pid)
        time.sleep(0.1)


def _read_available(proc, stream: str = "stderr") -> str:
    """What the process has written on its stderr (or stdout) so far (without blocking)."""
    import fcntl

    seen = _seen_stderr if stream == "stderr" else _seen_stdout
    fd = getattr(proc, stream).fileno()
    flags = fcntl.fcntl(fd, fcntl.F_GETFL)
    fcntl.fcntl(fd, fcntl.F_SETFL, flags | os.O_NONBLOCK)
    try:
        chunk = os.read(fd, 65536).decode()
    except BlockingIOError:
        chunk = ""
    finally:
        fcntl.fcntl(fd, fcntl.F_SETFL, flags)
    seen[proc.pid] = seen.get(proc.pid, "") + chunk
    return seen[proc.pid]


def test_a_batchs_events_are_one_write_even_with_pythonunbuffered(monkeypatch):
    """The monitor writes a batch's event lines to stdout in one write at its flush, so the
    reader is woken once per batch, also where stdout writes every call through
    (PYTHONUNBUFFERED=1: a write per line cost a pipe wake-up per event)."""
    import io

    from pumpdiag_cli.cli import streaming

    class Recorder(io.StringIO):
        writes: list[str] = []

        def write(self, text):
            self.writes.append(text)
            return len(text)

    out = Recorder()
    monkeypatch.setattr("sys.stdout", out)
    streaming._write('{"event": "status"}')
    streaming._write('{"event": "severity"}')
    assert out.writes == []
    streaming._flush()
    assert out.writes == ['{"event": "status"}\n{"event": "severity"}\n']
    streaming._flush()
    assert out.writes == ['{"event": "status"}\n{"event": "severity"}\n']
