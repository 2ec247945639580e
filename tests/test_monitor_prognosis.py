"""`pumpdiag monitor` streams the degradation models (``prognosis.models``) and the
candidates' forecast (``prognosis.from_detection``) with diagnose's numbers: each severity
event's weights and weighted RUL are severity.csv's row of that step, each candidates event
is its candidate rows and its ``any`` row, and a restart from ``--state`` continues them.
In process (``run_monitor`` on a file), on two pumps of a plant that is not the model's
twin (its noise 1.3 %, a bias on M), with faults S2 and S3."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pumpdiag_cli.config import load_config

SETS = ["svm.train_steps_per_state=100", "schedule.normal_steps=40", "schedule.ramp_steps=60",
        "schedule.fault_steps=40", "diagnosis.alarm.confirm_steps=2", "diagnosis.alarm.window_steps=3",
        "diagnosis.alarm.clear_steps=2", "plant.relative_sigma=0.013", "plant.bias_relative=[0, 0.004, 0, 0, 0]",
        "monitor.batch_records=37", "monitor.checkpoint_every=50", "monitor.report_every=1"]
METHODS = ["MM", "SVM-MM(0.95)"]
ALL_MODELS = "prognosis.models=[linear,exponential,random_walk]"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """The model file and a recording of two interleaved pumps (faults S2 and S3)."""
    from pumpdiag_cli.commands.train_svm import run_train_svm
    from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate

    root = tmp_path_factory.mktemp("monitor-prognosis")
    config = load_config(None, SETS)
    run_train_svm(config=config, out=root / "svm")
    frames = []
    for i, fault in enumerate(("S2", "S3")):
        y = simulate(config, scenario_by_name(config, fault), [i])[0]
        steps = np.arange(len(y))
        frames.append(pd.DataFrame({"run": f"p{i}", "step": steps, "time": np.round(steps * 0.1, 1),
                                    **{c: y[:, j] for j, c in enumerate(("N", "M", "p_i", "p_o", "q"))}}))
    fleet = pd.concat(frames).sort_values(["step", "run"], kind="stable").drop(columns="step")
    fleet.to_csv(root / "two.csv", index=False, float_format="%.17g")
    return root


def _severity_rows(work: Path, extra: list[str]) -> pd.DataFrame:
    from pumpdiag_cli.commands.diagnose import run_diagnose

    out = work / ("diagnose-" + str(abs(hash(tuple(extra)))))
    if not out.exists():
        run_diagnose(config=load_config(None, [*SETS, *extra]), out=out, model=work / "svm" / "svm.skops",
                     measurements=work / "two.csv", fmt="parquet", figures=False)
    rows = pd.read_parquet(out / "severity.parquet")
    pairs = {("MM", 1.0), ("SVM-MM", 0.95)}
    return rows[[(m, a) in pairs for m, a in zip(rows["method"], rows["alpha_p"])]]


def _stream(work: Path, extra: list[str], source: Path | None = None, state: Path | None = None) -> list[dict]:
    from pumpdiag_cli.commands.monitor import run_monitor

    lines: list[str] = []
    run_monitor(config=load_config(None, [*SETS, *extra]), source=str(source or work / "two.csv"),
                model=work / "svm" / "svm.skops", methods=METHODS, state_dir=state, emit=lines.append)
    return [json.loads(line) for line in lines]


def _close(expected: np.ndarray, value: np.ndarray, what: str) -> None:
    """Equal to 1e-9 (relative to the values' size), ∞ where the event says null."""
    expected = np.asarray(expected, dtype=float)
    value = np.where(pd.isna(value), np.inf, value).astype(float)
    finite = np.isfinite(expected)
    assert np.array_equal(finite, np.isfinite(value)), what
    if finite.any():
        worst = np.abs(value[finite] - expected[finite]).max()
        assert worst <= 1e-9 * max(1.0, np.abs(expected[finite]).max()), (what, worst)


@pytest.mark.parametrize("models", [ALL_MODELS, "prognosis.models=[exponential,random_walk]"])
def test_severity_events_carry_each_models_weight_and_the_weighted_rul_of_severity_csv(work, models):
    rows = _severity_rows(work, [models])
    events = [e for e in _stream(work, [models]) if e["event"] == "severity"]
    names = [c for c in rows if c.startswith("w_")]
    assert len(names) == len(models.split(","))
    got = pd.DataFrame([{"run": e["pump"], "step": e["step"], "method": e["method"], "alpha_p": e["alpha_p"],
                         "state": e["state"], "s_hat_m": e["estimate"], "s_lo_m": e["lo"], "s_hi_m": e["hi"],
                         "s_rate_m": e["rate"], **{f"rul_{k}_m": e["rul"][k] for k in ("steps", "lo", "hi", "time")},
                         **{f"{w}_m": e[w] for w in names}} for e in events])
    both = rows.merge(got, on=["run", "step", "method", "alpha_p"], how="outer", indicator=True)
    assert (both["_merge"] == "both").all(), both["_merge"].value_counts()
    assert len(both) > 150 and (both["fault"] == both["state"]).all()
    assert set(both["run"]) == {"p0", "p1"} and set(both["method"]) == {"MM", "SVM-MM"}
    for col in ("s_hat", "s_lo", "s_hi", "s_rate", "rul_steps", "rul_lo", "rul_hi", "rul_time", *names):
        _close(both[col], both[f"{col}_m"], col)
    weights = both[names].to_numpy()
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-12)
    assert weights.max() > 0.6 and weights.min() < 0.2      # the models are told apart, not left uniform


