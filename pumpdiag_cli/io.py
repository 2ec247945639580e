"""Everything that touches files: run folders, atomic writes, the manifest, model files,
measurement tables. The core modules never import this one.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import platform
import sys
import tempfile
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

import pandas as pd

from . import __version__
from .config import Config, check_safe_name, dump_config
from .errors import InputError, ModelFileError

#: Types a pumpdiag model file may hold beyond skops' own defaults (numpy arrays, builtins,
#: and scikit-learn estimators skops trusts). Anything else is refused, by name.
TRUSTED_TYPES: tuple[str, ...] = (
    "sklearn.calibration._CalibratedClassifier",
    "sklearn.calibration._SigmoidCalibration",
    "sklearn.model_selection._split.StratifiedKFold",
)
MODEL_FORMAT = "pumpdiag-svm"
MODEL_FORMAT_VERSION = 1
DEPENDENCIES = ("numpy", "scipy", "scikit-learn", "pandas", "pydantic", "skops", "typer", "pyyaml", "matplotlib",
                "joblib", "rich", "distributed", "pyarrow")


# ---------------------------------------------------------------- atomic writes

@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path in ``path``'s folder, moved over ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text(path: Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def write_csv(path: Path, frame: pd.DataFrame) -> Path:
    """CSV with a fixed float format, so equal numbers give equal bytes on any machine."""
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False, float_format="%.10g", lineterminator="\n")
    return path


def save_figure(fig: Any, folder: Path, stem: str) -> list[Path]:
    """Save a matplotlib figure as PNG and PDF, each atomically."""
    out = []
    for ext in ("png", "pdf"):
        path = Path(folder) / f"{stem}.{ext}"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=ext, dpi=130 if ext == "png" else None, bbox_inches="tight")
        out.append(path)
    return out


# ---------------------------------------------------------------- run folders

def safe_child(folder: Path, name: str) -> Path:
    """``folder / name`` for a name that came from a config or file; refuses escapes."""
    try:
        check_safe_name(name, "name")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return Path(folder) / name


def run_folder(out: Path | None, command: str, results: Path = Path("results")) -> Path:
    """The folder a run writes to: ``--out`` or ``results/<command>-<UTC time>``."""
    if out is None:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S")
        out = results / f"{command}-{stamp}"
        n = 1
        while out.exists():
            n += 1
            out = results / f"{command}-{stamp}-{n}"
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    return out  # created by the first file written, so a run refused up front leaves nothing


def versions() -> dict[str, str]:
    found = {"pumpdiag": __version__, "python": platform.python_version()}
    for dist in DEPENDENCIES:
        try:
            found[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            found[dist] = "not installed"
    return found


def now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def write_manifest(folder: Path, config: Config, started: str, extra: dict[str, Any]) -> Path:
    """``config.yaml`` (the resolved config) and ``manifest.json``: versions, command line,
    seeds, times, and what the run counted. Written last, when the run has succeeded."""
    write_config(folder, config)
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
    return write_text(Path(folder) / "manifest.json", json.dumps(manifest, indent=2, default=str) + "\n")


def write_config(folder: Path, config: Config) -> Path:
    return write_text(Path(folder) / "config.yaml", dump_config(config))


# ---------------------------------------------------------------- model files

def config_fingerprint(config: Config) -> str:
    """What an SVM depends on: pump, faults, schedule-free noise, filter and SVM settings."""
    relevant = config.model_dump(mode="json", include={"pump", "faults", "noise", "filter", "svm"})
    relevant["base_seed"] = config.monte_carlo.base_seed
    return hashlib.sha256(json.dumps(relevant, sort_keys=True).encode()).hexdigest()[:16]


def save_models(path: Path, config: Config, models: dict[str, Any], states: dict[str, list[str]]) -> Path:
    """Write every SVM of a scenario together, with what they were trained for."""
    import skops.io as sio

    payload = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "pumpdiag": __version__,
        "fingerprint": config_fingerprint(config),
        "sets": {key: {"states": list(states[key]), "model": model} for key, model in models.items()},
    }
    with atomic_path(path) as tmp:
        sio.dump(payload, tmp)
    return path


def load_models(path: Path, config: Config) -> dict[str, Any]:
    """Load a model file through skops with pumpdiag's trusted-types list; never unpickles.

    Returns ``{set key: {"states": [...], "model": estimator}}``. A file holding any other
    type is refused and the type is named; so is one trained for another configuration.
    """
    import skops.io as sio

    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file not found: {path}")
    try:
        untrusted = sio.get_untrusted_types(file=path)
    except Exception as exc:  # only reads schema.json, never builds objects; a bad schema raises anything
        raise ModelFileError(f"{path} is not a skops model file ({exc.__class__.__name__})") from None
    refused = sorted(set(untrusted) - set(TRUSTED_TYPES))
    if refused:
        raise ModelFileError(f"{path} holds type(s) not on pumpdiag's trusted list: {', '.join(refused)}; refusing to load it")
    try:
        payload = sio.load(path, trusted=list(TRUSTED_TYPES))
    except Exception as exc:  # skops raises many kinds on a corrupt file
        raise ModelFileError(f"{path} cannot be loaded: {exc.__class__.__name__}: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise ModelFileError(f"{path} is not a pumpdiag model file")
    if payload.get("format_version") != MODEL_FORMAT_VERSION:
        raise ModelFileError(f"{path} has format version {payload.get('format_version')}, expected {MODEL_FORMAT_VERSION}")
    if payload.get("fingerprint") != config_fingerprint(config):
        raise ModelFileError(
            f"{path} was trained for another configuration (pump, faults, noise, filter or svm "
            "settings differ); run `pumpdiag train-svm` with this config")
    sets = payload.get("sets")
    if not isinstance(sets, dict) or not sets or not all(
            isinstance(v, dict) and isinstance(v.get("states"), list) and hasattr(v.get("model"), "predict_proba")
            for v in sets.values()):
        raise ModelFileError(f"{path} is not a pumpdiag model file (its model sets are missing or malformed)")
    return sets


# ---------------------------------------------------------------- measurement files

def read_measurements(path: Path, units: dict[str, str] | None = None):
    """Read a CSV or Parquet measurement file and validate it (see :mod:`ingest`)."""
    from .ingest import validate_measurements

    path = Path(path)
    if not path.is_file():
        raise InputError(f"measurement file {'is not a file' if path.exists() else 'not found'}: {path}")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: the file is empty")
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            frame = pd.read_parquet(path)
        else:
            frame = pd.read_csv(path, skipinitialspace=True)
            header = pd.read_csv(path, skipinitialspace=True, header=None, nrows=1, dtype=str).iloc[0]
            names = [own if pd.isna(name) else str(name).strip() for name, own in zip(header, frame.columns)]
            if len(header) == frame.shape[1] and len(set(names)) < len(names):
                frame.columns = names  # pandas renames a repeated q to q.1; let validation refuse it
    except ImportError:
        raise InputError(f"{path}: reading Parquet needs pyarrow (pip install 'pumpdiag[parquet]')") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError, OSError) as exc:
        raise InputError(f"{path}: cannot be read as a table: {exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    return validate_measurements(frame, str(path), units)
