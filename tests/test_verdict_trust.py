"""A verdict a pump engineer can trust (issue 24): the model-fit check flags a plant unlike
the model and passes it calibrated; the held sequence and the first fault isolated are
alarms.csv's record; alarms count stretches away from normal; the floor's cap is labelled;
the evidence grows with the data; a field file's tables speak of runs, not of the paper."""

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import pumpdiag_cli as pdg
from pumpdiag_cli.cli.app import app
from pumpdiag_cli.commands.run_tables import Batch, batch_verdicts, verdict_lines
from pumpdiag_cli.diagnosis import verdict
from pumpdiag_cli.experiments.pipeline import Diagnosis

runner = CliRunner()
SHORT = ["schedule.normal_steps=60", "schedule.ramp_steps=80", "schedule.fault_steps=20",
         "svm.train_steps_per_state=100"]
#: A pump unlike the model: geometry a few % off, losses, 0.5–3 % noise, a wandering load.
PLANT = ["plant.pump.plunger_diameter_mm=6.12", "plant.pump.swash_angle_deg=15.3",
         "plant.pump.volumetric_efficiency=0.9", "plant.pump.hydromechanical_efficiency=0.92",
         "plant.relative_sigma=[0.005,0.03,0.01,0.02,0.015]", "plant.profile.load_wander=0.02"]


def _sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    """Eight runs (S1–S4 × 2) of the mismatched plant, diagnosed uncalibrated by the CLI."""
    folder = tmp_path_factory.mktemp("trust")
    config = pdg.load_config(None, SHORT + PLANT)
    frames = []
    for fault in ("S1", "S2", "S3", "S4"):
        frame = pdg.simulate(config, fault, seeds=2)
        frame.insert(0, "run", [f"{fault}_{s}" for s in frame["seed"]])
        frames.append(frame.drop(columns=["scenario", "seed", "step"]))
    pd.concat(frames).to_csv(folder / "pump.csv", index=False)
    result = runner.invoke(app, ["diagnose", *_sets(SHORT), "--measurements", str(folder / "pump.csv"),
                                 "--out", str(folder / "out"), "--no-figures", "--probabilities", "none"])
    assert result.exit_code == 0, result.output
    return folder, config, result


def test_a_plant_unlike_the_model_is_flagged_and_told_to_calibrate(field):
    folder, _, result = field
    summary = json.loads((folder / "out" / "summary.json").read_text(encoding="utf-8"))
    fits = [r["model_fit"] for r in summary["runs"]]
    assert len(fits) == 8 and not any(f["ok"] for f in fits)
    assert all(f["statistic"] > f["limit"] and f["expected"] == 5 for f in fits)
    lines = result.stdout.strip().splitlines()[:-1]
    assert len(lines) == 8 and all("model fit: poor" in line and "pumpdiag calibrate" in line for line in lines)
    # one warning block for the file, on stderr, not one per run
    assert result.stderr.count("the model does not fit this pump") == 1
    assert "on 8 of 8 runs of pump.csv" in result.stderr and "pumpdiag calibrate" in result.stderr


def test_where_the_model_does_not_fit_no_detection_is_scored_from_an_alarm_before_onset(field):
    folder, config, _ = field
    onset = config.schedule.normal_steps
    alarms = pd.read_csv(folder / "out" / "alarms.csv")
    metrics = pd.read_csv(folder / "out" / "metrics.csv")
    on_at_onset = alarms[(alarms["start_step"] < onset) & (alarms["end_step"] >= onset - 1)]
    on = set(zip(on_at_onset["run"], on_at_onset["method"], on_at_onset["alpha_p"]))
    assert on, "the mismatched plant alarms before onset"
    for r in metrics.itertuples():
        if (r.run, r.method, r.alpha_p) in on and r.method != "SVM":   # SVM: its own alarms (paper metric on p)
            assert np.isnan(r.eps_d) and r.eps_d_unscored, r
    assert not (metrics["eps_d"] == 0).any()
    table = (folder / "out" / "table3.md").read_text(encoding="utf-8")
    assert "The model does not fit this pump" in table and "not scored" in table


def test_the_same_plant_calibrated_fits():
    config = pdg.load_config(None, SHORT + PLANT)
    cal = pdg.calibrate(config, pdg.simulate(config, "S0", seeds=1, steps=2000)).config
    data = pd.concat([pdg.simulate(cal, fault, seeds=2) for fault in ("S1", "S3")])
    result = pdg.diagnose(cal, data, pdg.train(cal), severity=False, probabilities="none")
    assert all(r["model_fit"]["ok"] for r in result.summary["runs"])
    assert all("model fit: ok" in line for line in result.lines)


def test_held_and_first_isolated_are_the_record_of_alarms_csv(field):
    folder, _, _ = field
    summary = json.loads((folder / "out" / "summary.json").read_text(encoding="utf-8"))
    alarms = pd.read_csv(folder / "out" / "alarms.csv")
    checked = 0
    for run in summary["runs"]:
        for m in run["methods"]:
            rows = alarms[(alarms["run"] == run["run"]) & (alarms["method"] == m["method"])
                          & (alarms["alpha_p"] == m["alpha_p"]) & alarms["state"].str.match(r"^S[1-9]")]
            record = [{"state": s, "start": int(a), "end": int(e)}
                      for s, a, e in zip(rows["state"], rows["start_step"], rows["end_step"])]
            assert m["held"] == record
            first = record[0] if record else None
            assert m["first_isolated"] == {"state": first and first["state"], "step": first and first["start"]}
            checked += bool(record)
    assert checked > 8


