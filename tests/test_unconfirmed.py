"""With ``prognosis.from_detection``, a verdict whose isolated fault its own severity filter
contradicts (it weighs less than ``prognosis.confirm_weight`` among the candidates) says so
in the line and in summary.json; a confirmed isolation, or ``confirm_weight: 0``, has no
such words."""

from __future__ import annotations

import json
import re

import pandas as pd
import pytest
from typer.testing import CliRunner

import pumpdiag_cli as pdg
from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import load_config

SMALL = ["svm.train_steps_per_state=100", "scenarios.pairs=[]"]
VERDICT = [*SMALL, "prognosis.from_detection=true", "diagnosis.verdict_method=MM"]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Six S1 runs cut at step 220, half-way up the ramp: the MM has isolated S4 on some,
    early and wrongly, while S1's and S3's severity filters explain the data."""
    from pumpdiag_cli.commands.common import train_models, write_models

    folder = tmp_path_factory.mktemp("unconfirmed")
    config = load_config(None, SMALL)
    model = write_models(folder / "svm", config, *train_models(config)[:2])
    frame = pdg.simulate(load_config(None, []), "S1", seeds=6)
    path = folder / "s1.csv"
    frame[frame["step"] <= 220].to_csv(path, index=False)
    return model, path


def _diagnose(recording, out, *sets):
    model, path = recording
    extra = [a for o in (*VERDICT, *sets) for a in ("--set", o)]
    result = CliRunner().invoke(app, ["diagnose", "--measurements", str(path), "--out", str(out), "--model",
                                      str(model), "--no-figures", *extra])
    assert result.exit_code == 0, result.output
    lines = {x.split(":", 1)[0]: x for x in result.output.splitlines() if x.startswith("S1_")}
    runs = {r["run"]: next(m for m in r["methods"] if m["method"] == "MM")
            for r in json.loads((out / "summary.json").read_text())["runs"]}
    return lines, runs


def test_an_isolation_its_own_severity_filter_contradicts_is_called_unconfirmed(recording, tmp_path):
    lines, runs = _diagnose(recording, tmp_path / "a")
    table = pd.read_csv(tmp_path / "a" / "severity.csv")
    cand = table[table["candidate"] & (table["fault"] != "any") & (table["method"] == "MM")]
    unconfirmed = {run for run, m in runs.items() if m["severity"] and m["severity"]["confirmed"] is False}
    confirmed = {run for run, m in runs.items() if m["severity"] and m["severity"]["confirmed"] is True}
    assert unconfirmed and confirmed     # the recording has both
    for run in unconfirmed:
        sev = runs[run]["severity"]
        doubt, fault = sev["unconfirmed"], sev["state"]
        # the weight is the isolated fault's own filter's among the candidates at the run's last step,
        # below confirm_weight (0.1), and another candidate's is above it
        at = cand[(cand["run"] == run) & (cand["step"] == cand.loc[cand["run"] == run, "step"].max())]
        own = at.set_index("fault")["filter_weight"]
        assert doubt["filter_weight"] == pytest.approx(own[fault]) and own[fault] < 0.1
        leader = own.drop(fault).idxmax()
        assert own[leader] > 0.1 and next(iter(doubt["candidates"])) == leader
        isolated = table[(table["run"] == run) & (table["method"] == "MM") & ~table["candidate"]
                         & (table["fault"] == fault)]
        assert doubt["isolated_step"] == isolated["step"].min()
        weight = "< 0.01" if own[fault] < 0.005 else f"{own[fault]:.2f}"
        expected = (f"{fault} isolated at step {doubt['isolated_step']}, unconfirmed: its severity filter weighs "
                    f"{weight} of the candidates ({leader} {own[leader]:.2f}")
        assert expected in lines[run], lines[run]
    for run in confirmed:
        assert "unconfirmed" not in lines[run] and "unconfirmed" not in runs[run]["severity"]


@pytest.mark.parametrize("sets, key", [(("prognosis.confirm_weight=0",), True),
                                       (("prognosis.from_detection=false",), False)])
def test_without_the_confirm_test_no_verdict_says_unconfirmed(recording, tmp_path, sets, key):
    """confirm_weight 0 (the candidates end at isolation): every isolation stands, and the
    words are gone; without from_detection there is nothing to confirm it by: no key."""
    lines, runs = _diagnose(recording, tmp_path / "a", *sets)
    assert not any(re.search("unconfirmed", line) for line in lines.values())
    held = [m["severity"] for m in runs.values() if m["severity"]]
    assert held
    if key:
        assert all(s["confirmed"] is True for s in held)
    else:
        assert all("confirmed" not in s for s in held)