@pytest.mark.parametrize("models", ["prognosis.models=[linear]", ALL_MODELS])
def test_candidates_events_are_severity_csvs_candidate_and_any_rows(work, models):
    extra = ["prognosis.from_detection=true", models]
    rows = _severity_rows(work, extra)
    cand = rows[rows["candidate"]]
    events = [e for e in _stream(work, extra) if e["event"] == "candidates"]
    got = []
    for e in events:
        key = {"run": e["pump"], "step": e["step"], "method": e["method"], "alpha_p": e["alpha_p"]}
        for c in e["candidates"]:
            got.append({**key, "fault": c["state"], "weight_m": c["weight"], "s_hat_m": c["estimate"],
                        "s_lo_m": c["lo"], "rul_steps_m": c["rul"]["steps"], "rul_lo_m": c["rul"]["lo"],
                        "rul_hi_m": c["rul"]["hi"], "rul_earliest_m": c["rul"]["steps"]})
        r = e["rul"]
        got.append({**key, "fault": "any", "weight_m": 1.0, "s_hat_m": None, "s_lo_m": None,
                    "rul_steps_m": r["steps"], "rul_lo_m": r["lo"], "rul_hi_m": r["hi"],
                    "rul_earliest_m": r["earliest"]})
    both = cand.merge(pd.DataFrame(got), on=["run", "step", "method", "alpha_p", "fault"], how="outer",
                      indicator=True)
    assert (both["_merge"] == "both").all(), both["_merge"].value_counts()   # every window step, no other
    assert len(events) > 50 and {e["reason"] for e in events} == {"detection", "report"}
    for col in ("weight", "rul_steps", "rul_lo", "rul_hi", "rul_earliest"):
        _close(both[col], both[f"{col}_m"], col)
    per_fault = both[both["fault"] != "any"]
    for col in ("s_hat", "s_lo"):
        expected = per_fault[col].to_numpy(dtype=float)
        np.testing.assert_allclose(per_fault[f"{col}_m"].to_numpy(dtype=float), expected, rtol=0, atol=1e-9)
    assert (cand.loc[cand["fault"] != "any", "weight"].between(0.05, 0.95)).any()   # several candidates weigh


def test_a_restart_from_state_mid_stream_continues_the_models_and_candidates_exactly(work, tmp_path):
    """The first 120 samples with ``--state``, then the rest appended and the same state:
    the events of both runs are those of one uninterrupted run (the models' filters and
    weights, the candidates' windows and own weights are in the checkpoint)."""
    extra = ["prognosis.from_detection=true", ALL_MODELS]
    whole = _stream(work, extra)
    lines = (work / "two.csv").read_text().splitlines(keepends=True)
    part = tmp_path / "growing.csv"
    part.write_text("".join(lines[:121]))
    first = _stream(work, extra, part, tmp_path / "state")
    with open(part, "a") as fh:
        fh.write("".join(lines[121:]))
    second = _stream(work, extra, part, tmp_path / "state")
    assert first and second and first[-1]["seq"] < second[0]["seq"]
    kinds = ("severity", "candidates")
    resumed = [e for e in first + second if e["event"] in kinds]
    expected = [e for e in whole if e["event"] in kinds]
    assert len(resumed) == len(expected) > 100
    assert {e["event"] for e in resumed if e["seq"] > first[-1]["seq"]} == set(kinds)   # both go on after it
    for a, b in zip(resumed, expected):
        assert _flat(a).keys() == _flat(b).keys()
        for k, v in _flat(b).items():
            assert (_flat(a)[k] == v) if not isinstance(v, float) else abs(_flat(a)[k] - v) <= 1e-12, (k, a, b)


def _flat(e, prefix: str = "") -> dict:
    if isinstance(e, dict):
        return {k2: v2 for k, v in e.items() for k2, v2 in _flat(v, f"{prefix}{k}.").items()}
    if isinstance(e, list):
        return {k2: v2 for i, v in enumerate(e) for k2, v2 in _flat(v, f"{prefix}{i}.").items()}
    return {prefix: e}


def test_an_older_checkpoint_without_the_models_arrays_is_refused(work, tmp_path):
    """A checkpoint of format 3 (before the models' and candidates' arrays) is refused with
    exit 2's InputError, naming the formats."""
    from pumpdiag_cli.errors import InputError
    from pumpdiag_cli.monitor import state

    extra = [ALL_MODELS]
    _stream(work, extra, state=tmp_path / "state")
    path = tmp_path / "state" / state.FILE
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if not k.startswith(("deg_", "cand_"))}
    meta = json.loads(str(arrays.pop("meta")))
    meta["format"] = 3
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(InputError, match="checkpoint format 3, this pumpdiag writes 4"):
        _stream(work, extra, state=tmp_path / "state")


def test_text_format_says_the_candidates_and_the_models_weights(work):
    from pumpdiag_cli.commands.monitor import text_line

    events = _stream(work, ["prognosis.from_detection=true", ALL_MODELS])
    cand = next(e for e in events if e["event"] == "candidates" and e["rul"]["steps"] is not None)
    line = text_line(cand)
    assert f"{cand['pump']} candidates [" in line and "unisolated: RUL" in line and "mixture of S" in line, line
    assert "; earliest " in line, line
    sev = next(e for e in events if e["event"] == "severity")
    line = text_line(sev)
    assert "; weights linear " in line and ", exponential " in line and ", random_walk " in line, line
