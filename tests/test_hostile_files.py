"""Hostile files around a run (issue 22, part A): pumpdiag touches only the files of its run
folder that a pumpdiag run wrote, and the trained-SVM cache is never a way in. Each test
plants what another user or an accident could leave, and checks the user's own files stay
as they were and the run ends with exit 2 and a message naming the file (or succeeds without
using what was planted).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_error as assert_error_opening
from helpers import manifest_paths
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.config import load_config
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io import model_cache, modelfiles, runfolder

FAST = ["--set", "svm.train_steps_per_state=100"]
FAST_CONFIG = load_config(None, ["svm.train_steps_per_state=100"])
SIM = ["simulate", "--seeds", 1, "--set", "schedule.ramp_steps=20", "--set", "schedule.fault_steps=5"]
ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
#: the refusal ends stderr (warnings may come first)
assert_error = functools.partial(assert_error_opening, after_warnings=True)


@pytest.fixture(autouse=True)
def _no_debug(monkeypatch):
    monkeypatch.delenv("PUMPDIAG_DEBUG", raising=False)


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def earlier_run(out: Path, fault: str = "S1") -> None:
    result = invoke(*SIM, "--fault", fault, "--out", out)
    assert result.exit_code == 0, result.output


def victim(tmp_path: Path) -> Path:
    """A user's folder outside the run folder, with a file worth keeping."""
    folder = tmp_path / "victim"
    folder.mkdir()
    (folder / "thesis.tex").write_text("\\chapter{years of work}\n")
    return folder


def manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


# ====================================================================== H1: symbolic links

def test_H1_force_never_deletes_through_a_symlinked_subfolder(tmp_path):
    out, away = tmp_path / "run", victim(tmp_path)
    earlier_run(out)
    (out / "sub").symlink_to(away)
    thesis = (away / "thesis.tex").read_bytes()
    entry = {"path": "sub/thesis.tex", "size": len(thesis), "sha256": sha(thesis)}   # even with the right hash
    data = manifest(out)
    data["files"].append(entry)
    (out / "manifest.json").write_text(json.dumps(data))
    result = invoke(*SIM, "--fault", "S2", "--out", out, "--force")
    assert result.exit_code == 0, result.output
    assert "sub/thesis.tex (outside the folder, through a symbolic link)" in result.stderr
    assert (away / "thesis.tex").read_bytes() == thesis
    out = tmp_path / "killed"             # the same through INCOMPLETE (a killed run's mark)
    out.mkdir()
    (out / "sub").symlink_to(away)
    (out / "INCOMPLETE").write_text(f"# pumpdiag simulate (run 0123456789abcdef, pid 1)\n"
                                    f"{sha(thesis)} {len(thesis)} sub/thesis.tex\n")
    result = invoke(*SIM, "--fault", "S2", "--out", out, "--force")
    assert result.exit_code == 0, result.output
    assert "sub/thesis.tex (outside the folder, through a symbolic link)" in result.stderr
    assert (away / "thesis.tex").read_bytes() == thesis


def test_H1_a_symlinked_or_dangling_incomplete_is_refused_and_its_target_untouched(tmp_path):
    away = victim(tmp_path)
    target = away / "thesis.tex"
    os.chmod(target, 0o600)
    before = target.read_bytes()
    for name, link_to in (("linked", target), ("dangling", away / "created-by-pumpdiag")):
        out = tmp_path / name
        out.mkdir()
        (out / "sweep_plan.json").write_text("{}")
        (out / runfolder.INCOMPLETE_FILE).symlink_to(link_to)
        with pytest.raises(InputError, match="INCOMPLETE there was not written by a pumpdiag run"):
            runfolder.run_folder(out, "sweep-alpha", resume=True)
        result = invoke(*SIM, "--fault", "S1", "--out", out, "--force")
        assert_error(result, 2, "INCOMPLETE there was not written by a pumpdiag run")
    assert target.read_bytes() == before and (target.stat().st_mode & 0o777) == 0o600
    assert not (away / "created-by-pumpdiag").exists()


