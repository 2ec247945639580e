"""sweep-alpha: the same bytes at any worker count and on Dask, α_p = 1 is the MM of
diagnose, and a killed sweep resumes to the same file."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from helpers import manifest_paths
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app

runner = CliRunner()
FAST = ["--set", "svm.train_steps_per_state=100", "--set", "sweep.chunk_seeds=3"]
SWEEP = ["sweep-alpha", *FAST, "--seeds", "6", "--alphas", "0.95,0.975,1"]


def sweep(out, *extra):
    result = runner.invoke(app, [*SWEEP, "--out", str(out), *map(str, extra)])
    assert result.exit_code == 0, result.output
    return (out / "sweep.csv").read_bytes()


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return out, sweep(out, "--jobs", "1")


def test_sweep_stays_quiet_without_a_terminal(tmp_path):
    result = runner.invoke(app, [*SWEEP, "--fault", "S1", "--out", str(tmp_path)])
    assert result.exit_code == 0
    assert "━" not in result.output and "%" not in result.output     # no progress bar
    assert "wrote" in result.output


def test_sweep_writes_rows_summary_and_figures(serial):
    out, data = serial
    frame = pd.read_csv(out / "sweep.csv")
    assert len(frame) == 4 * 3 * 6                        # faults × α_p × seeds
    assert list(frame.columns) == ["scenario", "alpha_p", "seed", "eps_d", "eps_i",
                                   "false_alarm_steps", "wrong_isolation_steps"]
    summary = pd.read_csv(out / "sweep_summary.csv")
    assert len(summary) == 12 and {"eps_d_median", "eps_d_lo", "eps_d_hi", "eps_i_never"} <= set(summary.columns)
    assert "| S1 | 1 |" in (out / "sweep_summary.md").read_text()
    for stem in ("sweep_eps", "sweep_tradeoff"):
        assert (out / f"{stem}.png").stat().st_size > 10_000 and not (out / f"{stem}.pdf").exists()


def test_sweep_summary_is_the_same_read_in_blocks_of_any_size(serial):
    from pumpdiag_cli.commands.sweep_alpha import summarise_sweep

    out, _ = serial
    faults = ["S1", "S2", "S3", "S4"]
    whole = summarise_sweep(out / "sweep.csv", faults)          # every α_p of a fault at once
    pd.testing.assert_frame_equal(summarise_sweep(out / "sweep.csv", faults, block_rows=5), whole)  # one at a time
    written = pd.read_csv(out / "sweep_summary.csv")
    assert list(written.columns) == list(whole.columns) and len(written) == len(whole) == 12
    assert (written["eps_d_never"] == whole["eps_d_never"]).all()


def test_sweep_summary_agrees_with_a_groupby_of_the_rows(serial):
    """Each fault × α_p row of the summary against pandas' own grouping of sweep.csv: the
    median and 90 % interval of the seeds that reached it, the never count, the means."""
    from pumpdiag_cli.commands.sweep_alpha import summarise_sweep

    out, _ = serial
    rows = pd.read_csv(out / "sweep.csv")
    for block_rows in (200_000, 7):   # whole, and blocks that end inside a fault × α_p's run
        summary = summarise_sweep(out / "sweep.csv", ["S1", "S2", "S3", "S4"], block_rows=block_rows)
        assert list(summary["scenario"]) == [f for f in ("S1", "S2", "S3", "S4") for _ in range(3)]
        for r in summary.itertuples():
            group = rows[(rows["scenario"] == r.scenario) & (rows["alpha_p"] == r.alpha_p)]
            assert r.seeds == len(group) == 6
            for col in ("eps_d", "eps_i"):
                v = group[col].to_numpy()
                reached = v[~np.isnan(v)]
                expected = (np.median(reached), np.quantile(reached, 0.05), np.quantile(reached, 0.95)) \
                    if len(reached) else (np.nan,) * 3
                np.testing.assert_allclose([getattr(r, f"{col}_median"), getattr(r, f"{col}_lo"),
                                            getattr(r, f"{col}_hi")], expected, rtol=0, atol=1e-12)
                assert getattr(r, f"{col}_never") == len(v) - len(reached)
            assert r.false_alarm_steps_mean == pytest.approx(group["false_alarm_steps"].mean(), abs=1e-12)
            assert r.wrong_isolation_steps_mean == pytest.approx(group["wrong_isolation_steps"].mean(), abs=1e-12)


def test_sweep_is_identical_with_two_jobs(serial, tmp_path):

    assert sweep(tmp_path, "--jobs", "2") == serial[1]
    # with two jobs the second figure is drawn in a second process: the same picture, a file of the run
    listed = manifest_paths(tmp_path)
    for name in ("sweep_eps.png", "sweep_tradeoff.png", "sweep_summary.csv"):
        assert (tmp_path / name).read_bytes() == (serial[0] / name).read_bytes(), name
        assert any(name in str(entry) for entry in listed), name
    assert not list(tmp_path.glob("*.tmp*")) and not (tmp_path / "INCOMPLETE").exists()


#: What the figure scripts below start with.
_FIGURE_PRELUDE = ("import matplotlib.pyplot as plt\n"
                   "from pathlib import Path\n"
                   "from pumpdiag_cli.io import figurefiles\n"
                   "from pumpdiag_cli.errors import PumpdiagError\n"
                   "def line_figure(k):\n"
                   "    f, ax = plt.subplots()\n"
                   "    ax.plot([0, 1, 2], [k, 0, k * k])\n"
                   "    ax.set_title(f'figure {k}')\n"
                   "    return f\n")


def _reported(statement):
    """Script lines running ``statement`` and printing the PumpdiagError it raises as 'error: …'."""
    return f"try:\n    {statement}\nexcept PumpdiagError as exc:\n    print('error:', exc)\n"


def _fresh_python(script, tmp_path):
    """Run ``script`` in a fresh interpreter (one thread: the forked paths run there,
    whatever threads earlier tests left in this process)."""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=180,
                          cwd=tmp_path, env={**os.environ, "MPLBACKEND": "Agg"})
    return done


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="figures are drawn in forked processes on Linux")
def test_a_figure_that_fails_in_its_own_process_is_an_error_that_names_it(tmp_path):
    script = _FIGURE_PRELUDE + (
        "def good():\n"
        "    return line_figure(1)\n"
        "def bad():\n"
        "    raise ValueError('no data to draw')\n"
        + _reported("figurefiles.save_figures(Path('.'), [(good, 'sweep_eps'), (bad, 'sweep_tradeoff')], parallel=True)"))
    done = _fresh_python(script, tmp_path)
    assert done.returncode == 0, done.stderr
    assert "error: drawing the figure sweep_tradeoff failed: ValueError: no data to draw" in done.stdout
    assert (tmp_path / "sweep_eps.png").is_file()               # the other figure is whole
    assert not list(tmp_path.glob("sweep_tradeoff*")) and not list(tmp_path.glob("*.tmp*"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="figures are drawn in forked processes on Linux")
def test_figures_saved_in_the_background_are_the_bytes_saved_in_place_and_a_failure_names_its_figure(tmp_path):
    """figurefiles.figures_in_background (reproduce, diagnose): the files equal those saved in this
    process; a figure that fails is an error naming it, and no temporary file is left."""
    script = _FIGURE_PRELUDE + (
        "both = figurefiles.figure_formats(('png', 'pdf'))\n"   # both formats, from one layout
        "both.__enter__()\n"
        "def save(folder):\n"
        "    for k in range(4):\n"
        "        f = line_figure(k)\n"
        "        figurefiles.save_figure(f, Path(folder), f'f{k}')\n"
        "        plt.close(f)\n"
        "save('here')\n"
        "with figurefiles.figures_in_background():\n"
        "    save('background')\n"
        "real = figurefiles._save_figure_now\n"
        "def broken(fig, folder, stem):\n"
        "    if stem == 'f1':\n"
        "        raise ValueError('no data to draw')\n"
        "    return real(fig, folder, stem)\n"
        "figurefiles._save_figure_now = broken\n"
        + _reported("with figurefiles.figures_in_background():\n        save('broken')"))
    done = _fresh_python(script, tmp_path)
    assert done.returncode == 0, done.stderr
    for k in range(4):
        for ext in ("png", "pdf"):
            assert (tmp_path / "background" / f"f{k}.{ext}").stat().st_size > 1000
        assert (tmp_path / "background" / f"f{k}.png").read_bytes() == (tmp_path / "here" / f"f{k}.png").read_bytes()
    assert "error: drawing the figure f1 failed: ValueError: no data to draw" in done.stdout
    assert (tmp_path / "broken" / "f0.png").read_bytes() == (tmp_path / "here" / "f0.png").read_bytes()
    assert not list((tmp_path / "broken").glob("f1*")) and not list(tmp_path.rglob("*.tmp"))


def test_sweep_is_identical_on_a_dask_cluster(serial, tmp_path):
    """In a fresh interpreter: Dask's threads outlive its client, and a process with other
    threads forks no figure process (the figure tests' paths)."""
    pytest.importorskip("distributed")
    script = ("import distributed\nfrom pumpdiag_cli.cli.app import app\n"
              "if __name__ == '__main__':\n"
              "    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,\n"
              "                                  dashboard_address=None) as cluster:\n"
              f"        args = {[*SWEEP, '--out', str(tmp_path / 'dask'), '--backend', 'dask']!r}\n"
              "        try:\n            app([*args, '--scheduler', cluster.scheduler_address])\n"
              "        except SystemExit as exc:\n            assert not exc.code, exc.code\n")
    (tmp_path / "run_dask.py").write_text(script)
    done = subprocess.run([sys.executable, str(tmp_path / "run_dask.py")], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "dask" / "sweep.csv").read_bytes() == serial[1]


def test_alpha_one_rows_are_the_mm_rows_of_diagnose(serial, tmp_path):
    out, _ = serial
    result = runner.invoke(app, ["diagnose", *FAST, "--set", "monte_carlo.seeds=6", "--no-figures",
                                 "--model", str(out / "svm.skops"), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    mm = pd.read_csv(tmp_path / "metrics.csv").query("method == 'MM'")
    swept = pd.read_csv(out / "sweep.csv").query("alpha_p == 1.0")
    cols = ["scenario", "seed", "eps_d", "eps_i", "false_alarm_steps", "wrong_isolation_steps"]
    left = mm[cols].sort_values(["scenario", "seed"]).reset_index(drop=True)
    right = swept[cols].sort_values(["scenario", "seed"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(left, right, check_exact=True)


def test_killed_sweep_resumes_to_the_same_bytes(tmp_path):
    args = ["sweep-alpha", "--set", "svm.train_steps_per_state=100", "--set", "sweep.chunk_seeds=2",
            "--fault", "S2", "--seeds", "60", "--alphas", "0.95,1"]   # 30 chunks: not all done within the kill
    whole = tmp_path / "whole"
    assert runner.invoke(app, [*args, "--out", str(whole)]).exit_code == 0
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "pumpdiag_cli.cli.app", *args, "--out", str(killed)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    chunks = killed / "chunks"
    while time.monotonic() < deadline and proc.poll() is None:
        if chunks.exists() and len(list(chunks.glob("*.json"))) >= 2:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the sweep finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list(chunks.glob("*.json")))      # a chunk is finished once its record is written
    assert 2 <= done < 30 and not (killed / "sweep.csv").exists()
    # --resume needs no flag repeated: the settings come from the folder's plan
    result = runner.invoke(app, ["sweep-alpha", "--out", str(killed), "--resume"])
    assert result.exit_code == 0, result.output
    assert f"({done} already done)" in result.output
    assert (killed / "sweep.csv").read_bytes() == (whole / "sweep.csv").read_bytes()
    assert not chunks.exists()                    # merged and removed after success


def test_resume_refuses_a_flag_that_conflicts_with_the_plan_and_names_it(tmp_path):
    out = tmp_path / "s"
    args = ["sweep-alpha", *FAST, "--fault", "S1", "--seeds", "3", "--alphas", "0.95,1", "--out", str(out)]
    assert runner.invoke(app, args).exit_code == 0
    result = runner.invoke(app, ["sweep-alpha", "--alphas", "0.9,1", "--out", str(out), "--resume"])
    assert result.exit_code == 2
    assert "--alphas [0.9, 1.0] conflicts" in result.output and "alphas = [0.95, 1.0]" in result.output
    result = runner.invoke(app, ["sweep-alpha", "--seeds", "4", "--out", str(out), "--resume"])
    assert result.exit_code == 2 and "--seeds 4 conflicts" in result.output and "seeds = 3" in result.output
    result = runner.invoke(app, ["sweep-alpha", "--set", "noise.relative_sigma=0.02", "--out", str(out), "--resume"])
    assert result.exit_code == 2 and "noise.relative_sigma" in result.output
    # the same values given again are no conflict
    result = runner.invoke(app, ["sweep-alpha", *FAST, "--seeds", "3", "--fault", "S1", "--out", str(out), "--resume"])
    assert result.exit_code == 0, result.output


def test_resume_reruns_damaged_or_foreign_chunks_and_keeps_the_result(tmp_path):
    out = tmp_path / "s"
    args = ["sweep-alpha", *FAST, "--fault", "S3", "--seeds", "9", "--alphas", "0.95,1", "--out", str(out)]
    assert runner.invoke(app, [*args, "--keep-chunks"]).exit_code == 0
    good = (out / "sweep.csv").read_bytes()
    files = sorted((out / "chunks").glob("*.csv"))
    assert len(files) == 3 and len(list((out / "chunks").glob("*.json"))) == 3      # kept on request
    text = files[0].read_text()
    files[0].write_text(text[: len(text) // 2])                         # truncated
    lines = files[1].read_text().splitlines(keepends=True)
    files[1].write_text("".join([lines[0], lines[1], *lines[1:]]))      # a duplicated row
    lines = files[2].read_text().splitlines(keepends=True)
    files[2].write_text("".join([lines[0], *reversed(lines[1:])]))      # rows reordered
    result = runner.invoke(app, ["sweep-alpha", "--out", str(out), "--resume", "--keep-chunks"])
    assert result.exit_code == 0, result.output
    assert result.output.count("running it again") == 3 and "(0 already done)" not in result.output
    assert (out / "sweep.csv").read_bytes() == good


def test_unreachable_dask_scheduler_is_refused_before_anything_is_written(tmp_path):
    pytest.importorskip("distributed")
    out = tmp_path / "run"
    script = ("from pumpdiag_cli.cli.app import app\nfrom pumpdiag_cli.sweeps import backends\n"
              "backends.DASK_TIMEOUT = '0.5s'\n"   # in a fresh interpreter, as the test above
              f"app(['sweep-alpha', '--backend', 'dask', '--scheduler', 'tcp://127.0.0.1:9', '--out', {str(out)!r}])\n")
    done = _fresh_python(script, tmp_path)
    assert done.returncode == 2, done.stderr
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in done.stderr
    assert not out.exists()


def test_progress_off_a_terminal_is_a_plain_line_with_rate_and_eta():
    from pumpdiag_cli.sweeps.engine import Progress

    lines = []
    progress = Progress(4, "sweep-alpha", lines.append, every=0.0)
    for _ in range(4):
        progress.advance()
    progress.close()
    assert lines and lines[0].startswith("sweep-alpha: 1/4 chunks, ") and "chunks/s, ETA" in lines[0]
    assert len(lines) == 3                       # not after the last chunk: the run says it is done


def test_jobs_are_capped_at_the_cpus_and_minus_one_means_all():
    from pumpdiag_cli.sweeps.backends import resolve_jobs

    cpus = os.cpu_count()
    assert resolve_jobs(-1) == cpus and resolve_jobs(10_000) == cpus and resolve_jobs(1) == 1


@pytest.mark.parametrize("alphas", ["1.5", "0.9:0.8:0.01", "abc", "0.9:1.0:0"])
def test_bad_alpha_grid_exits_2(tmp_path, alphas):
    result = runner.invoke(app, ["sweep-alpha", "--alphas", alphas, "--out", str(tmp_path)])
    assert result.exit_code == 2 and "--alphas" in result.output and "Traceback" not in result.output


def test_sweep_with_a_bad_model_file_exits_2_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.skops"
    bad.write_bytes(b"not a zip")
    out = tmp_path / "run"
    result = runner.invoke(app, ["sweep-alpha", "--model", str(bad), "--out", str(out)])
    assert result.exit_code == 2 and "not a skops model file" in result.output
    assert not out.exists()
    # with two jobs the workers and the process for the summary and figures are started
    # first: the refusal stops them all and still writes nothing
    before = set(_children(os.getpid())) if os.path.isdir("/proc") else set()
    result = runner.invoke(app, ["sweep-alpha", "--model", str(bad), "--jobs", "2", "--out", str(out)])
    assert result.exit_code == 2 and "not a skops model file" in result.output
    assert not out.exists()
    if os.path.isdir("/proc"):   # none of them is left running (loky's, where it is used, end a moment later)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not _stray(before):
            time.sleep(0.1)
        assert _stray(before)


def _stray(before):
    """Whether every child of this process but those in ``before`` (and a resource
    tracker, which lives as long as the process) has ended."""
    def tracker(pid):
        try:
            return "resource_tracker" in open(f"/proc/{pid}/cmdline").read()
        except OSError:
            return False
    return all(pid in before or tracker(pid) for pid in _children(os.getpid()))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the outputs process is forked on Linux")
def test_a_failure_in_the_sweeps_outputs_process_is_an_error_and_no_manifest(tmp_path):
    args = [*SWEEP, "--fault", "S1", "--jobs", "2", "--out", "run"]
    script = (
        "from pumpdiag_cli.commands import sweep_alpha\n"
        "def broken(*args, **kwargs):\n"
        "    raise OSError('disk full')\n"
        "sweep_alpha.write_outputs = broken   # the forked process inherits it\n"
        "from pumpdiag_cli.cli.app import app\n"
        f"app({args!r})\n")
    done = _fresh_python(script, tmp_path)
    out = tmp_path / "run"
    assert done.returncode == 1, done.stderr
    assert "error: the sweep's summary and figures failed: OSError: disk full" in done.stderr
    assert "Traceback" not in done.stderr
    assert (out / "sweep.csv").is_file() and not (out / "manifest.json").exists() and (out / "INCOMPLETE").exists()


def _children(pid):
    """The processes whose parent is ``pid`` (a sweep's workers: forked, or loky's)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(stat[1]) == pid and stat[0] != "Z":
                found.append(int(entry))
    return found


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc")
def test_workers_of_a_killed_sweep_exit_instead_of_lingering(tmp_path):
    cmd = [sys.executable, "-m", "pumpdiag_cli.cli.app", "sweep-alpha", "--set", "svm.train_steps_per_state=100",
           "--set", "sweep.chunk_seeds=20", "--fault", "S1", "--seeds", "2000", "--alphas", "0.95,1",
           "--jobs", "2", "--out", str(tmp_path / "run")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    workers = []
    chunk_dir = tmp_path / "run" / "chunks"
    while time.monotonic() < deadline and proc.poll() is None and not (
            len(workers) >= 2 and chunk_dir.is_dir() and any(chunk_dir.glob("*.json"))):
        workers = _children(proc.pid)   # kill once both workers are busy with chunks
        time.sleep(0.1)
    assert len(workers) >= 2, "the sweep's workers never started"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(os.path.exists(f"/proc/{w}") for w in workers):
        time.sleep(0.2)
    alive = [w for w in workers if os.path.exists(f"/proc/{w}")
             and open(f"/proc/{w}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"]
    assert not alive, f"workers {alive} outlived their killed sweep"


def test_chunk_formatter_writes_the_bytes_of_pandas_to_csv():
    import numpy as np

    from pumpdiag_cli.io.tablefiles import csv_text

    rng = np.random.default_rng(5)
    floats = np.concatenate([[np.nan, -0.0, 0.0, 1e-300, np.inf, -np.inf, 1e16, 2.5, 1 / 3], rng.normal(size=91)])
    columns = {"scenario": "S1", "alpha_p": np.repeat([0.9, 0.905, 1.0], 34)[:100], "seed": np.arange(100) - 7,
               "eps_d": floats, "eps_i": np.where(rng.random(100) < 0.3, np.nan, rng.random(100) * 40),
               "false_alarm_steps": rng.integers(0, 9, 100), "flag": rng.random(100) < 0.5}
    frame = pd.DataFrame(columns)
    expected = frame.to_csv(index=False, float_format="%.10g", lineterminator="\n")
    assert csv_text(columns) == (expected, list(columns), 100)
    assert csv_text(frame)[0] == expected
    quoted = frame.assign(method=["SVM-MM, α_p = 0.98"] * 100)   # a field csv must quote
    assert csv_text(quoted)[0] == quoted.to_csv(index=False, float_format="%.10g", lineterminator="\n")


def test_sweep_workers_import_neither_scikit_learn_nor_pandas_nor_matplotlib(tmp_path):
    import pickle

    from pumpdiag_cli.config import load_config
    from pumpdiag_cli.diagnosis import svm
    from pumpdiag_cli.experiments.pipeline import single_model_set, train_svm

    config = load_config(None, ["svm.train_steps_per_state=100"])
    fitted, _ = train_svm(config, single_model_set(config))
    shared = tmp_path / "shared.pkl"
    shared.write_bytes(pickle.dumps((config, svm.posterior_model(fitted), (0.95, 1.0))))
    script = (
        "import pickle, sys\n"
        "from pathlib import Path\n"
        "from pumpdiag_cli.sweeps import backends, chunkfiles\n"
        "from pumpdiag_cli.commands.sweep_alpha import alpha_worker\n"
        f"shared = pickle.loads(Path({str(shared)!r}).read_bytes())\n"
        f"_, record = backends.run_task(alpha_worker, shared, chunkfiles.Task('S1', (0, 1)), 0, {str(tmp_path)!r})\n"
        "print(record['rows'], sorted(m for m in ('sklearn', 'pandas', 'matplotlib', 'skops') if m in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["4", "[]"]                       # 2 seeds × 2 α_p rows, nothing heavy
    assert (tmp_path / "S1-0000000-0000001.csv").read_text().count("\n") == 5


def test_a_sweep_of_a_config_trained_before_reuses_its_svm(tmp_path, monkeypatch):
    """The trained-SVM cache: a hit trains nothing and gives the same files; another
    config, a damaged entry or PUMPDIAG_CACHE=0 trains again."""
    from pumpdiag_cli.experiments import pipeline as experiment

    monkeypatch.setenv("PUMPDIAG_CACHE_DIR", str(tmp_path / "cache"))
    trained = []
    real = experiment.train_svm
    monkeypatch.setattr(experiment, "train_svm", lambda *a, **k: trained.append(1) or real(*a, **k))

    def run(name, *extra):
        result = runner.invoke(app, [*SWEEP, "--fault", "S1", "--out", str(tmp_path / name), *extra])
        assert result.exit_code == 0, result.output
        return result.output, (tmp_path / name / "sweep.csv").read_bytes(), (tmp_path / name / "svm.skops").read_bytes()

    first = run("a")
    assert len(trained) == 1
    output, *files = run("b", "-v")
    assert len(trained) == 1 and "from the cache" in output
    assert files == list(first[1:])                                   # same sweep, same model file
    assert (tmp_path / "b" / "svm_report.md").read_text() == (tmp_path / "a" / "svm_report.md").read_text()
    run("c", "--set", "svm.C=20")                                     # another config: trained
    assert len(trained) == 2
    entries = [p for p in (tmp_path / "cache").iterdir() if p.is_dir()]   # not the cache's .lock
    (entry,) = [p for p in entries if (p / "svm.skops").read_bytes() == first[2]]
    (entry / "posterior.npz").write_bytes(b"not an npz")
    assert run("d")[1] == first[1] and len(trained) == 3              # damaged: trained again, same sweep
    monkeypatch.setenv("PUMPDIAG_CACHE", "0")
    run("e")
    assert len(trained) == 4


def test_models_train_svm_trained_serve_later_sweeps_and_diagnoses_of_the_same_training_inputs(tmp_path, monkeypatch):
    """train-svm keeps its models in the cache; a sweep-alpha and a diagnose with the same
    training inputs (other seeds, schedule or diagnosis settings) then train nothing and
    write what they write when they train (PUMPDIAG_CACHE=0); another SVM setting trains."""
    from pumpdiag_cli.experiments import pipeline as experiment

    monkeypatch.setenv("PUMPDIAG_CACHE_DIR", str(tmp_path / "cache"))
    trained = []
    real = experiment.train_svm
    monkeypatch.setattr(experiment, "train_svm", lambda *a, **k: trained.append(1) or real(*a, **k))

    def run(*args):
        result = runner.invoke(app, [str(a) for a in args])
        assert result.exit_code == 0, result.output
        return result.output

    run("train-svm", *FAST, "--out", tmp_path / "model")
    assert len(trained) == 3                                           # the single set and the sets after S1 and S3
    other = ["--set", "monte_carlo.seeds=2", "--set", "diagnosis.threshold=0.9", "--set", "schedule.ramp_steps=120"]
    output = run(*SWEEP, *other, "--fault", "S2", "--out", tmp_path / "sweep", "-v")
    assert len(trained) == 3 and "from the cache" in output
    output = run("diagnose", *FAST, *other, "--no-figures", "--out", tmp_path / "diagnose", "-v")
    assert len(trained) == 3 and "from the cache" in output
    monkeypatch.setenv("PUMPDIAG_CACHE", "0")
    run(*SWEEP, *other, "--fault", "S2", "--out", tmp_path / "sweep-trained")
    run("diagnose", *FAST, *other, "--no-figures", "--out", tmp_path / "diagnose-trained")
    assert len(trained) == 3 + 1 + 3
    for name in ("sweep.csv", "sweep_summary.csv", "svm_report.md"):
        assert (tmp_path / "sweep" / name).read_bytes() == (tmp_path / "sweep-trained" / name).read_bytes(), name
    written = sorted(p.name for p in (tmp_path / "diagnose-trained").iterdir() if p.suffix in (".csv", ".md"))
    assert "metrics.csv" in written and "svm_report.md" in written
    for name in written:
        if name != "REPORT.md":   # it names the run's folder
            assert (tmp_path / "diagnose" / name).read_bytes() == (tmp_path / "diagnose-trained" / name).read_bytes(), name
    monkeypatch.delenv("PUMPDIAG_CACHE")
    run(*SWEEP, "--set", "svm.C=20", "--fault", "S2", "--out", tmp_path / "other-svm")
    assert len(trained) == 3 + 1 + 3 + 1


def test_sweep_without_figures_writes_the_same_tables_and_no_figure(serial, tmp_path):
    assert sweep(tmp_path, "--no-figures") == serial[1]
    assert (tmp_path / "sweep_summary.csv").read_bytes() == (serial[0] / "sweep_summary.csv").read_bytes()
    assert not list(tmp_path.glob("*.png")) and not list(tmp_path.glob("*.pdf"))