def test_with_the_alarm_logic_held_keeps_faults_held_for_the_confirmation(field):
    folder, config, _ = field
    logic = config.model_copy(update={"diagnosis": config.diagnosis.model_copy(update={
        "alarm": config.diagnosis.alarm.model_copy(update={"confirm_steps": 3, "window_steps": 4})})})
    result = pdg.diagnose(logic, folder / "pump.csv", severity=False, probabilities="none")
    for run in result.summary["runs"]:
        for m in run["methods"]:
            a = result.alarms
            rows = a[(a["run"] == run["run"]) & (a["label"] == m["label"]) if "label" in a else
                     (a["run"] == run["run"]) & (a["method"] == m["method"]) & (a["alpha_p"] == m["alpha_p"])]
            rows = rows[rows["state"].str.match(r"^S[1-9]") & (rows["steps"] >= 3)]
            assert m["held"] == [{"state": s, "start": int(b), "end": int(e)}
                                 for s, b, e in zip(rows["state"], rows["start_step"], rows["end_step"])]


def _batch(sequences, final_p, loglik=None):
    """A batch whose every method assesses ``sequences`` (runs, steps) of state indices
    (−1 unknown) with probability ``final_p`` on the last step, 0.99 before."""
    seq = np.asarray(sequences)
    runs, steps = seq.shape
    m = 5
    p = np.full((runs, steps, m), 0.0025)
    onehot = (seq[..., None] == np.arange(m))
    p = np.where(onehot, 0.99, p)
    p[seq < 0] = 0.2
    p[:, -1] = np.where(onehot[:, -1], np.asarray(final_p)[:, None], (1 - np.asarray(final_p)[:, None]) / (m - 1))
    ll = np.zeros((runs, steps, m)) if loglik is None else loglik
    d = Diagnosis(("S0", "S1", "S2", "S3", "S4"), np.array([0.98]), p, p, p[:, None], 0, 0, ll)
    ids = np.array([f"r{i}" for i in range(runs)], dtype=object)
    return Batch({"run": ids}, ids, d, None, None, None, np.full(runs, "", dtype=object), np.full(runs, -2),
                 np.full(runs, steps), np.full(runs, 1))


def test_alarms_count_stretches_away_from_normal_and_changes_within_them():
    config = pdg.load_config(None)
    #          normal  S4    unk  S3    normal  S1 to the end
    seq = [[0, 0, 4, 4, -1, 3, 3, 0, 0, 1, 1, 1]]
    b = _batch(seq, [0.99])
    summary = batch_verdicts(config, b, "none").summary
    row = summary[summary["method"] == "SVM-MM"].iloc[0]
    assert (row["alarms"], row["changes"], row["episodes"]) == (2, 2, 4)
    assert row["held"] == [{"state": "S4", "start": 2, "end": 3}, {"state": "S3", "start": 5, "end": 6},
                           {"state": "S1", "start": 9, "end": 11}]
    line = verdict_lines(config, summary, None)[0]
    assert "2 alarms, 2 changes within" in line and "held S4 2–3, S3 5–6, S1 from 9" in line
    assert "first isolated S4 spring breakage at step 2" in line


def test_a_probability_at_the_floors_cap_is_labelled_as_the_cap():
    config = pdg.load_config(None)
    cap = 1 - 4 * config.diagnosis.floor          # 0.96 with 5 states
    b = _batch([[0, 1, 1, 1], [0, 1, 1, 1]], [0.98 * cap + 0.02, 0.955])
    summary = batch_verdicts(config, b, "none").summary
    lines = verdict_lines(config, summary, None)
    assert "p 0.961, at the floor's cap" in lines[0]
    assert "p = 0.955" in lines[1] and "cap" not in lines[1]
    fused = summary[summary["method"] == "SVM-MM"]
    assert list(fused["final_p_at_cap"]) == [True, False] and fused["p_cap"].iloc[0] == pytest.approx(0.9608)


def test_the_evidence_grows_with_the_data():
    """Each step S1 is held adds its log-likelihood ratio over the runner-up (0.5 nats here):
    4 steps held give 2 nats ("weak"), 12 give 6 ("moderate")."""
    config = pdg.load_config(None)
    steps = 20
    seq = np.zeros((2, steps), dtype=int)
    seq[0, -4:], seq[1, -12:] = 1, 1
    ll = np.zeros((2, steps, 5))
    ll[..., 1] = 0.5      # S1 is 0.5 nats likelier than any other model at every step
    ll[..., 3] = 0.1
    summary = batch_verdicts(config, _batch(seq, [0.99, 0.99], ll), "none").summary
    fused = summary[summary["method"] == "SVM-MM"]
    assert list(fused["evidence_llr"]) == pytest.approx([4 * 0.4, 12 * 0.4])
    assert list(fused["evidence_steps"]) == [4, 12] and list(fused["evidence_against"]) == ["S3", "S3"]
    assert list(fused["evidence_word"]) == ["weak", "moderate"]
    assert list(verdict.evidence_word(np.array([0.5, 1.0, 3.0, 10.0]))) == ["none", "weak", "moderate", "strong"]


def test_a_field_files_tables_speak_of_runs_and_of_this_pump(field):
    folder, _, _ = field
    table = (folder / "out" / "table3.md").read_text(encoding="utf-8")
    assert "paper" not in table and "seed" not in table and "runs of each fault" in table
    assert "paper_eps_d" not in pd.read_csv(folder / "out" / "table3.csv").columns
    prognosis = (folder / "out" / "prognosis.md").read_text(encoding="utf-8")
    assert "seed" not in prognosis and "over runs" in prognosis
    header, _, *rows = [line for line in prognosis.splitlines() if line.startswith("|")]
    assert header.startswith("| fault | method |")
    assert {row.split(" | ")[0].lstrip("| ") for row in rows} == {"S1", "S2", "S3", "S4"}   # by fault, not run id
    assert "runs" in pd.read_csv(folder / "out" / "prognosis.csv").columns
