"""The trained-SVM cache: a run whose SVMs were trained before for the same training inputs reuses them.

Training is a function of part of the config and of the code only (its noise streams are
keyed), so a model trained once can stand for every later run with the same training
inputs: ``sweep-alpha``, ``compare``, ``diagnose`` and ``reproduce`` look their models up
here, and they, ``train-svm`` included, keep what they train. An entry holds the
run folder's ``svm.skops`` and ``svm_report.md`` as they were written, and the models'
plain arrays (:class:`svm.PosteriorModel`, an ``.npz`` read without pickle), so a hit
needs neither scikit-learn nor skops: their files are copied into the new run folder and
the arrays go to the workers. A model file given with ``--model`` is remembered the same
way (keyed by its bytes too), so loading it again skips skops and scikit-learn.

The key is the SHA-256 of what training reads of the config (:func:`modelfiles.training_inputs`:
pump, faults, noise, filter, SVM settings and base seed; not the seeds, schedule, plant or
diagnosis settings), the model sets' states, whether the compiled loops run, the versions
of Python, pumpdiag and its dependencies (:func:`manifests.versions`, as the manifest lists them),
and the bytes of pumpdiag's own source files,
so any change to what training depends on, code included, is a miss. Entries live in
``$PUMPDIAG_CACHE_DIR``, else ``$XDG_CACHE_HOME/pumpdiag`` or ``~/.cache/pumpdiag``;
``PUMPDIAG_CACHE=0`` turns the cache off. An entry is written to a temporary folder and
renamed into place, so a reader sees a whole entry or none; one that fails its checks is
ignored (and retrained over). The newest :data:`MAX_ENTRIES` entries are kept.

The cache is this user's alone: its folder is created 0700, and a folder or an entry that
is a symbolic link, belongs to another user or is writable by others is ignored (with a
warning, once), never used: the key is a digest of public facts, so anyone could plant an
entry under it. An entry's arrays are checked as strictly as a model file's (classes 0…m−1
in order, shapes, finite numbers) and a damaged one (truncated, empty, bit-flipped) is a
miss. A reader reads a whole entry into memory under a shared lock (``.lock`` in the cache
folder), which a writer replacing or evicting entries takes exclusively; entries are
fsynced before they are renamed into place.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import io
import json
import os
import pickle
import shutil
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io import filecheck, manifests, modelfiles, runfolder
from pumpdiag_cli.version import __version__

if TYPE_CHECKING:
    from pumpdiag_cli.diagnosis.svm import Evaluation, PosteriorModel

#: Entries kept; storing one more removes the least recently used (each is 30–200 kB).
MAX_ENTRIES = 64
#: The files of a run folder an entry keeps.
FILES = ("svm.skops", "svm_report.md")
_ARRAYS = "posterior.npz"
_SOURCE = Path(__file__).resolve().parent


def root() -> Path | None:
    """The cache folder, or None when ``PUMPDIAG_CACHE`` is 0/false/no/off."""
    if os.environ.get("PUMPDIAG_CACHE", "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    if os.environ.get("PUMPDIAG_CACHE_DIR"):
        return Path(os.environ["PUMPDIAG_CACHE_DIR"])
    try:
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    except RuntimeError:   # no home directory: no cache
        return None
    return Path(base) / "pumpdiag"


def _trusted_root() -> Path | None:
    """:func:`root`, created 0700 if missing, or None (no cache, or one that is not this
    user's own: a symbolic link, another user's, or writable by others; said once)."""
    where = root()
    if where is None:
        return None
    try:
        where.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError:
        return None
    problem = filecheck.private(where, folder=True)
    if problem is not None:
        filecheck.notice(f"the trained-SVM cache {where} {problem}; it is not used (set PUMPDIAG_CACHE_DIR to a "
                         "folder of your own, or PUMPDIAG_CACHE=0)")
        return None
    return where


@contextlib.contextmanager
def _locked(where: Path, exclusive: bool) -> Iterator[None]:
    """The cache's lock: shared to read an entry, exclusive to replace or remove one."""
    try:
        fd = filecheck.open_regular(where / ".lock", os.O_RDWR | os.O_CREAT, 0o600)
    except (OSError, InputError):
        yield   # no lock to be had (a read-only cache): reads still see whole files or none
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield
    finally:
        os.close(fd)


def _entry_bytes(folder: Path, names: tuple[str, ...]) -> dict[str, bytes] | None:
    """The entry's files, read whole (never through a link), or None if the entry or one of
    them is missing or not this user's own (said once)."""
    problem = filecheck.private(folder, folder=True)
    if problem is not None:
        if filecheck.kind(folder) is not None:
            filecheck.notice(f"the trained-SVM cache entry {folder} {problem}; it is ignored")
        return None
    blobs = {}
    for name in names:
        problem = filecheck.private(folder / name, folder=False)
        data = None if problem is not None else filecheck.read_bytes(folder / name)
        if data is None:
            if problem is not None and filecheck.kind(folder / name) is not None:
                filecheck.notice(f"the trained-SVM cache entry {folder}: {name} {problem}; the entry is ignored")
            return None
        blobs[name] = data
    return blobs


