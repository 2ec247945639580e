"""The command line through typer's CliRunner: every command exits 0 and writes files that
parse; bad configs exit 2 with a message naming the field and no traceback."""

import json

import numpy as np
import pandas as pd
import pytest
import yaml
from helpers import manifest_paths
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app

runner = CliRunner()
FAST = ["--set", "svm.train_steps_per_state=100", "--set", "monte_carlo.seeds=2"]


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_run_folder(folder):
    cfg = yaml.safe_load((folder / "config.yaml").read_text())
    assert cfg["diagnosis"]["threshold"] == 0.95
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["versions"]["pumpdiag"] and manifest["started"] <= manifest["finished"]
    assert manifest["base_seed"] == cfg["monte_carlo"]["base_seed"]


def test_help_lists_every_command():
    result = invoke("--help")
    assert result.exit_code == 0
    for command in ("simulate", "train-svm", "diagnose", "sweep-alpha", "reproduce"):
        assert command in result.output


def test_simulate_writes_measurements_in_reported_units(tmp_path):
    result = invoke("simulate", "--fault", "S2", "--seeds", "3", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    frame = pd.read_csv(tmp_path / "measurements.csv")
    assert list(frame.columns) == ["scenario", "seed", "step", "ramp", "true_state", "N", "M", "p_i", "p_o", "q"]
    assert len(frame) == 3 * 400 and set(frame["seed"]) == {0, 1, 2}
    normal = frame[frame["step"] < 100]
    # Table 1's operating point within the 1 % noise: 5000 r/min, 16 MPa, ~7 L/min
    assert abs(normal["N"].mean() - 5000) < 10 and abs(normal["p_o"].mean() - 16) < 0.05
    assert abs(normal["q"].mean() - 7.02) < 0.02
    full = frame[frame["step"] >= 300]
    assert abs(full["p_o"].mean() - 14) < 0.05          # S2: Δp_o = −2 MPa
    assert (frame.loc[frame["step"] >= 100, "true_state"] == "S2").all()
    assert (tmp_path / "measurements_S2.png").stat().st_size > 0
    assert not (tmp_path / "measurements_S2.pdf").exists()   # PNG only unless --figure-format asks
    assert_run_folder(tmp_path)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    folder = tmp_path_factory.mktemp("svm")
    result = invoke("train-svm", *FAST, "--out", folder)
    assert result.exit_code == 0, result.output
    return folder


def test_train_svm_writes_a_model_and_a_report(trained):
    report = (trained / "svm_report.md").read_text()
    assert "Held-out accuracy" in report and "Brier" in report and "Confusion matrix" in report
    accuracy = json.loads((trained / "manifest.json").read_text())["holdout_accuracy"]["S0"]
    assert accuracy > 0.9
    assert (trained / "svm.skops").stat().st_size > 0
    assert_run_folder(trained)


def test_diagnose_writes_probabilities_metrics_table_and_figures(trained, tmp_path):
    result = invoke("diagnose", *FAST, "--model", trained / "svm.skops", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    probs = pd.read_csv(tmp_path / "probabilities.csv")
    assert list(probs.columns[:5]) == ["scenario", "seed", "step", "method", "alpha_p"]
    p = probs[[f"p_S{i}" for i in range(5)]].to_numpy()
    np.testing.assert_allclose(p.sum(axis=1), 1.0, rtol=1e-9)
    assert set(probs["method"]) == {"MM", "SVM", "SVM-MM"}
    assert set(probs["alpha_p"]) == {1.0, 0.0, 0.98, 0.95}
    assert set(probs["state"]) <= {"S0", "S1", "S2", "S3", "S4", "unknown"}
    metrics = pd.read_csv(tmp_path / "metrics.csv", keep_default_na=True)
    assert list(metrics.columns) == ["scenario", "seed", "method", "alpha_p", "eps_d", "eps_i",
                                     "false_alarm_steps", "wrong_isolation_steps"]
    assert len(metrics) == 4 * 2 * 4        # faults × seeds × methods
    t3 = pd.read_csv(tmp_path / "table3.csv")
    assert {"eps_d_median", "eps_d_lo", "eps_d_hi", "eps_d_never", "paper_eps_d"} <= set(t3.columns)
    md = (tmp_path / "table3.md").read_text()
    assert "| S1 | MM |" in md and "paper ε_d" in md
    for fault in ("S1", "S2", "S3", "S4"):
        assert (tmp_path / f"figure5_{fault}.png").stat().st_size > 10_000
        assert not (tmp_path / f"figure5_{fault}.pdf").exists()   # PNG by default
    # a verdict per simulated run: one stdout line each, the same runs in summary.json
    *lines, folder = result.stdout.strip().splitlines()   # the run folder comes last
    assert folder == str(tmp_path)
    assert [line.split(":")[0] for line in lines] == [f"S{f}_{s}" for f in range(1, 5) for s in range(2)]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [(r["scenario"], r["seed"]) for r in summary["runs"]] == [(f"S{f}", s) for f in range(1, 5) for s in range(2)]
    assert list(pd.read_csv(tmp_path / "alarms.csv").columns[:4]) == ["scenario", "seed", "method", "alpha_p"]
    assert_run_folder(tmp_path)


def test_never_isolated_is_empty_in_csv_and_slash_in_markdown(tmp_path):
    # a tiny ramp budget: 20 steps of fault cannot be isolated by the MM at this tuning
    args = [*FAST, "--set", "schedule.ramp_steps=4", "--set", "schedule.fault_steps=1",
            "--set", "diagnosis.threshold=0.9999", "--set", "diagnosis.floor=0.00001"]  # floor cap 0.99996 > threshold
    result = invoke("diagnose", *args, "--out", tmp_path)
    assert result.exit_code == 0, result.output
    text = (tmp_path / "metrics.csv").read_text().splitlines()
    mm_rows = [line for line in text[1:] if ",MM," in line]
    assert mm_rows and all(line.split(",")[5] == "" for line in mm_rows)    # eps_i empty
    assert "/" in (tmp_path / "table3.md").read_text()


def test_diagnose_reads_the_measurements_simulate_wrote(trained, tmp_path):
    sim = tmp_path / "sim"
    assert invoke("simulate", *FAST, "--fault", "S4", "--seeds", "2", "--out", sim).exit_code == 0
    out = tmp_path / "diag"
    result = invoke("diagnose", *FAST, "--model", trained / "svm.skops",
                    "--measurements", sim / "measurements.csv", "--out", out)
    assert result.exit_code == 0, result.output
    metrics = pd.read_csv(out / "metrics.csv")
    # a file's runs are reported per run (id in `run`), Table 3 per true fault
    assert set(metrics["fault"]) == {"S4"} and set(metrics["run"]) == {"S4_0", "S4_1"}
    assert "scenario" not in metrics and "seed" not in metrics
    assert metrics["eps_d"].notna().all()


def test_config_file_and_set_overrides_are_resolved_into_config_yaml(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("noise:\n  relative_sigma: 0.02\n")
    result = invoke("simulate", "--config", cfg, "--set", "schedule.normal_steps=50", "--fault", "S1",
                    "--seeds", "1", "--out", tmp_path / "run")
    assert result.exit_code == 0, result.output
    resolved = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert resolved["noise"]["relative_sigma"] == 0.02 and resolved["schedule"]["normal_steps"] == 50
    assert len(pd.read_csv(tmp_path / "run" / "measurements.csv")) == 350


@pytest.mark.parametrize("text,field", [
    ("noise:\n  relative_sigm: 0.01\n", "noise.relative_sigm"),
    ("noise:\n  relative_sigma: -0.01\n", "noise.relative_sigma"),
    ("diagnosis:\n  alpha_p: [0.98, 1.5]\n", "diagnosis.alpha_p"),
])
def test_bad_config_exits_2_naming_the_field(tmp_path, text, field):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    result = invoke("simulate", "--config", cfg, "--seeds", "1", "--out", tmp_path / "run")
    assert result.exit_code == 2
    assert field in result.output and "Traceback" not in result.output
    assert not (tmp_path / "run" / "measurements.csv").exists()


def test_reproduce_writes_the_report_and_leaves_a_git_tree_clean(tmp_path, monkeypatch):
    """The quick start in a fresh git repository with the project's .gitignore: `pumpdiag
    reproduce` (no --out) prints its run folder last and `git status` stays clean."""
    import shutil
    import subprocess
    from pathlib import Path

    git = shutil.which("git")
    if git is None:
        pytest.skip("git is not installed")
    root = Path(__file__).resolve().parents[1]
    shutil.copy(root / ".gitignore", tmp_path / ".gitignore")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / ".gitkeep").write_text("")
    for cmd in (["init", "-q"], ["add", "-A"], ["-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-qm", "x"]):
        subprocess.run([git, *cmd], cwd=tmp_path, check=True, capture_output=True)
    monkeypatch.chdir(tmp_path)
    # small sections (what is checked is that each is there and listed, not its statistics)
    result = invoke("reproduce", *FAST, "--set", "sweep.seeds=4", "--set", "sweep.chunk_seeds=2", "--set",
                    "compare.seeds=4", "--set", "compare.healthy_steps=400", "--set", "calibration.healthy_steps=300")
    assert result.exit_code == 0, result.output
    folder = tmp_path / result.stdout.splitlines()[-1]
    assert result.stdout.splitlines()[0].startswith("Detection: ")        # the bottom line, then the folder
    assert folder.parent == tmp_path / "results" and folder.name.startswith("reproduce-")
    status = subprocess.run([git, "status", "--porcelain", "--untracked-files=all"], cwd=tmp_path,
                            capture_output=True, text=True, check=True).stdout
    assert status == "", status
    report = (folder / "REPORT.md").read_text()
    assert "Table 3" in report and "paper ε_d" in report and "figure5_S1.png" in report
    assert (folder / "figure5_S4.png").exists() and (folder / "table3.csv").exists()
    assert "Table 4" in report and "figure7_S1+S2.png" in report and "figure8_S3+S4.png" in report
    assert (folder / "figure7_S1+S2.png").exists() and (folder / "table4.csv").exists()
    assert "Faults outside the catalogue" in report and "unknown steps" in report
    assert "α_p sweep" in report and (folder / "sweep_eps.png").exists()
    assert "```yaml" in report and (folder / "run.log").exists()
    # provenance, bottom line and definitions come first; the S4 → S3 claim is measured
    head = report.split("## Table 3")[0]
    assert f"pumpdiag {__import__('pumpdiag_cli').__version__}, commit " in head and "generated 20" in head
    assert "**Bottom line**" in head and "ε > 1 means after the ramp" in head
    assert "| MM holds S3 wrongly during S4" in head and "steps, " in head
    # the manifest lists every file the run wrote (run.log is written after it), the sections'
    # folders included; the mismatch section's own manifest lists its folder's, and does not end the run
    on_disk = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    assert sorted({*manifest_paths(folder), "run.log"}) == on_disk
    inner = folder / "mismatch"
    assert manifest_paths(inner) == sorted(
        p.relative_to(inner).as_posix() for p in inner.rglob("*") if p.is_file())


def test_reproduce_without_figures_writes_no_figure_and_no_image_link(tmp_path):
    """``--figures none``: every section, but no figure file and no image in REPORT.md (the
    two-fault and unknown-fault sections used to pass their Markdown on as "draw figures")."""
    result = invoke("reproduce", *FAST, "--set", "sweep.seeds=4", "--set", "sweep.chunk_seeds=2", "--set",
                    "compare.seeds=4", "--set", "compare.healthy_steps=400", "--set", "calibration.healthy_steps=300",
                    "--figures", "none", "--out", tmp_path / "r")
    assert result.exit_code == 0, result.output
    report = (tmp_path / "r" / "REPORT.md").read_text()
    assert "Table 4" in report and "Faults outside the catalogue" in report and "α_p sweep" in report
    assert "![" not in report
    assert not [p.name for p in (tmp_path / "r").rglob("*") if p.suffix in (".png", ".pdf")]


def test_diagnose_two_fault_writes_table4_and_figures(tmp_path):
    result = invoke("diagnose", *FAST, "--scenario", "two-fault", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    t4 = pd.read_csv(tmp_path / "table4.csv")
    assert set(t4["scenario"]) == {"S1+S2", "S3+S4"} and set(t4["order"]) == {1, 2}
    assert {"paper_eps_d", "eps_i_median", "eps_i_never"} <= set(t4.columns)
    probs = pd.read_csv(tmp_path / "probabilities_two_fault.csv")
    assert {"model_set", "p_S0", "p_S1+S2", "p_S3+S4", "state"} <= set(probs.columns)
    assert probs["step"].max() == 699
    metrics = pd.read_csv(tmp_path / "metrics_two_fault.csv")
    assert {"eps_d_2", "eps_i_2", "switch_step"} <= set(metrics.columns)
    assert "| S1+S2 | S2 (second) | MM |" in (tmp_path / "table4.md").read_text()
    for stem in ("figure7_S1+S2", "figure8_S3+S4"):
        assert (tmp_path / f"{stem}.png").stat().st_size > 10_000 and not (tmp_path / f"{stem}.pdf").exists()


def test_a_model_file_loaded_before_gives_the_same_diagnosis_without_skops(trained, tmp_path, monkeypatch):
    """The second ``--model`` load of the same file for the same config comes from the
    cache (no skops load at all); an edited file is loaded, and checked, again."""
    from pumpdiag_cli.io import modelfiles

    monkeypatch.setenv("PUMPDIAG_CACHE_DIR", str(tmp_path / "cache"))
    model = tmp_path / "svm.skops"
    model.write_bytes((trained / "svm.skops").read_bytes())
    args = ["diagnose", *FAST, "--set", "prognosis.write=false", "--no-figures", "--model", model]
    first = invoke(*args, "--out", tmp_path / "a")
    assert first.exit_code == 0, first.output
    real = modelfiles.load_models
    loads = []
    monkeypatch.setattr(modelfiles, "load_models", lambda *a, **k: loads.append(1) or real(*a, **k))
    second = invoke(*args, "--out", tmp_path / "b")
    assert second.exit_code == 0, second.output
    assert loads == []
    for name in ("probabilities.csv", "metrics.csv", "table3.csv"):
        assert (tmp_path / "b" / name).read_bytes() == (tmp_path / "a" / name).read_bytes()
    model.write_bytes(model.read_bytes()[:-10])                        # damaged: loaded again, refused
    third = invoke(*args, "--out", tmp_path / "c")
    assert loads == [1] and third.exit_code == 2
