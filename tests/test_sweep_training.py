"""The serial part of a sweep: the SVM trained in a process forked at the start (issue 27
item 7)."""

import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import manifest_paths
from typer.testing import CliRunner

from pumpdiag_cli.cli.app import app

runner = CliRunner()
FAST = ["--set", "svm.train_steps_per_state=100", "--set", "sweep.chunk_seeds=3"]
SWEEP = ["sweep-alpha", *FAST, "--seeds", "6", "--alphas", "0.95,1", "--fault", "S1"]
LINUX = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the trainer is forked on Linux")


def fresh_python(script, tmp_path, **env):
    """``script`` in a fresh interpreter (one thread, so the forked paths run)."""
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=240,
                          cwd=tmp_path, env={**os.environ, "MPLBACKEND": "Agg", **env})


def sweep_script(out, jobs, before=""):
    """A sweep in a fresh process; prints its exit code and which heavy modules it imported."""
    args = [*SWEEP, "--jobs", str(jobs), "--out", str(out), "-v"]
    return (f"import sys\n{before}"
            "from pumpdiag_cli.cli.app import app\n"
            f"try:\n    app({args!r})\nexcept SystemExit as exc:\n    code = exc.code\n"
            "print('exit', code, *sorted(m for m in ('sklearn', 'skops.io') if m in sys.modules))\n")


def posterior_arrays(folder):
    from pumpdiag_cli.commands.common import load_models
    from pumpdiag_cli.config import load_config
    from pumpdiag_cli.diagnosis import svm

    config = load_config(None, ["svm.train_steps_per_state=100", "sweep.chunk_seeds=3"])
    (model,) = load_models(folder / "svm.skops", config).values()
    return svm.posterior_model(model)


@pytest.fixture(scope="module")
def here(tmp_path_factory):
    """The reference: the sweep trained in this process (nothing forked, no cache), at
    --jobs 1; a sweep's files are the same at any --jobs (test_plant), so both cases below
    are held to this one."""
    from pumpdiag_cli.io import figurefiles

    here = tmp_path_factory.mktemp("here") / "here"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(figurefiles, "can_fork", lambda: False)
        patch.setenv("PUMPDIAG_CACHE", "0")
        result = runner.invoke(app, [*SWEEP, "--jobs", "1", "--out", str(here)])
    assert result.exit_code == 0, result.output
    return here


@LINUX
@pytest.mark.parametrize("jobs", [1, 2])
def test_a_sweep_that_trains_leaves_scikit_learn_to_its_trainer_and_writes_what_training_here_writes(
        tmp_path, monkeypatch, jobs, here):
    cache = tmp_path / "cache"
    done = fresh_python(sweep_script(tmp_path / "forked", jobs), tmp_path, PUMPDIAG_CACHE_DIR=str(cache))
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1].split() == ["exit", "0"]   # neither scikit-learn nor skops in the run's process
    assert "training the SVM" in done.stderr
    forked = tmp_path / "forked"
    assert {"svm.skops", "svm_report.md"} <= set(manifest_paths(forked))   # the trainer's files are the run's
    for name in ("sweep.csv", "sweep_summary.csv", "svm_report.md"):
        assert (forked / name).read_bytes() == (here / name).read_bytes(), name
    a, b = posterior_arrays(forked), posterior_arrays(here)   # svm.skops names objects by id: compare what it holds
    for field in a._fields:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)

    # the trainer kept its model in the cache: the next sweep trains nothing
    monkeypatch.setenv("PUMPDIAG_CACHE_DIR", str(cache))
    again = runner.invoke(app, [*SWEEP, "--out", str(tmp_path / "again"), "-v"])
    assert again.exit_code == 0 and "from the cache" in again.output, again.output
    assert (tmp_path / "again" / "sweep.csv").read_bytes() == (here / "sweep.csv").read_bytes()


@LINUX
def test_a_trainer_that_fails_is_an_error_that_names_the_training_and_leaves_no_process(tmp_path):
    broken = ("from pumpdiag_cli.diagnosis import svm\n"
              "def fit_svm(*args, **kwargs):\n"
              "    raise ValueError('singular training set')\n"
              "svm.fit_svm = fit_svm   # the forked trainer inherits it\n")
    done = fresh_python(sweep_script(tmp_path / "run", 2, before=broken)
                        + "import os\nprint('children', open(f'/proc/{os.getpid()}/task/{os.getpid()}/children').read().split())\n",
                        tmp_path, PUMPDIAG_CACHE_DIR=str(tmp_path / "cache"))
    assert "error: training the SVM failed: ValueError: singular training set" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
    lines = done.stdout.splitlines()
    assert lines[-2].split()[:2] == ["exit", "1"] and lines[-1] == "children []"
    run = tmp_path / "run"
    assert not (run / "manifest.json").exists() and not (run / "svm.skops").exists()
