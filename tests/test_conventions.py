"""What a user expects of any command line, and of the package around it: --version from the
one source, help everywhere, completion, choices refused at parse time, inputs refused
before the heavy imports, stdout carrying the run folder (or JSON), -q/-v, run.log,
python -m, --jobs 0 refused; the packaging metadata, the shipped example and the paper's tables."""

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

import pumpdiag_cli
from pumpdiag_cli.cli.app import app
from pumpdiag_cli.report import paper

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
FAST = ["--set", "svm.train_steps_per_state=100", "--set", "monte_carlo.seeds=2"]
HEAVY = ("numpy", "pandas", "sklearn", "skops", "matplotlib", "scipy")


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def run_module(*args, env=None, cwd=None):
    """``python -m pumpdiag_cli ARGS`` in a fresh interpreter (this checkout first on the path)."""
    environ = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), **(env or {})}
    return subprocess.run([sys.executable, "-m", "pumpdiag_cli", *map(str, args)], capture_output=True, text=True,
                          env=environ, cwd=cwd or ROOT, timeout=120)


def run_in_fresh_interpreter(cases: list[list[str]]) -> tuple[list[tuple[int, str]], set[str]]:
    """Run each command line in one fresh interpreter: (exit code, stderr) per case, and the
    heavy modules imported by them all together."""
    code = ("import contextlib, io, json, sys\nfrom pumpdiag_cli.cli.app import app\nresults = []\n"
            "for args in json.loads(sys.argv[1]):\n    err = io.StringIO()\n"
            "    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):\n"
            "        try:\n            app(args, prog_name='pumpdiag')\n        except SystemExit as exc:\n"
            "            results.append([exc.code, err.getvalue()])\n"
            "print(json.dumps([results, sorted(m for m in sys.modules if m.split('.')[0] in %r)]))\n" % (HEAVY,))
    environ = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code, json.dumps([[str(a) for a in c] for c in cases])],
                          capture_output=True, text=True, env=environ, cwd=ROOT, timeout=120)
    results, modules = json.loads(proc.stdout.strip().splitlines()[-1])
    return [tuple(r) for r in results], {m.split(".")[0] for m in modules}


CHOICES = [  # (command line, the option the error names)
    (["diagnose", "--scenario", "bogus"], "--scenario"),
    (["sweep-alpha", "--backend", "spark"], "--backend"),
    (["sweep-alpha", "--jobs", "-2"], "--jobs"),
]
REFUSALS = [  # (command line, the message)
    (["simulate", "--set", "noise.relative_sigm=1"], "noise.relative_sigm: unknown key"),
    (["simulate", "--fault", "S9"], "--fault 'S9': not a scenario"),
    (["diagnose", "--measurements", "no_such_file.csv"], "measurement file not found: no_such_file.csv"),
    (["diagnose", "--model", "no_such.skops"], "model file not found: no_such.skops"),
    (["sweep-alpha", "--jobs", "0"], "--jobs 0"),
]


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """Every bad command line of CHOICES and REFUSALS, run in one fresh interpreter."""
    out = tmp_path_factory.mktemp("refused") / "run"
    results, heavy = run_in_fresh_interpreter([args for args, _ in CHOICES]
                                              + [[*args, "--out", out] for args, _ in REFUSALS])
    return results, heavy, out


# ---------------------------------------------------------------- the command line

def test_version_comes_from_the_package():
    result = invoke("--version")
    assert result.exit_code == 0 and result.stdout.strip() == f"pumpdiag {pumpdiag_cli.__version__}"


def test_bare_pumpdiag_prints_help_and_succeeds():
    result = invoke()
    assert result.exit_code == 0
    assert "Usage" in result.stdout and "reproduce" in result.stdout and "sweep-alpha" in result.stdout


@pytest.mark.parametrize("args", [["-h"], ["simulate", "-h"], ["diagnose", "-h"], ["sweep-alpha", "--help"]])
def test_short_and_long_help(args):
    result = invoke(*args)
    assert result.exit_code == 0 and "Usage" in result.stdout


def test_python_dash_m_runs_the_same_command_line():
    proc = run_module("--help")
    assert proc.returncode == 0 and "simulate" in proc.stdout and "train-svm" in proc.stdout


def test_shell_completion_completes_commands_and_choices():
    proc = run_module(env={"_PUMPDIAG_COMPLETE": "complete_bash", "COMP_WORDS": "pumpdiag sim", "COMP_CWORD": "1"})
    assert proc.returncode == 0 and proc.stdout.split() == ["simulate"]
    proc = run_module(env={"_PUMPDIAG_COMPLETE": "complete_bash", "COMP_WORDS": "pumpdiag diagnose --scenario t",
                           "COMP_CWORD": "3"})
    assert proc.stdout.split() == ["two-fault"]


