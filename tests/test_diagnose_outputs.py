"""What `diagnose` writes for a user: a verdict per run (summary.json, alarms.csv, one stdout
line per run), the run id in a `run` column, Table 3 per true fault, the residuals, the table
formats and thinning, the alarm logic, and real time carried through."""

import json
import re

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.commands.common import load_models
from pumpdiag_cli.commands.diagnose import scenario_batch
from pumpdiag_cli.commands.run_tables import batch_verdicts
from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.pipeline import diagnose, single_model_set
from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate
from pumpdiag_cli.io import tablefiles
from pumpdiag_cli.io.ingest import Run

runner = CliRunner()
SVM = ["--set", "svm.train_steps_per_state=100"]
#: a short schedule: 40 normal steps, a 60-step ramp, 20 at full size
SHORT = ["--set", "schedule.normal_steps=40", "--set", "schedule.ramp_steps=60", "--set", "schedule.fault_steps=20"]


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A model, a two-run file with truth, time (0.5 s steps) and missing cells, and the same
    first run without truth."""
    folder = tmp_path_factory.mktemp("verdict")
    assert invoke("train-svm", *SVM, "--out", folder / "svm").exit_code == 0
    assert invoke("simulate", *SHORT, "--fault", "S2", "--seeds", "2", "--out", folder / "sim").exit_code == 0
    frame = pd.read_csv(folder / "sim" / "measurements.csv")
    frame.insert(0, "run", np.where(frame["seed"] == 0, "pumpA", "pumpB"))
    frame.insert(1, "time", frame["step"] * 0.5)
    frame = frame.drop(columns=["scenario", "seed", "step"])
    frame.loc[[10, 11], "q"] = np.nan
    frame.to_csv(folder / "runs.csv", index=False)
    frame[frame["run"] == "pumpA"].drop(columns=["run", "true_state", "ramp"]).to_csv(folder / "plain.csv", index=False)
    return folder


def diagnose_file(files, name, out, *extra):
    result = invoke("diagnose", *SVM, "--model", files / "svm" / "svm.skops", "--measurements", files / name,
                    "--out", out, *extra)
    assert result.exit_code == 0, result.output
    return result


def test_a_file_with_truth_gets_a_verdict_per_run_and_table3_per_fault(files, tmp_path):
    result = diagnose_file(files, "runs.csv", tmp_path)
    *lines, folder = result.stdout.strip().splitlines()   # the run folder comes last
    assert folder == str(tmp_path)
    assert [line.split(":")[0] for line in lines] == ["pumpA", "pumpB"]
    # alarms (stretches away from normal) and the changes within them, not "episodes" (issue 24)
    assert all("true S2" in line and "ε_d" in line and re.search(r"; \d+ alarms?, \d+ changes? within", line)
               for line in lines)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [r["run"] for r in summary["runs"]] == ["pumpA", "pumpB"]
    assert {r["fault"] for r in summary["runs"]} == {"S2"}
    methods = summary["runs"][0]["methods"]
    assert [m["label"] for m in methods] == ["MM", "SVM", "SVM-MM(0.98)", "SVM-MM(0.95)"]
    mm = methods[0]
    # the verdict and the ε agree: detection is the first alarm at or after onset (step 40)
    assert mm["detection_delay_steps"] == round(mm["eps_d"] * 60) and mm["isolated"] == "S2"
    assert mm["isolated_name"] == "pipeline leakage" and mm["final_state"] == "S2"
    alarms = pd.read_csv(tmp_path / "alarms.csv")
    assert list(alarms.columns[:3]) == ["run", "method", "alpha_p"]
    assert {"alarm", "state", "state_name", "start_step", "end_step", "steps", "peak_p"} <= set(alarms.columns)
    # every summary's episode count is the number of alarms.csv rows of that run and method
    counts = alarms.groupby(["run", "method", "alpha_p"]).size()
    for run in summary["runs"]:
        for m in run["methods"]:
            assert counts.get((run["run"], m["method"], m["alpha_p"]), 0) == m["episodes"]
    assert (alarms["end_step"] >= alarms["start_step"]).all() and (alarms["peak_p"] <= 1).all()
    metrics = pd.read_csv(tmp_path / "metrics.csv")
    assert set(metrics["run"]) == {"pumpA", "pumpB"} and set(metrics["fault"]) == {"S2"}
    t3 = pd.read_csv(tmp_path / "table3.csv")
    assert set(t3["fault"]) == {"S2"} and (t3["runs"] == 2).all()
    md = (tmp_path / "table3.md").read_text()
    assert "pumpA" not in md and "seeds" not in md and "| S2 | MM |" in md
    probs = pd.read_csv(tmp_path / "probabilities.csv")
    assert list(probs.columns[:2]) == ["run", "step"] and "scenario" not in probs and "seed" not in probs
    assert probs.loc[(probs["run"] == "pumpA") & probs["step"].isin([10, 11]), "missing"].all()
    assert (tmp_path / "figure_run_pumpA.png").stat().st_size > 10_000


def test_a_file_without_truth_still_gets_a_verdict(files, tmp_path):
    result = diagnose_file(files, "plain.csv", tmp_path, "--no-figures")
    line, folder = result.stdout.strip().splitlines()
    assert folder == str(tmp_path)
    assert line.startswith("measurements: first alarm") and "isolated S2 pipeline leakage" in line
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "eps_d" not in summary["runs"][0]["methods"][0] and "fault" not in summary["runs"][0]
    assert (tmp_path / "alarms.csv").exists() and not (tmp_path / "table3.csv").exists()
    assert not list(tmp_path.glob("figure*.png"))   # (the severity helper's figures are its own)


@pytest.fixture(scope="module")
def full(files):
    """runs.csv diagnosed with the defaults (alarm logic off), no figures."""
    diagnose_file(files, "runs.csv", files / "full", "--no-figures")
    return files / "full"


def test_residuals_parquet_and_decisions(files, full, tmp_path):
    thin = tmp_path / "thin"
    diagnose_file(files, "runs.csv", thin, "--no-figures", "--residuals", "--format", "parquet",
                  "--probabilities", "decisions")
    assert not (thin / "probabilities.csv").exists()
    every = pd.read_csv(full / "probabilities.csv")
    changes = pd.read_parquet(thin / "probabilities.parquet")
    assert len(changes) < len(every) / 5
    # the decisions rebuild every method's state sequence exactly
    keys = ["run", "method", "alpha_p"]
    rebuilt = every[keys + ["step"]].merge(changes[keys + ["step", "state"]], how="left", on=keys + ["step"])
    rebuilt["state"] = rebuilt.groupby(keys)["state"].ffill()
    assert (rebuilt["state"].to_numpy() == every["state"].to_numpy()).all()
    res = pd.read_parquet(thin / "residuals.parquet")
    assert len(res) == 2 * 120
    for col in ("r_N", "r_q", "z_p_o", "nis", "loglik_S0", "loglik_S4"):
        assert col in res
    a = res[res["run"] == "pumpA"]
    assert a.loc[a["step"].isin([10, 11]), "r_q"].isna().all()          # missing channel: no residual
    assert a.loc[~a["step"].isin([10, 11]), "r_q"].notna().all()
    # the normal model explains the normal phase best: its log-likelihood leads on average
    normal = a[a["step"] < 40]
    assert normal["loglik_S0"].mean() > normal[["loglik_S1", "loglik_S2", "loglik_S3", "loglik_S4"]].mean().max()
    # the NIS of the normal model, far below χ²₅'s mean 5 because R assumes 5 % noise on 1 % data
    assert 0 < normal["nis"].mean() < 1


def test_alarm_logic_holds_the_reported_state_and_cuts_episodes(files, full, tmp_path):
    off = full
    on = tmp_path / "on"
    diagnose_file(files, "runs.csv", on, "--no-figures", "--set", "diagnosis.alarm.confirm_steps=3",
                  "--set", "diagnosis.alarm.clear_steps=3")
    s_off = json.loads((off / "summary.json").read_text())
    s_on = json.loads((on / "summary.json").read_text())
    assert not s_off["alarm_logic"]["enabled"] and s_on["alarm_logic"]["enabled"]
    def episodes(s):
        return sum(m["episodes"] for r in s["runs"] for m in r["methods"])

    assert episodes(s_on) < episodes(s_off)
    probs = pd.read_csv(on / "probabilities.csv")
    assert "held" in probs and "held" not in pd.read_csv(off / "probabilities.csv", nrows=1)
    # Table 3 stays the paper's (on the probabilities), whatever the alarm logic
    assert (on / "table3.csv").read_bytes() == (off / "table3.csv").read_bytes()


@pytest.mark.parametrize("option", [["--format", "xlsx"], ["--probabilities", "some"]])
def test_bad_output_options_exit_2_before_writing(tmp_path, option):
    out = tmp_path / "never"
    result = invoke("diagnose", *SVM, "--out", out, *option)
    assert result.exit_code == 2 and option[0] in result.output and not out.exists()


def test_time_is_carried_into_the_summaries_and_alarms(files):
    config = Config(svm={"train_steps_per_state": 100})
    svm = load_models(files / "svm" / "svm.skops", config)["S0"]
    scenario = scenario_by_name(config, "S3")
    d = diagnose(config, simulate(config, scenario, range(2)), single_model_set(config), svm,
                 config.diagnosis.alpha_p)
    time = 1000.0 + 0.25 * np.arange(scenario.steps)[None, :].repeat(2, axis=0)   # 4 Hz from t = 1000 s
    b = scenario_batch(config, scenario, d, 2)._replace(time=time)
    v = batch_verdicts(config, b, "all")
    s = v.summary
    reached = s["isolated_step"].notna()
    assert reached.any()
    np.testing.assert_allclose(s.loc[reached, "isolated_time"], 1000 + 0.25 * s.loc[reached, "isolated_step"])
    np.testing.assert_allclose(s["detection_delay_time"], 0.25 * s["detection_delay_steps"])
    np.testing.assert_allclose(v.alarms["start_time"], 1000 + 0.25 * v.alarms["start_step"])
    np.testing.assert_allclose(v.probabilities["time"], 1000 + 0.25 * v.probabilities["step"])


def test_time_column_of_a_file_reaches_probabilities_and_figures(files, tmp_path):
    if "time" not in Run.__dataclass_fields__:
        pytest.skip("ingest does not expose Run.time yet")
    diagnose_file(files, "runs.csv", tmp_path)
    probs = pd.read_csv(tmp_path / "probabilities.csv")
    np.testing.assert_allclose(probs["time"], 0.5 * probs["step"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["time_unit"] != "step"
    mm = summary["runs"][0]["methods"][0]
    assert mm["detection_delay_time"] == pytest.approx(0.5 * mm["detection_delay_steps"])


def test_iso_times_are_reported_as_the_file_wrote_them(files):
    """A run whose ingest gives ISO-8601 times (seconds since 1970 and the file's text)."""
    from dataclasses import dataclass

    from pumpdiag_cli.commands.diagnose import diagnose_runs, time_unit
    from pumpdiag_cli.commands.run_tables import verdict_lines

    TimedRun = Run
    if "time_labels" not in Run.__dataclass_fields__:
        @dataclass(frozen=True)
        class TimedRun(Run):     # the fields ingest gives a run with a time column
            time: np.ndarray | None = None
            time_labels: np.ndarray | None = None
            run: str | None = None
            onset: int | None = None
            ramp_steps: int | None = None

    config = Config(svm={"train_steps_per_state": 100})
    models = load_models(files / "svm" / "svm.skops", config)
    scenario = scenario_by_name(config, "S2")
    stamps = pd.date_range("2026-12-14T08:00:00Z", periods=scenario.steps, freq="2s")
    labels = np.array([t.strftime("%Y-%m-%dT%H:%M:%SZ") for t in stamps], dtype=object)
    seconds = ((stamps - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1)).to_numpy()
    run = TimedRun(scenario="x", seed="0", y=simulate(config, scenario, range(1))[0], true_state=scenario.true_state,
                   ramp=scenario.ramp, time=seconds, time_labels=labels, run="rig", onset=scenario.onsets[0],
                   ramp_steps=scenario.ramp_steps)
    (b,) = diagnose_runs(config, models, [run], lambda _: None)
    assert time_unit([run]) == "s"
    s = batch_verdicts(config, b).summary
    fused = s[s["label"] == "SVM-MM(0.98)"].iloc[0]
    assert fused["isolated_at"] == labels[int(fused["isolated_step"])]
    assert fused["detection_delay_time"] == 2 * fused["detection_delay_steps"]
    (line,) = verdict_lines(config, s, "s")
    assert f"({labels[int(fused['isolated_step'])]})" in line and line.startswith("rig:")


def _mixed_frame(n: int, seed: int = 0) -> pd.DataFrame:
    """Every kind of column the tables hold: text (with gaps and non-ASCII), integers,
    booleans, floats with NaN, ±0, ±inf, tiny and huge values."""
    rng = np.random.default_rng(seed)
    floats = rng.standard_normal(n) * 10.0 ** rng.integers(-12, 14, n)
    floats[rng.random(n) < 0.1] = np.nan
    floats[rng.random(n) < 0.05] = -0.0
    floats[rng.random(n) < 0.05] = 0.0
    floats[rng.random(n) < 0.02] = np.inf
    floats[rng.random(n) < 0.02] = -np.inf
    text = np.array(["pumpA", "S1_0", "ε d", "unknown", "a b"], dtype=object)[rng.integers(0, 5, n)]
    text[rng.random(n) < 0.1] = None
    return pd.DataFrame({"run": text, "step": rng.integers(-5, 400, n), "missing": rng.random(n) < 0.3,
                         "p_S0": np.round(rng.random(n), 3), "value": floats,
                         "f32": rng.random(n).astype(np.float32), "alpha_p": rng.choice([1.0, 0.0, 0.98], n)})


@pytest.mark.parametrize("text", ["plain", "comma"])
def test_csv_files_are_what_pandas_writes(tmp_path, text, monkeypatch):
    from pumpdiag_cli.io import tablefiles

    frame = _mixed_frame(3000)
    if text == "comma":   # a field that needs quoting: the same bytes through pandas' own writer
        frame.loc[5, "run"] = 'a, "quoted" name'
    reference = frame.to_csv(index=False, float_format="%.10g", lineterminator="\n")
    tablefiles.write_csv(tmp_path / "one.csv", frame)
    assert (tmp_path / "one.csv").read_text(encoding="utf-8") == reference
    monkeypatch.setattr(tablefiles, "_CSV_CHUNK_ROWS", 1100)   # a large table, written a slice at a time
    tablefiles.write_csv(tmp_path / "sliced.csv", frame)
    assert (tmp_path / "sliced.csv").read_text(encoding="utf-8") == reference
    # streamed in pieces: the bytes of the whole
    tablefiles.write_table_chunks(tmp_path, "pieces", (frame.iloc[lo:lo + 700] for lo in range(0, len(frame), 700)))
    assert (tmp_path / "pieces.csv").read_text(encoding="utf-8") == reference


def test_parquet_in_pieces_holds_the_whole_table(tmp_path, monkeypatch):
    pytest.importorskip("pyarrow")

    frame = _mixed_frame(2000, seed=1)
    tablefiles.write_table_chunks(tmp_path, "pieces", (frame.iloc[lo:lo + 300] for lo in range(0, len(frame), 300)),
                          fmt="parquet")
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "pieces.parquet"), frame)
    monkeypatch.setattr(tablefiles, "_CSV_CHUNK_ROWS", 700)   # a large table, a row group per slice
    tablefiles.write_table(tmp_path, "sliced", frame, fmt="parquet")
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "sliced.parquet"), frame)


