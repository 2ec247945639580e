"""The manifest that ends a run folder: versions, command line, seeds, times and every file written;
and the resolved config.yaml beside it.
"""

from __future__ import annotations

import json
import os
import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pumpdiag_cli.config import Config, dump_config
from pumpdiag_cli.io.runfolder import MANIFEST_FILE, PENDING_WRITERS, end_run, now, run_of, write_text
from pumpdiag_cli.version import __version__

if TYPE_CHECKING:   # pandas is imported where a table is read (a sweep's workers write without it)
    pass


DEPENDENCIES = ("numpy", "scipy", "scikit-learn", "pandas", "pydantic", "skops", "typer", "pyyaml", "matplotlib",
                "joblib", "rich", "distributed", "pyarrow")


def versions() -> dict[str, str]:
    found = {"pumpdiag": __version__, "python": platform.python_version()}
    for dist in DEPENDENCIES:
        try:
            found[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            found[dist] = "not installed"
    return found




def write_manifest(folder: Path, config: Config, started: str, extra: dict[str, Any]) -> Path:
    """``config.yaml`` (the resolved config) and ``manifest.json``: versions, command line,
    seeds, times, what the run counted, and every file it wrote. Written last, when the run
    has succeeded; it ends the run folder (its ``INCOMPLETE`` mark and lock go). The
    manifest of a section's folder inside a running run (``reproduce``'s ``mismatch/``)
    lists that folder's files and leaves the run going: its own manifest ends it."""
    for writers in PENDING_WRITERS:   # a manifest lists whole files: the figures still drawing first
        writers.wait()
    write_config(folder, config)
    run = run_of(Path(folder) / MANIFEST_FILE)
    inner = run is not None and Path(os.path.abspath(folder)) != run.folder   # a section's folder inside a run
    manifest = {
        "pumpdiag": __version__,
        "versions": versions(),
        "command": [Path(sys.argv[0]).name, *sys.argv[1:]],
        "base_seed": config.monte_carlo.base_seed,
        "started": started,
        "finished": now(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        **extra,
    }
    if run is not None:   # the run's id (run.log's header names it) and each file's size and SHA-256
        manifest["run"] = run.run_id
        manifest["files"] = run.files_under(Path(folder)) if inner else run.files()
    path = write_text(Path(folder) / MANIFEST_FILE, json.dumps(manifest, indent=2, default=str) + "\n")
    if run is not None and not inner:   # the run ends with its own manifest, not with a section's
        end_run(run)
    return path


def write_config(folder: Path, config: Config) -> Path:
    return write_text(Path(folder) / "config.yaml", dump_config(config))