@pytest.mark.parametrize("case", range(len(CHOICES)))
def test_a_bad_choice_fails_at_parse_time(refused, case):
    (code, stderr), option = refused[0][case], CHOICES[case][1]
    assert code == 2 and option in stderr


@pytest.mark.parametrize("case", range(len(REFUSALS)))
def test_a_refused_input_exits_2_naming_it(refused, case):
    (code, stderr), needle = refused[0][len(CHOICES) + case], REFUSALS[case][1]
    assert code == 2 and needle in stderr and "Traceback" not in stderr


def test_refusals_import_neither_numpy_nor_sklearn_nor_matplotlib_and_write_nothing(refused):
    results, heavy, out = refused
    assert len(results) == len(CHOICES) + len(REFUSALS)
    assert heavy == set(), heavy
    assert not out.exists()


def test_simulate_needs_no_scikit_learn(tmp_path):
    [(code, _)], heavy = run_in_fresh_interpreter([["simulate", "--fault", "S1", "--seeds", "1", "--set",
                                                    "schedule.ramp_steps=20", "--out", str(tmp_path / "run")]])
    assert code == 0
    assert "sklearn" not in heavy and "skops" not in heavy and "matplotlib" in heavy


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "run"
    result = invoke("simulate", "--fault", "S1", "--seeds", "1", "--set", "schedule.ramp_steps=20", "--out", out)
    assert result.exit_code == 0, result.output
    return out, result


def test_stdout_ends_with_the_run_folder_and_progress_goes_to_stderr(simulated):
    out, result = simulated
    assert result.stdout.splitlines()[-1] == str(out)
    assert "wrote" in result.stderr and "wrote" not in result.stdout