def test_H1_run_log_through_a_symlink_is_never_read_or_replaced(tmp_path):
    out = tmp_path / "run"
    earlier_run(out)
    secret = tmp_path / "secret.txt"
    secret.write_text("password=hunter2\n")
    os.chmod(secret, 0o600)
    (out / "run.log").unlink()
    (out / "run.log").symlink_to(secret)
    result = invoke(*SIM, "--fault", "S2", "--out", out, "--force")
    assert_error(result, 2, "run.log there was not written by a pumpdiag run")
    assert (out / "run.log").is_symlink() and secret.read_text() == "password=hunter2\n"
    assert not any(b"hunter2" in p.read_bytes() for p in out.rglob("*") if p.is_file() and not p.is_symlink())


def test_H1_a_symlinked_chunks_folder_is_refused_and_the_users_file_kept(tmp_path):
    out, away = tmp_path / "sweep", victim(tmp_path)
    (away / "S1.csv").write_text("the user's own table\n")
    out.mkdir()
    (out / "sweep_plan.json").write_text("{}")
    (out / "chunks").symlink_to(away)
    runfolder.run_folder(out, "sweep-alpha", resume=True)
    try:
        with pytest.raises(InputError, match="resolves outside the run folder"):
            runfolder.claim(out / "chunks" / "S1.csv")
        with pytest.raises(InputError, match="resolves outside the run folder"):
            runfolder.write_text(out / "chunks" / "S1.json", "{}")
    finally:
        runfolder.close_runs()
    assert (away / "S1.csv").read_text() == "the user's own table\n" and not (away / "S1.json").exists()


def test_H1_a_symlink_planted_at_a_files_name_is_not_replaced(tmp_path):
    out, away = tmp_path / "run", victim(tmp_path)
    earlier_run(out)
    (out / "measurements_S1.png").unlink()
    (out / "measurements_S1.png").symlink_to(away / "thesis.tex")
    result = invoke(*SIM, "--fault", "S1", "--out", out, "--force")
    assert_error(result, 2, "measurements_S1.png is a symbolic link", "will not write through or over it")
    assert (away / "thesis.tex").read_text() == "\\chapter{years of work}\n"
    with pytest.raises(InputError, match="is a symbolic link"):   # outside a run folder too
        runfolder.write_text(out / "measurements_S1.png", "x")


# ====================================================================== M9: a forged manifest

@pytest.mark.parametrize("form", ["names", "wrong-hashes"])
def test_M9_force_ignores_a_forged_manifest(tmp_path, monkeypatch, form):
    project = {"README.md": "# my project\n", "analysis.py": "print('mine')\n", "data.csv": "a,b\n1,2\n"}
    for name, text in project.items():
        (tmp_path / name).write_text(text)
    files = list(project) if form == "names" else [{"path": n, "size": 3, "sha256": sha(b"abc")} for n in project]
    (tmp_path / "manifest.json").write_text(json.dumps({"pumpdiag": "0.1.0", "files": files}))
    monkeypatch.chdir(tmp_path)
    result = invoke(*SIM, "--fault", "S1", "--out", ".", "--force")
    assert_error(result, 2, "manifest.json there does not prove that a pumpdiag run wrote the files it lists")
    assert {n: (tmp_path / n).read_text() for n in project} == project


def test_M9_force_deletes_only_what_still_matches_its_recorded_hash(tmp_path):
    out = tmp_path / "run"
    earlier_run(out)
    edited = out / "measurements_S1.png"
    edited.write_bytes(b"the user edited this figure")
    result = invoke(*SIM, "--fault", "S2", "--out", out, "--force")
    assert result.exit_code == 0, result.output
    assert "measurements_S1.png (changed since a pumpdiag run wrote it)" in result.stderr
    assert edited.read_bytes() == b"the user edited this figure"
    assert "measurements_S1.png" not in manifest_paths(out) and "measurements_S2.png" in manifest_paths(out)


# ====================================================================== M5: the lock

@pytest.mark.parametrize("how", ["fifo", "symlink-to-fifo"])
def test_M5_a_fifo_lock_is_refused_at_once(tmp_path, how):
    out = tmp_path / "run"
    out.mkdir()
    fifo = out / runfolder.LOCK_FILE if how == "fifo" else tmp_path / "fifo"
    os.mkfifo(fifo)
    if how != "fifo":
        (out / runfolder.LOCK_FILE).symlink_to(fifo)
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "pumpdiag_cli", *map(str, SIM), "--fault", "S1", "--out", str(out)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("error: ") and runfolder.LOCK_FILE in proc.stderr
    assert ("FIFO" in proc.stderr) if how == "fifo" else ("symbolic link" in proc.stderr)
    assert time.monotonic() - started < 60