@pytest.mark.parametrize("ids", ["run", "scenario"])
def test_summary_json_is_the_nested_document(ids):
    """summary.json equals json.dumps of the document built record by record (the
    reference: runs in order of first appearance, each with its methods, then its fault)."""
    from pumpdiag_cli.commands.run_tables import json_number, summary_json

    rng = np.random.default_rng(2)
    runs, methods = 7, 3
    n = runs * methods
    order = rng.permutation(runs)   # rows of a run need not be adjacent
    cols = ({"run": np.array([f"r{i}" for i in order], dtype=object).repeat(methods)} if ids == "run" else
            {"scenario": np.array(["S1", "S2"], dtype=object)[order % 2].repeat(methods),
             "seed": order.repeat(methods)})
    frame = pd.DataFrame({**cols, "method": np.tile(np.array(["MM", "SVM", "SVM-MM"], dtype=object), runs),
                          "alpha_p": np.tile([1.0, 0.0, 0.98], runs),
                          "first_alarm_step": np.where(rng.random(n) < 0.3, np.nan, rng.integers(0, 400, n)),
                          "isolated": np.where(rng.random(n) < 0.3, "", "S1").astype(object),
                          "isolated_name": np.where(rng.random(n) < 0.5, "ε shaft \"x\"", "").astype(object),
                          "final_p": rng.random(n), "episodes": rng.integers(0, 9, n),
                          "fault": np.array(["S1", "", "S2", "S1", "", "S4", "S3"], dtype=object)[order].repeat(methods),
                          "eps_d": np.where(rng.random(n) < 0.3, np.nan, rng.random(n)), "flicker": rng.integers(0, 5, n),
                          "ok": rng.random(n) < 0.5})
    frame = frame.sample(frac=1.0, random_state=3).reset_index(drop=True)
    config = Config()
    text = summary_json(config, frame, "s")

    id_cols = ["run"] if ids == "run" else ["scenario", "seed"]
    whole = [c for c in frame.columns if c.endswith(("_step", "_steps")) or c == "flicker"]
    entries: dict = {}
    for record in frame.astype(object).where(frame.notna(), None).to_dict("records"):
        record.update({c: None if record[c] is None else int(record[c]) for c in whole})   # never → null
        key = tuple(record.pop(c) for c in id_cols)
        entry = entries.setdefault(key, {**dict(zip(id_cols, key)), "methods": []})
        entry["fault"] = record.pop("fault") or None
        entry["methods"].append(record)
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))
    assert list(doc)[-1] == "runs"
    steps = [m["first_alarm_step"] for r in doc["runs"] for m in r["methods"]]
    assert None in steps and all(s is None or type(s) is int for s in steps)
    expected = json.dumps({k: v for k, v in doc.items() if k != "runs"} | {"runs": list(entries.values())},
                          indent=1, ensure_ascii=False, default=json_number) + "\n"
    assert text == expected


def test_verdicts_worked_out_in_blocks_of_runs_are_the_same_tables(files):
    from pumpdiag_cli.commands.run_tables import batch_block, blocked_verdicts

    config = Config(svm={"train_steps_per_state": 100}, schedule={"normal_steps": 40, "ramp_steps": 60,
                                                                  "fault_steps": 20})
    models = load_models(files / "svm" / "svm.skops", config)
    scenario = scenario_by_name(config, "S3")
    d = diagnose(config, simulate(config, scenario, range(5)), single_model_set(config), models["S0"],
                 config.diagnosis.alpha_p)
    b = scenario_batch(config, scenario, d, 5)
    b = b._replace(true_index=np.where(np.arange(5) == 3, -2, b.true_index))   # one run without truth
    whole = batch_verdicts(config, b, "none")
    blocked = blocked_verdicts(config, b, runs=2)
    for name in ("summary", "alarms", "metrics"):
        pd.testing.assert_frame_equal(getattr(blocked, name), getattr(whole, name))
    assert len(whole.alarms) and len(whole.metrics) == 4 * 4     # 4 runs with truth × 4 methods
    one = batch_verdicts(config, batch_block(b, np.array([3])), "none")
    assert "eps_d" not in one.summary    # a block alone without truth has no truth columns