def test_run_log_keeps_what_was_logged(simulated):
    out, result = simulated
    log = (out / "run.log").read_text()
    assert log.startswith(f"# pumpdiag {pumpdiag_cli.__version__}")
    for line in result.stderr.splitlines():
        assert line in log
    assert re.search(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00 +\d+\.\d\d s  wrote ", log, re.M)


def test_json_prints_a_machine_readable_summary(tmp_path):
    result = invoke("simulate", "--fault", "S1", "--seeds", "1", "--set", "schedule.ramp_steps=20", "--json",
                    "--out", tmp_path / "run")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary == {"out": str(tmp_path / "run"), "command": "simulate", "pumpdiag": pumpdiag_cli.__version__}


def test_json_prints_the_summary_json_a_command_wrote(tmp_path, capsys):
    from pumpdiag_cli.cli.session import Session
    from pumpdiag_cli.io import runfolder

    session = Session("diagnose", as_json=True)
    session.folder(tmp_path / "run")
    try:
        runfolder.write_text(session.out / "summary.json", '{"runs": [{"run": "r1", "isolated": "S3"}]}\n')
    finally:
        runfolder.close_runs()
    session.result()
    assert json.loads(capsys.readouterr().out) == {"runs": [{"run": "r1", "isolated": "S3"}]}


def test_quiet_silences_progress_and_verbose_adds_times(tmp_path):
    args = ["simulate", "--fault", "S1", "--seeds", "1", "--set", "schedule.ramp_steps=20"]
    quiet = invoke(*args, "-q", "--out", tmp_path / "q")
    assert quiet.exit_code == 0 and quiet.stderr == ""
    assert "wrote" in (tmp_path / "q" / "run.log").read_text()          # still logged
    verbose = invoke(*args, "-v", "--out", tmp_path / "v")
    assert verbose.exit_code == 0 and re.search(r"^\[ *\d+\.\d\d s\] run folder ", verbose.stderr, re.M)
    both = invoke(*args, "-q", "-v", "--out", tmp_path / "b")
    assert both.exit_code == 2 and "exclude each other" in both.stderr


# ---------------------------------------------------------------- the quick start

def test_quick_start_reproduce_writes_where_git_ignores_it():
    """`pumpdiag reproduce` with no --out writes under results/, which git ignores, while the
    committed reference report stays tracked (so the quick start leaves `git status` clean)."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    from pumpdiag_cli.io.runfolder import run_folder

    default = run_folder(None, "reproduce")
    assert not default.is_absolute() and default.parts[0] == "results"
    for name in ("REPORT.md", "manifest.json", "table3.csv", "figure5_S1.png", "run.log", "chunks/S1.csv"):
        ignored = subprocess.run(["git", "check-ignore", "-q", str(default / name)], cwd=ROOT)
        assert ignored.returncode == 0, f"{default / name} would show in git status"
    tracked = subprocess.run(["git", "ls-files", "reference/paper"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    assert "reference/paper/REPORT.md" in tracked and "reference/paper/table3.csv" in tracked
    help_text = invoke("reproduce", "--help").stdout
    assert "results/paper" not in help_text


def test_the_readme_example_runs_on_the_shipped_recording(tmp_path, monkeypatch):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    line = next(ln for ln in readme.splitlines() if ln.startswith("pumpdiag diagnose --measurements examples/"))
    monkeypatch.chdir(ROOT)
    # the README's command line as written, plus a small SVM and no two-fault sets to train (speed only)
    args = line.split()[1:] + ["--set", "svm.train_steps_per_state=100", "--set", "scenarios.pairs=[]", "-q",
                               "--out", str(tmp_path / "run")]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    probs = pd.read_csv(tmp_path / "run" / "probabilities.csv")
    recording = pd.read_csv(ROOT / "examples" / "pump_bar.csv")
    assert probs["step"].nunique() == len(recording) == 400
    gaps = recording.drop(columns="time").isna().any(axis=1).to_numpy()
    assert 0 < gaps.sum() < 10
    mm = probs[probs["method"] == "MM"].sort_values("step")
    assert (mm["missing"].to_numpy() == gaps).all()
    assert set(mm["state"].iloc[-50:]) == {"S3"}                # the file is a simulated S3


def test_the_shipped_recording_is_what_its_script_writes():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_pump_bar", ROOT / "examples" / "make_pump_bar.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (ROOT / "examples" / "pump_bar.csv").read_text(encoding="utf-8") == module.recording()
    frame = pd.read_csv(ROOT / "examples" / "pump_bar.csv")
    assert list(frame.columns) == ["time", "N", "M", "p_i", "p_o", "q"]
    normal = frame.iloc[:100]
    assert abs(normal["p_o"].mean() - 160) < 1 and abs(normal["q"].mean() * 60_000 - 7.02) < 0.05   # bar, m³/s


# ---------------------------------------------------------------- packaging and docs

def test_packaging_metadata_has_one_version_an_spdx_licence_and_the_paper():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    meta = project["project"]
    assert "version" not in meta and "version" in meta["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "pumpdiag_cli.version.__version__"}
    assert meta["license"] == "MIT" and all((ROOT / f).is_file() for f in meta["license-files"])
    assert "MIT License" in (ROOT / "LICENSE").read_text()
    assert meta["authors"] and meta["classifiers"]
    assert "10.3390/jmse10121968" in " ".join(meta["urls"].values())
    assert not any("License ::" in c for c in meta["classifiers"])     # SPDX expression, not a classifier


def test_citation_cff_cites_the_paper():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    paper_ref = cff["preferred-citation"]
    assert paper_ref["doi"] == "10.3390/jmse10121968" and paper_ref["year"] == 2022
    assert paper_ref["authors"][0]["family-names"] == "Yu" and "Plunger Pump" in paper_ref["title"]
    assert "version" not in cff        # the version is written once, in pumpdiag_cli/__init__.py


def test_docs_paper_tables_csv_matches_the_tables_the_code_compares_with():
    frame = pd.read_csv(ROOT / "docs" / "paper_tables.csv")
    t3 = frame[frame["table"] == 3]
    t4 = frame[frame["table"] == 4]
    assert {(r.fault, r.alpha_p): (r.eps_d, None if pd.isna(r.eps_i) else r.eps_i) for r in t3.itertuples()} == paper.TABLE3
    assert {(r.scenario, r.fault, r.alpha_p): (r.eps_d, r.eps_i) for r in t4.itertuples()} == paper.TABLE4
    spec = (ROOT / "docs" / "SPEC.md").read_text()
    assert "seed/" not in spec and "10.3390/jmse10121968" in spec


def test_a_test_session_removes_its_model_cache_at_its_end(tmp_path):
    """tests/conftest.py gives each session a cache folder of its own, and removes it (with
    what was trained into it) when the session ends; a folder the environment names is kept."""
    shutil.copy(ROOT / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_inner.py").write_text(
        "import os, pathlib\n"
        "def test_it():\n"
        "    folder = pathlib.Path(os.environ['PUMPDIAG_CACHE_DIR'])\n"
        "    (folder / 'trained.skops').write_text('x')\n"
        f"    pathlib.Path({str(tmp_path / 'seen.txt')!r}).write_text(str(folder))\n")
    env = {k: v for k, v in os.environ.items() if k != "PUMPDIAG_CACHE_DIR"}
    args = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / "test_inner.py")]
    done = subprocess.run(args, capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    made = Path((tmp_path / "seen.txt").read_text())
    assert made.name.startswith("pumpdiag-test-cache-") and not made.exists()
    kept = tmp_path / "users-cache"
    kept.mkdir()
    done = subprocess.run(args, capture_output=True, text=True, cwd=tmp_path, timeout=120,
                          env={**env, "PUMPDIAG_CACHE_DIR": str(kept)})
    assert done.returncode == 0, done.stdout + done.stderr
    assert (kept / "trained.skops").exists()