# ====================================================================== M8: figure children

SLOW_FIGURES = textwrap.dedent("""
    import sys, time
    from matplotlib.figure import Figure
    original = Figure.savefig
    def slow(self, *args, **kwargs):
        time.sleep(2.5)
        return original(self, *args, **kwargs)
    Figure.savefig = slow
    from pumpdiag_cli.cli.app import main
    sys.argv = ["pumpdiag", *sys.argv[1:]]
    main()
""")


def _wait_until_the_group_is_gone(group: int, seconds: float = 60) -> None:
    """Until no live process is left in the run's process group (its forked figure children
    included, orphaned or not): polled in /proc, or without /proc a wait longer than a figure
    child takes."""
    if not Path("/proc/self/stat").exists():
        time.sleep(4)
        return
    deadline = time.monotonic() + seconds
    while True:
        alive = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                state, _, pgrp = stat.read_text().rsplit(")", 1)[1].split()[:3]
            except (OSError, ValueError):
                continue                  # gone while we looked
            if int(pgrp) == group and state != "Z":
                alive.append(stat.parent.name)
        if not alive:
            return
        assert time.monotonic() < deadline, f"processes {alive} of the run are still running"
        time.sleep(0.05)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_M8_an_interrupted_runs_figures_never_appear_unlisted(tmp_path, sig):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", SLOW_FIGURES, *map(str, SIM), "--fault", "all", "--out", str(out)],
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 60
    while not (out / "measurements.csv").exists() and time.monotonic() < deadline:   # figures are drawing
        time.sleep(0.05)
    time.sleep(1.0)
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    _wait_until_the_group_is_gone(proc.pid)   # every figure child ended: nothing left can write
    listed = {}
    for line in (out / runfolder.INCOMPLETE_FILE).read_text().splitlines()[1:]:
        digest, size, path = line.split(" ", 2)
        listed[path] = (int(size), digest)
    there = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    stale = {p for p in there if runfolder.TMP_NAME.match(Path(p).name)}
    if sig == signal.SIGTERM:       # the run stopped its figure processes and removed their temporary files
        assert not stale, stale
    there -= stale                  # after SIGKILL: a killed child's temporary file, which the next run removes
    for path in there - {runfolder.INCOMPLETE_FILE, "run.log", runfolder.LOCK_FILE}:
        data = (out / path).read_bytes()
        assert listed.get(path) == (len(data), sha(data)), f"{path} is in the folder but INCOMPLETE does not list it"
    result = invoke(*SIM, "--fault", "S1", "--out", out, "--force")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir() if p.name != "run.log") == manifest_paths(out)


# ====================================================================== M14: --json

def test_M14_json_prints_only_a_summary_this_run_wrote(tmp_path):
    out = tmp_path / "run"
    earlier_run(out)
    (out / "summary.json").write_text(json.dumps({"planted": True, "verdict": "healthy"}))
    result = invoke(*SIM, "--fault", "S2", "--out", out, "--force", "--json")
    assert result.exit_code == 0, result.output
    printed = json.loads(result.stdout)
    assert "planted" not in printed and printed["out"] == str(out) and printed["command"] == "simulate"


# ====================================================================== H2, M17, M2, M11: the cache