@functools.lru_cache(maxsize=1)
def _code() -> str:
    """The digest of pumpdiag's source files (read once per process: they do not change under it)."""
    digest = hashlib.sha256()
    for path in sorted(_SOURCE.rglob("*.py")):
        digest.update(path.relative_to(_SOURCE).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def key(config: Config, states: dict[str, list[str]]) -> str:
    """What a set of trained models depends on, as a hex digest: the config's training
    inputs (:func:`modelfiles.training_inputs`), the sets' states, which loops train (compiled or
    numpy: they agree to 1e-12, not bit for bit), the versions and the code."""
    from pumpdiag_cli import compiled

    what = {"pumpdiag": __version__, "versions": manifests.versions(), "code": _code(),
            "training": modelfiles.training_inputs(config), "compiled": compiled.enabled(), "sets": states}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


class Entry(NamedTuple):
    folder: Path
    models: dict[str, PosteriorModel]   # {model-set key: arrays}
    evaluations: dict[str, Evaluation] | None = None   # their held-out evaluation, if the entry keeps it
    blobs: dict[str, bytes] | None = None   # the entry's run-folder files, read when it was found

    def copy_into(self, out: Path) -> None:
        """The entry's run-folder files into ``out``, each atomically (from the bytes read
        when the entry was found: another process may replace or evict it meanwhile)."""
        for name in FILES:
            with runfolder.atomic_path(out / name) as tmp:
                tmp.write_bytes((self.blobs or {})[name])


def _usable(model: PosteriorModel, n_states: int) -> bool:
    """The checks a model file's SVM gets (:func:`modelfiles.model_problem`), on the arrays:
    classes exactly 0…m−1 in order (m ≤ the set's states), shapes, finite numbers."""
    n_sv, n_pairs, c = len(model.support), len(model.intercept), len(model.classes)
    shapes = (model.classes.ndim == 1 and 2 <= c <= n_states and model.support.ndim == 2 and n_sv > 0
              and model.support.shape[1] == len(model.mean) and model.ovo.shape == (n_sv, n_pairs)
              and n_pairs == c * (c - 1) // 2 and model.mean.shape == model.scale.shape == (model.support.shape[1],)
              and model.slope.shape == model.offset.shape == (c,) and np.ndim(model.gamma) == 0)
    if not shapes or model.classes.tolist() != list(range(c)):
        return False
    return all(np.all(np.isfinite(a)) for a in model) and bool(np.all(model.scale > 0)) and float(model.gamma) > 0


#: What a damaged entry's arrays raise when read (truncated, empty, bit-flipped, wrong types).
_DAMAGED = (OSError, ValueError, KeyError, TypeError, IndexError, EOFError, zipfile.BadZipFile, zlib.error,
            pickle.UnpicklingError)


def _read(folder: Path, states: dict[str, list[str]], files: tuple[str, ...]) -> dict[str, PosteriorModel] | None:
    """An entry's arrays, or None (missing, unreadable or failing the checks)."""
    entry = _read_entry(folder, states, files)
    return None if entry is None else entry[0]


def _read_entry(folder: Path, states: dict[str, list[str]], files: tuple[str, ...]
                ) -> tuple[dict[str, PosteriorModel], dict[str, Evaluation] | None, dict[str, bytes]] | None:
    """An entry's arrays, if it keeps them (whole and of the right shapes) the models'
    evaluations, and its ``files``' bytes; None if the entry is missing, not this user's,
    unreadable, damaged or fails the checks."""
    with _locked(folder.parent, exclusive=False):
        blobs = _entry_bytes(folder, (*files, _ARRAYS))
    if blobs is None:
        return None
    try:
        parsed = _parse(blobs.pop(_ARRAYS), states)
    except _DAMAGED:
        parsed = None
    if parsed is None:
        return None
    with contextlib.suppress(OSError):
        os.utime(folder)          # recently used: the last to be removed
    return (*parsed, blobs)


def _parse(data: bytes, states: dict[str, list[str]]
           ) -> tuple[dict[str, PosteriorModel], dict[str, Evaluation] | None] | None:
    from pumpdiag_cli.diagnosis.svm import Evaluation, PosteriorModel

    with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
        models = {k: PosteriorModel(**{f: arrays[f"{k}.{f}"] for f in PosteriorModel._fields}) for k in states}
        evaluations: dict[str, Evaluation] | None = None
        if all(f"{k}.evaluation.{f}" in arrays for k in states for f in Evaluation._fields):
            evaluations = {k: Evaluation(arrays[f"{k}.evaluation.confusion"].astype(int),
                                         float(arrays[f"{k}.evaluation.accuracy"]),
                                         float(arrays[f"{k}.evaluation.brier"])) for k in states}
            if not all(e.confusion.shape == (len(states[k]),) * 2 for k, e in evaluations.items()):
                evaluations = None
    for m in models.values():
        if not np.issubdtype(m.classes.dtype, np.integer) or not all(
                np.issubdtype(np.asarray(a).dtype, np.number) for a in m):
            return None
    models = {k: m._replace(gamma=float(m.gamma), classes=m.classes.astype(int)) for k, m in models.items()}
    if not all(_usable(m, len(states[k])) for k, m in models.items()):
        return None
    return models, evaluations


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write(final: Path, files: dict[str, Path], models: dict[str, PosteriorModel],
           evaluations: dict[str, Evaluation] | None = None) -> None:
    """An entry, fsynced and renamed into place whole, under the cache's exclusive lock.
    Best effort: a cache that cannot be written (read-only home, full disk) or is not this
    user's own costs only the next run's time."""
    where = final.parent
    try:
        tmp = Path(tempfile.mkdtemp(prefix=".entry-", dir=where))   # 0700
        try:
            for name, source in files.items():
                shutil.copyfile(source, tmp / name)
            arrays = {f"{k}.{f}": np.asarray(getattr(m, f)) for k, m in models.items() for f in m._fields}
            for k, e in (evaluations or {}).items():
                arrays.update({f"{k}.evaluation.{f}": np.asarray(getattr(e, f)) for f in e._fields})
            np.savez(tmp / _ARRAYS, **arrays)
            for name in (*files, _ARRAYS):
                os.chmod(tmp / name, 0o600)
                _fsync(tmp / name)
            _fsync(tmp)
            with _locked(where, exclusive=True):
                if filecheck.kind(final) == "link":
                    final.unlink()
                elif final.exists():
                    shutil.rmtree(final)
                os.replace(tmp, final)
                _fsync(where)
                entries = sorted((p for p in where.iterdir() if p.name.startswith(("svm-", "file-"))
                                  and filecheck.kind(p) == "folder"), key=lambda p: p.stat().st_mtime, reverse=True)
                for old in entries[MAX_ENTRIES:]:
                    shutil.rmtree(old, ignore_errors=True)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    except OSError:
        pass


def _trained_folder(config: Config, states: dict[str, list[str]]) -> Path | None:
    """The entry of models trained for ``config``'s training inputs and these sets, or None
    without a cache."""
    where = _trusted_root()
    return None if where is None else where / f"svm-{key(config, states)}"


def find(config: Config, states: dict[str, list[str]], files: tuple[str, ...] = FILES) -> Entry | None:
    """The models trained before for ``config``'s sets, or None (no cache, no entry, or a
    damaged one). With ``files=()`` the arrays alone will do (an entry of
    :func:`store_arrays`, or one that keeps the model files too)."""
    folder = _trained_folder(config, states)
    entry = None if folder is None else _read_entry(folder, states, files)
    return None if entry is None else Entry(folder, *entry)


def store_arrays(config: Config, states: dict[str, list[str]], models: dict[str, PosteriorModel]) -> None:
    """Keep models' arrays alone, for a run that writes no model file (the points of the
    general ``sweep``); an entry already there, which may keep the files too, is left as it is."""
    folder = _trained_folder(config, states)
    if folder is not None and _read_entry(folder, states, ()) is None:
        _write(folder, {}, models)


def store(config: Config, states: dict[str, list[str]], out: Path, models: dict[str, PosteriorModel],
          evaluations: dict[str, Evaluation] | None = None) -> None:
    """Keep ``out``'s model files, the models' arrays and their evaluations for later runs
    with ``config``'s training inputs."""
    folder = _trained_folder(config, states)
    if folder is not None:
        _write(folder, {name: out / name for name in FILES}, models, evaluations)


def _file_key(path: Path, config: Config, states: dict[str, list[str]]) -> str:
    """The file's bytes and what its load checks against (the config's fingerprint, the
    sets' states), with the versions and the code: not the whole config, so a run with
    other diagnosis or output settings reuses it."""
    what = {"pumpdiag": __version__, "versions": manifests.versions(), "code": _code(),
            "fingerprint": modelfiles.config_fingerprint(config), "sets": states,
            "file": hashlib.sha256(Path(path).read_bytes()).hexdigest()}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


def find_loaded(path: Path, config: Config, states: dict[str, list[str]]) -> dict[str, PosteriorModel] | None:
    """The arrays of a model file loaded (and checked against ``config``) before: keyed by
    the file's bytes as well, so an edited or replaced file is a miss."""
    where = _trusted_root()
    if where is None or not Path(path).is_file():
        return None
    return _read(where / f"file-{_file_key(path, config, states)}", states, ())


def store_loaded(path: Path, config: Config, states: dict[str, list[str]], models: dict[str, PosteriorModel]) -> None:
    """Keep the arrays of a model file that loaded and passed its checks for ``config``."""
    where = _trusted_root()
    if where is not None:
        _write(where / f"file-{_file_key(path, config, states)}", {}, models)
