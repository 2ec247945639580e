"""Shared, cached fixtures-as-functions for the tests (trained once per session)."""

from functools import lru_cache

from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.pipeline import single_model_set, train_svm


@lru_cache(maxsize=None)
def default_svm():
    """The default config's single-fault SVM (deterministic: keyed noise, fixed folds)."""
    config = Config()
    model, evaluation = train_svm(config, single_model_set(config))
    return model, evaluation


def manifest_paths(folder) -> list[str]:
    """The paths a run folder's manifest lists, each file but the manifest checked against
    the size and SHA-256 recorded for it (what --force relies on)."""
    import hashlib
    import json
    from pathlib import Path

    entries = json.loads((Path(folder) / "manifest.json").read_text(encoding="utf-8"))["files"]
    for entry in entries:
        if entry["path"] != "manifest.json":
            data = (Path(folder) / entry["path"]).read_bytes()
            assert (entry["size"], entry["sha256"]) == (len(data), hashlib.sha256(data).hexdigest()), entry
    return [entry["path"] for entry in entries]


def assert_error(result, code: int, *needles: str, after_warnings: bool = False) -> str:
    """Exit ``code``, one ``error: …`` message holding every needle, no traceback: the
    message opens stderr, or with ``after_warnings`` ends it (warnings may come first)."""
    assert result.exit_code == code, (result.exit_code, result.output, result.exception)
    assert isinstance(result.exception, SystemExit), repr(result.exception)  # not an escaped bug
    assert "Traceback" not in result.output
    stderr = result.stderr
    opening = stderr.splitlines()[-1] if after_warnings and stderr.strip() else stderr
    assert opening.startswith("error: "), stderr
    for needle in needles:
        assert needle in stderr, f"{needle!r} not in {stderr!r}"
    return stderr


def run_cli(args, stdin: str | None = None, cwd=None):
    """The command line ``pumpdiag ARGS`` run in this process (no interpreter start, no
    import or JIT-cache load per call): stdin from a real file (``monitor --source -``
    selects on its descriptor), stdout and stderr captured. Returns a
    ``subprocess.CompletedProcess`` (``returncode``, ``stdout``, ``stderr``) as
    ``subprocess.run`` would; the tests whose point is the process itself (signals,
    SIGKILL, the entry point) start one instead."""
    import contextlib
    import io
    import subprocess
    import sys
    import tempfile

    from pumpdiag_cli.cli.app import app

    args = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    with tempfile.TemporaryFile() as raw, contextlib.ExitStack() as stack:
        raw.write((stdin or "").encode("utf-8"))
        raw.seek(0)
        if cwd is not None:
            stack.enter_context(contextlib.chdir(cwd))
        saved = sys.stdin, sys.stdout, sys.stderr
        sys.stdin, sys.stdout, sys.stderr = io.TextIOWrapper(raw, encoding="utf-8"), out, err
        try:
            app(args, prog_name="pumpdiag")
            code = 0
        except SystemExit as exc:
            code = 0 if exc.code is None else exc.code
        finally:
            sys.stdin.detach()
            sys.stdin, sys.stdout, sys.stderr = saved
    return subprocess.CompletedProcess(["pumpdiag", *args], code, out.getvalue(), err.getvalue())


def pump_as_linear(config, thetas):
    """H and b of Eq. 21, which is affine in (N, M, p_i) for a fixed θ."""
    import numpy as np

    from pumpdiag_cli.pump.model import measurement_model

    mm = measurement_model(thetas, config.pump)
    H = np.zeros((len(thetas), 5, 3))
    H[:, 0, 0] = H[:, 1, 1] = H[:, 2, 2] = 1.0
    H[:, 3, 1] = mm.pressure_gain
    H[:, 3, 2] = 1.0
    H[:, 4, 0] = mm.flow_gain
    b = np.zeros((len(thetas), 5))
    b[:, 3] = mm.pressure_offset
    return H, b