@pytest.fixture(scope="module")
def good_model(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("model")
    result = invoke("train-svm", *FAST, "--out", out)
    assert result.exit_code == 0, result.output
    return out / "svm.skops"


def states_of(config) -> dict[str, list[str]]:
    from pumpdiag_cli.experiments.pipeline import model_sets_needed

    return {s.key: list(s.states) for s in model_sets_needed(config)}


def posterior_arrays(path: Path) -> dict:
    from pumpdiag_cli.diagnosis.svm import posterior_model

    return {k: posterior_model(v["model"]) for k, v in modelfiles.load_models(path, FAST_CONFIG).items()}


def swapped(model):
    """S0 and S1 swapped: the columns of a healthy run's posterior would name S1."""
    return model._replace(classes=np.array([1, 0, *range(2, len(model.classes))]))


@pytest.fixture
def own_cache(tmp_path, monkeypatch) -> Path:
    where = tmp_path / "cache"
    monkeypatch.setenv("PUMPDIAG_CACHE_DIR", str(where))
    with contextlib.suppress(ImportError):
        from pumpdiag_cli.io import filecheck

        filecheck._NOTICED.clear()   # each test's warnings are said again
    return where


def test_H2_the_cache_folder_is_created_private(own_cache, good_model):
    states = states_of(FAST_CONFIG)
    model_cache.store_arrays(FAST_CONFIG, states, posterior_arrays(good_model))
    assert (own_cache.stat().st_mode & 0o777) == 0o700
    assert model_cache.find(FAST_CONFIG, states, files=()) is not None


@pytest.mark.parametrize("how", ["folder-writable-by-others", "folder-of-another-user", "folder-symlink",
                                 "entry-writable-by-others", "entry-of-another-user", "entry-symlink"])
def test_H2_an_entry_planted_by_another_user_is_never_used(own_cache, good_model, how, tmp_path):
    states = states_of(FAST_CONFIG)
    model_cache.store_arrays(FAST_CONFIG, states, posterior_arrays(good_model))
    entry = model_cache._trained_folder(FAST_CONFIG, states)
    assert model_cache.find(FAST_CONFIG, states, files=()) is not None
    if how == "folder-writable-by-others":
        os.chmod(own_cache, 0o777)
    elif how == "entry-writable-by-others":
        os.chmod(entry, 0o777)
    elif how.endswith("another-user"):
        if os.geteuid() != 0:
            pytest.skip("giving a file to another user needs root")
        os.chown(own_cache if how.startswith("folder") else entry, 65534, 65534)
    else:
        moved = tmp_path / "elsewhere"
        os.replace(own_cache if how.startswith("folder") else entry, moved)
        (own_cache if how.startswith("folder") else entry).symlink_to(moved)
    from pumpdiag_cli.io import filecheck

    seen: list[str] = []
    filecheck.NOTICE.append(seen.append)
    try:
        assert model_cache.find(FAST_CONFIG, states, files=()) is None
        assert model_cache.find(FAST_CONFIG, states, files=()) is None
    finally:
        filecheck.NOTICE.remove(seen.append)
    assert len(seen) == 1 and "trained-SVM cache" in seen[0], seen                # said once
    assert ("not used" if how.startswith("folder") else "ignored") in seen[0]


def test_H2_M17_entries_are_checked_as_strictly_as_model_files(own_cache, good_model):
    states = states_of(FAST_CONFIG)
    planted = {k: swapped(m) for k, m in posterior_arrays(good_model).items()}
    model_cache._trusted_root()
    model_cache._write(model_cache._trained_folder(FAST_CONFIG, states), {}, planted)
    assert model_cache.find(FAST_CONFIG, states, files=()) is None


def test_H2_M17_a_planted_file_entry_does_not_skip_the_model_files_checks(tmp_path, own_cache, good_model):
    import skops.io as sio

    sets = modelfiles.load_models(good_model, FAST_CONFIG)
    calibrated = sets["S0"]["model"].named_steps["svm"]
    calibrated.classes_ = np.array([1, 0, 2, 3, 4])
    bad = tmp_path / "swapped.skops"
    sio.dump({"format": modelfiles.MODEL_FORMAT, "format_version": modelfiles.MODEL_FORMAT_VERSION,
              "fingerprint": modelfiles.config_fingerprint(FAST_CONFIG), "sets": sets}, bad)
    states = states_of(FAST_CONFIG)
    entry = own_cache / f"file-{model_cache._file_key(bad, FAST_CONFIG, states)}"
    model_cache._trusted_root()
    model_cache._write(entry, {}, posterior_arrays(good_model))   # good arrays under the bad file's key...
    os.chmod(entry, 0o777)                                         # ...planted by someone else
    result = invoke("diagnose", "--model", bad, *FAST, "--out", tmp_path / "out")
    assert_error(result, 2, str(bad), "its classes [1, 0, 2, 3, 4] are not 0…4 in order")


@pytest.mark.parametrize("damage", ["truncated", "empty", "bit-flipped", "not-a-zip"])
def test_M2_a_damaged_entry_is_ignored_and_trained_over(own_cache, good_model, tmp_path, damage):
    states = states_of(FAST_CONFIG)
    model_cache.store_arrays(FAST_CONFIG, states, posterior_arrays(good_model))
    npz = model_cache._trained_folder(FAST_CONFIG, states) / "posterior.npz"
    data = npz.read_bytes()
    damaged = {"truncated": data[: len(data) // 2], "empty": b"",
               "bit-flipped": data[:200] + bytes([data[200] ^ 0xFF]) + data[201:],
               "not-a-zip": b"PK\x03\x04" + os.urandom(64)}[damage]
    npz.write_bytes(damaged)
    assert model_cache.find(FAST_CONFIG, states, files=()) is None
    assert model_cache.find(FAST_CONFIG, states) is None
    result = invoke("train-svm", *FAST, "--out", tmp_path / "out")   # trains and stores over it
    assert result.exit_code == 0, result.output
    assert model_cache.find(FAST_CONFIG, states) is not None


def test_M11_an_entry_replaced_or_evicted_after_it_was_found_is_still_copied_whole(own_cache, tmp_path):
    states = states_of(FAST_CONFIG)
    result = invoke("train-svm", *FAST, "--out", tmp_path / "first")
    assert result.exit_code == 0, result.output
    found = model_cache.find(FAST_CONFIG, states)
    assert found is not None
    import shutil

    shutil.rmtree(found.folder)       # another process storing the same entry, or evicting it
    out = tmp_path / "second"
    runfolder.run_folder(out, "train-svm")
    try:
        found.copy_into(out)
    finally:
        runfolder.close_runs()
    for name in model_cache.FILES:
        assert (out / name).read_bytes() == (tmp_path / "first" / name).read_bytes()


# ====================================================================== L3, L5, L10, M10

def test_L3_force_never_appends_to_the_users_own_run_log(tmp_path):
    out = tmp_path / "run"
    earlier_run(out)
    (out / "run.log").write_text("my lab notebook\n")
    result = invoke(*SIM, "--fault", "S2", "--out", out, "--force")
    assert_error(result, 2, "run.log there was not written by a pumpdiag run")
    assert (out / "run.log").read_text() == "my lab notebook\n"


def test_L3_a_refusal_after_the_work_leaves_only_what_a_force_rerun_cleans(tmp_path):
    out = tmp_path / "run"
    earlier_run(out)
    mine = out / "measurements_S2.png"        # the user's own file, at a name the next run writes late
    mine.write_bytes(b"my own picture")
    result = invoke(*SIM, "--fault", "S2", "--out", out, "--force")
    assert_error(result, 2, "measurements_S2.png exists and was not written by a pumpdiag run")
    assert mine.read_bytes() == b"my own picture"
    marker = (out / runfolder.INCOMPLETE_FILE).read_text().splitlines()
    listed = {line.split(" ", 2)[2]: line.split(" ", 2)[0] for line in marker[1:]}
    for p in out.iterdir():
        if p.name not in (runfolder.INCOMPLETE_FILE, "run.log", "measurements_S2.png"):
            assert listed.get(p.name) == sha(p.read_bytes()), f"{p.name} left behind unlisted"
    run_id = marker[0].split("(run ", 1)[1][:16]
    assert f"(run {run_id})" in (out / "run.log").read_text().splitlines()[0]
    mine.unlink()
    result = invoke(*SIM, "--fault", "S2", "--out", out, "--force")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir() if p.name != "run.log") == manifest_paths(out)


def test_L5_sighup_is_handled_like_sigterm(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    run = os.getpid()

    def hung_up(self, *args, **kwargs):
        os.kill(run, signal.SIGHUP)
        time.sleep(30)

    monkeypatch.setattr(Figure, "savefig", hung_up)
    out = tmp_path / "run"
    result = invoke(*SIM, "--fault", "S1", "--out", out)
    assert result.exit_code == 129 and "terminated (SIGHUP)" in result.stderr
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")] and not (out / runfolder.LOCK_FILE).exists()
    assert signal.getsignal(signal.SIGHUP) is signal.SIG_DFL


def test_L10_an_option_as_out_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = invoke(*SIM, "--fault", "S1", "--out", "--help")
    assert result.exit_code == 2
    assert "looks like an option, not a folder name" in " ".join(result.output.replace("│", " ").split())
    assert not (tmp_path / "--help").exists()


def test_M10_out_below_a_symlink_loop_is_exit_2(tmp_path):
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    result = invoke(*SIM, "--fault", "S1", "--out", tmp_path / "loop" / "run")
    assert_error(result, 2, "a symbolic-link loop", "choose another --out")
