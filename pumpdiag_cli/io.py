"""Everything that touches files: run folders, atomic writes, the manifest, model files,
measurement tables. The core modules never import this one.
"""

from __future__ import annotations

import atexit
import contextlib
import datetime as _dt
import hashlib
import itertools
import json
import os
import platform
import re
import sys
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator
from glob import escape as glob_escape
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import __version__
from .config import Config, check_safe_name, dump_config
from .errors import InputError, ModelFileError, PumpdiagError

if TYPE_CHECKING:   # pandas is imported where a table is read (a sweep's workers write without it)
    import pandas as pd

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
    """A temporary path in ``path``'s folder, moved over ``path`` only if the block succeeds.

    The file gets the mode the umask gives a new file (0644 under 022; ``mkstemp`` alone
    would make it 0600). Inside a run folder (:func:`run_folder`) the first write takes the
    folder's lock and marks it incomplete, and every file written is recorded for the
    manifest; a file there that no pumpdiag run wrote is never overwritten.
    """
    path = Path(path)
    run = _run_of(path)
    if run is not None:
        run.before_write(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        os.chmod(tmp_path, 0o666 & ~_umask())
        yield tmp_path
        with open(tmp_path, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
        if run is not None:
            run.wrote(path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    """The process umask (os.umask can only be read by setting it, so under a lock)."""
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def write_text(path: Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def write_csv(path: Path, frame: pd.DataFrame) -> Path:
    """CSV with a fixed float format, so equal numbers give equal bytes on any machine.

    The bytes are pandas' ``to_csv(index=False, float_format="%.10g", lineterminator="\\n")``;
    a frame of plain columns (floats, integers, booleans, text without commas, quotes or line
    breaks) is written by :func:`_csv_columns` / :func:`_csv_rows`, which format each distinct
    value of a column once, about ten times faster on the large tables, and
    :data:`_CSV_CHUNK_ROWS` rows at a time (a large frame's numbers and rows by the compiled
    loops of :mod:`pumpdiag_cli.csvtext` when numba is there: the same bytes, ~3× faster
    again); any other frame goes to pandas."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as fh:
        _write_csv_frames(fh, _slices(frame))
    return path


def _slices(frame: pd.DataFrame) -> Iterator[pd.DataFrame]:
    """The frame in slices of :data:`_CSV_CHUNK_ROWS` rows (the whole frame when smaller)."""
    if len(frame) <= _CSV_CHUNK_ROWS:
        yield frame
        return
    for lo in range(0, len(frame), _CSV_CHUNK_ROWS):
        yield frame.iloc[lo:lo + _CSV_CHUNK_ROWS]


def _write_csv_frames(fh, frames: Iterable[pd.DataFrame]) -> None:
    """The header of the first frame, then every frame's rows."""
    from . import csvtext

    header = True
    compiled = csvtext.enabled() and CSV_FLOAT_FORMAT == csvtext.FORMAT
    for frame in frames:
        columns = _csv_columns(frame, compiled and len(frame) >= _COMPILED_ROWS)
        if columns is None:
            frame.to_csv(fh, index=False, header=header, float_format=CSV_FLOAT_FORMAT, lineterminator="\n")
        else:
            if header:
                fh.write(",".join(str(c) for c in frame.columns) + "\n")
            _csv_rows(fh, columns)
        header = False


#: Every CSV's number format.
CSV_FLOAT_FORMAT = "%.10g"
#: Rows formatted (and written to Parquet) at a time: bounds the writers' memory to tens of MB.
_CSV_CHUNK_ROWS = 100_000
#: Frames of at least this many rows are formatted by the compiled loops (:mod:`.csvtext`)
#: when numba is there; smaller ones by Python (the same bytes; no numba import for them).
_COMPILED_ROWS = 5_000
#: Characters that make Python's csv writer quote a field (comma, quote, line breaks).
_CSV_SPECIAL = re.compile(r'[,"\r\n]')


def _csv_columns(frame: pd.DataFrame, compiled: bool = False) -> list | None:
    """Each column as (codes, text of each distinct value + "" for a missing one), or None
    when some column needs pandas' own writer (other dtypes, quoting, a single column).
    ``compiled``: a :class:`pumpdiag_cli.csvtext.Table` instead, whose numbers the compiled
    loops format (the same text; numbers are not factorized)."""
    import pandas as pd

    from . import csvtext

    if frame.shape[1] < 2 or len(frame) == 0 or not all(isinstance(c, str) for c in frame.columns):
        return None
    if any(_CSV_SPECIAL.search(c) for c in frame.columns):
        return None
    out = []
    for _, col in frame.items():
        dtype = col.dtype
        if dtype.kind == "f" and isinstance(dtype, np.dtype) and compiled:
            out.append(("float", col.to_numpy()))
            continue
        if dtype.kind == "f" and isinstance(dtype, np.dtype):
            values = col.to_numpy()
            zero = values == 0
            if zero.any() and np.signbit(values[zero]).any() and not np.signbit(values[zero]).all():
                # 0 and −0 are one value to factorize but "0" and "-0" in the file
                text = np.array([CSV_FLOAT_FORMAT % v for v in values.tolist()] + [""], dtype=object)
                out.append((np.where(np.isnan(values), -1, np.arange(len(values))), text))
                continue
            codes, uniques = pd.factorize(values)
            text = [CSV_FLOAT_FORMAT % v for v in uniques.tolist()]
        elif compiled and _fits_int64(col):
            out.append(("int", col.to_numpy().astype(np.int64, copy=False)))
            continue
        elif dtype.kind in "iub" and isinstance(dtype, np.dtype):
            codes, uniques = pd.factorize(col.to_numpy())
            text = [str(v) for v in uniques.tolist()]
        elif pd.api.types.is_string_dtype(dtype) and not isinstance(dtype, pd.CategoricalDtype):
            codes, uniques = col.factorize()   # pandas' text arrays factorize without Python strings
            text = uniques.tolist()
            if not all(isinstance(t, str) for t in text) or any(_CSV_SPECIAL.search(t) for t in text):
                return None
        else:
            return None
        if compiled:
            out.append(("text", np.asarray(codes), [str(t) for t in text]))
        else:
            out.append((codes, np.array(text + [""], dtype=object)))   # code −1 (missing) → ""
    return csvtext.Table(out) if compiled else out


def _dict_columns(table: dict[str, Any], rows: int) -> list | None:
    """:func:`_csv_columns` of a dict of columns (1-D arrays, or a scalar or text for a
    constant column: a sweep worker's table, made without pandas), the same (codes, text)
    pairs; None where pandas' writer is needed."""
    if len(table) < 2 or len(set(table)) < len(table) or any(_CSV_SPECIAL.search(str(c)) for c in table):
        return None
    out = []
    for values in table.values():
        arr = np.asarray([values] * rows if isinstance(values, str) else values)
        if arr.ndim == 0:
            arr = np.full(rows, arr[()])
        if arr.ndim != 1 or len(arr) != rows:
            return None
        kind = arr.dtype.kind
        if kind == "f" and arr.dtype.itemsize == 8:
            bits, codes = np.unique(arr.view(np.int64), return_inverse=True)   # −0 and 0 stay apart
            text = ["" if v != v else CSV_FLOAT_FORMAT % v for v in bits.view(np.float64).tolist()]
        elif kind in "iu":
            uniques, codes = np.unique(arr, return_inverse=True)
            text = [str(v) for v in uniques.tolist()]
        elif kind == "b":
            codes, text = arr.astype(np.int64), ["False", "True"]
        elif kind in "OU":
            if kind == "O" and not all(type(v) is str for v in arr.tolist()):
                return None
            uniques, codes = np.unique(arr.astype(str), return_inverse=True)
            text = uniques.tolist()
            if not all(t and not _CSV_SPECIAL.search(t) for t in text):
                return None
        else:
            return None
        out.append((codes.reshape(-1), np.array(text + [""], dtype=object)))
    return out


def csv_text(table: pd.DataFrame | dict[str, Any]) -> tuple[str, list[str], int]:
    """(CSV text, columns, rows) of a table, the bytes :func:`write_csv` writes: a DataFrame,
    or a dict of columns (see :func:`_dict_columns`; what a sweep worker returns)."""
    import io as _stdio

    columns = [str(c) for c in table.keys()]
    if isinstance(table, dict):
        rows = max((len(v) for v in table.values() if not isinstance(v, str) and np.ndim(v) > 0), default=1)
        parts = _dict_columns(table, rows)
    else:
        rows = len(table)
        parts = _csv_columns(table)
    if parts is None:
        import pandas as pd

        frame = table if isinstance(table, pd.DataFrame) else pd.DataFrame(table)
        text = frame.to_csv(index=False, float_format=CSV_FLOAT_FORMAT, lineterminator="\n")
        return text, [str(c) for c in frame.columns], len(frame)
    buffer = _stdio.StringIO()
    buffer.write(",".join(columns) + "\n")
    _csv_rows(buffer, parts)
    return buffer.getvalue(), columns, rows


def _fits_int64(col: pd.Series) -> bool:
    """A numpy integer column the compiled loop writes: every value an int64 with a
    positive twin (not the smallest int64)."""
    dtype = col.dtype
    if not isinstance(dtype, np.dtype) or not (dtype.kind == "i" or (dtype.kind == "u" and dtype.itemsize < 8)):
        return False
    return len(col) == 0 or int(col.min()) > np.iinfo(np.int64).min


def _csv_rows(fh, columns: list) -> None:
    """The rows of :func:`_csv_columns`' columns, :data:`_CSV_CHUNK_ROWS` at a time."""
    from . import csvtext

    if isinstance(columns, csvtext.Table):   # formatted and joined by the compiled loops, as bytes
        fh.flush()
        for lo in range(0, columns.rows, _CSV_CHUNK_ROWS):
            fh.buffer.write(csvtext.csv_bytes(columns, lo, min(lo + _CSV_CHUNK_ROWS, columns.rows)))
        return
    n = len(columns[0][0])
    for lo in range(0, n, _CSV_CHUNK_ROWS):
        cells = [text[codes[lo:lo + _CSV_CHUNK_ROWS]] for codes, text in columns]
        fh.write("\n".join(map(",".join, zip(*cells))) + "\n")


def _dictionary_columns(frame: pd.DataFrame) -> list[str]:
    """The columns Parquet stores dictionary-encoded: text (ids, methods, states). Numbers are
    stored plain: a dictionary of nearly unique probabilities costs three times the CPU of the
    write and makes the file larger."""
    import pandas as pd

    return [str(c) for c, dtype in frame.dtypes.items()
            if pd.api.types.is_string_dtype(dtype) or isinstance(dtype, pd.CategoricalDtype)]


def write_table_chunks(out: Path, stem: str, frames: Iterable[pd.DataFrame], fmt: str = "csv") -> Path:
    """:func:`write_table` of the frames one after another (same columns), streamed: the
    file holds what ``write_table`` of their concatenation gives (the same bytes for CSV;
    for Parquet the same table, one row group per frame), without the whole table in memory."""
    frames = iter(frames)
    first = next(frames)
    if fmt == "parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise InputError("--format parquet needs pyarrow (pip install 'pumpdiag[parquet]')") from None
        path = out / f"{stem}.parquet"
        with atomic_path(path) as tmp:
            table = pa.Table.from_pandas(first, preserve_index=False)
            with pq.ParquetWriter(tmp, table.schema, use_dictionary=_dictionary_columns(first)) as writer:
                writer.write_table(table)
                for frame in frames:
                    writer.write_table(pa.Table.from_pandas(frame, schema=table.schema, preserve_index=False))
        return path
    path = out / f"{stem}.csv"
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as fh:
        _write_csv_frames(fh, itertools.chain([first], frames))
    return path


def write_table_blocks(out: Path, stem: str, frames: Iterable[pd.DataFrame], fmt: str = "csv") -> Path | None:
    """:func:`write_table` of the concatenation of ``frames`` (same columns), streamed: the
    same file (for Parquet the same row groups too) with a few frames in memory instead of
    the whole table; None, and no file, without frames."""
    import pandas as pd

    frames = iter(frames)
    held, rows = [], 0
    for frame in frames:
        held.append(frame)
        rows += len(frame)
        if rows > _CSV_CHUNK_ROWS:
            break
    else:
        if not held:
            return None
        return write_table(out, stem, pd.concat(held, ignore_index=True), fmt)
    return write_table_chunks(out, stem, _rechunked(itertools.chain(held, frames), _CSV_CHUNK_ROWS), fmt)


def _rechunked(frames: Iterable[pd.DataFrame], rows: int) -> Iterator[pd.DataFrame]:
    """The rows of ``frames`` in frames of exactly ``rows`` rows (the last one: the rest)."""
    import pandas as pd

    held, n = [], 0
    for frame in frames:
        held.append(frame)
        n += len(frame)
        while n >= rows:
            whole = pd.concat(held, ignore_index=True) if len(held) > 1 else held[0]
            yield whole.iloc[:rows]
            rest = whole.iloc[rows:]
            held, n = ([rest] if len(rest) else []), len(rest)
    if n:
        yield pd.concat(held, ignore_index=True) if len(held) > 1 else held[0]


def write_table(out: Path, stem: str, frame: pd.DataFrame, fmt: str = "csv") -> Path:
    """A large table as ``<stem>.csv`` (%.10g, as every CSV here) or ``<stem>.parquet``."""
    if fmt == "parquet":
        path = out / f"{stem}.parquet"
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise InputError("--format parquet needs pyarrow (pip install 'pumpdiag[parquet]')") from None
        if len(frame) > _CSV_CHUNK_ROWS:   # row groups of a slice each: no second copy of a large table
            return write_table_chunks(out, stem, _slices(frame), fmt)
        with atomic_path(path) as tmp:
            frame.to_parquet(tmp, index=False, use_dictionary=_dictionary_columns(frame))
        return path
    return write_csv(out / f"{stem}.csv", frame)


def figure_paths(folder: Path, stem: str) -> list[Path]:
    """The files :func:`save_figure` writes: ``stem``.png and ``stem``.pdf."""
    return [Path(folder) / f"{stem}.{ext}" for ext in ("png", "pdf")]


def save_figure(fig: Any, folder: Path, stem: str) -> list[Path]:
    """Save a matplotlib figure as PNG and PDF, each atomically: here, or, inside
    :func:`figures_in_background`, in a forked process while the caller goes on (the
    caller may close ``fig`` at once; the files are the same bytes either way)."""
    if _FIGURE_WRITERS and can_fork():
        return _FIGURE_WRITERS[-1].submit(fig, folder, stem)
    return _save_figure_now(fig, folder, stem)


def _save_figure_now(fig: Any, folder: Path, stem: str) -> list[Path]:
    out = figure_paths(folder, stem)
    for path in out:
        ext = path.suffix[1:]
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=ext, dpi=130 if ext == "png" else None, bbox_inches="tight")
    return out


def save_figures(folder: Path, figures: Iterable[tuple[Callable[[], Any], str]], parallel: bool = False) -> list[Path]:
    """Draw and save figures (:func:`save_figure`): ``figures`` are (builder, stem) pairs,
    a builder returning a matplotlib figure, which is closed once saved.

    With ``parallel`` (and where :func:`can_fork`), every figure but the first is built and
    drawn in a forked process of :func:`figures_in_background` while this process draws the
    first: drawing is Python through and through (threads would take turns), ~0.3 s a
    figure. The files are the same bytes either way; a child that fails is an error naming
    the figure.
    """
    import matplotlib.pyplot as plt

    def here(builder: Callable[[], Any], stem: str, save: Callable[..., list[Path]] = save_figure) -> list[Path]:
        fig = builder()
        try:
            return save(fig, folder, stem)
        finally:
            plt.close(fig)

    figures = list(figures)
    if not (parallel and len(figures) > 1 and can_fork()):
        return [path for builder, stem in figures for path in here(builder, stem)]
    with figures_in_background(limit=len(figures) - 1):
        others = [path for builder, stem in figures[1:] for path in _FIGURE_WRITERS[-1].start(
            lambda builder=builder, stem=stem: _save_figure_now(builder(), folder, stem), folder, stem)]
        first = here(*figures[0], save=_save_figure_now)
    return first + others


class FigureWriters:
    """Figures drawn and saved by forked processes (:class:`ForkedJob`), at most ``limit``
    at a time, while the command goes on with its numbers: drawing is Python through and
    through, and most of ``reproduce``'s time. Made by :func:`figures_in_background`."""

    def __init__(self, limit: int):
        self.limit = limit
        self.pending: list[ForkedJob] = []

    def submit(self, fig: Any, folder: Path, stem: str) -> list[Path]:
        """Save ``fig`` (built here) in a forked process."""
        return self.start(lambda: _save_figure_now(fig, folder, stem), folder, stem)

    def start(self, draw: Callable[[], Any], folder: Path, stem: str) -> list[Path]:
        """``draw()`` (which writes the figure ``stem``'s files) in a forked process, once
        fewer than ``limit`` are drawing; the files it will write."""
        while len(self.pending) >= self.limit:   # the oldest first: a core for this one
            self._finish(self.pending.pop(0))
        paths = figure_paths(folder, stem)
        self.pending.append(ForkedJob(draw, paths, f"drawing the figure {stem}"))
        return paths

    def _finish(self, job: ForkedJob) -> None:
        try:
            job.wait()
        except BaseException:
            self.cancel()
            raise

    def wait(self) -> None:
        """Every figure saved (its files this run's), or the first failure's error."""
        while self.pending:
            self._finish(self.pending.pop(0))

    def cancel(self) -> None:
        for job in self.pending:
            job.cancel()
        self.pending.clear()


#: The figure writers of the block of :func:`figures_in_background` running, if any.
_FIGURE_WRITERS: list[FigureWriters] = []


@contextlib.contextmanager
def figures_in_background(limit: int = 2) -> Iterator[None]:
    """Inside the block, :func:`save_figure` draws in forked processes (where
    :func:`can_fork`; else here, as without the block). The block ends once every figure
    is saved; a figure that failed is an error naming it. A block left by an error lets
    the figures still drawing finish (what the run wrote stays recorded, as when they are
    drawn in place) before the error goes on; one left by Ctrl-C or SIGTERM stops them. A
    forked process draws its own figures itself."""
    writers = FigureWriters(limit)
    _FIGURE_WRITERS.append(writers)
    try:
        yield
        writers.wait()
    except (KeyboardInterrupt, SystemExit):
        writers.cancel()
        raise
    except BaseException:
        with contextlib.suppress(BaseException):   # the run's own error is the one to report
            writers.wait()
        writers.cancel()
        raise
    finally:
        _FIGURE_WRITERS.remove(writers)


def can_fork() -> bool:
    """Whether a :class:`ForkedJob` can start here: on Linux, in a process that runs no
    other thread (a fork copies the calling thread only, and any lock another one held)."""
    return sys.platform.startswith("linux") and threading.active_count() == 1


class ForkedJob:
    """``job()`` in a child process forked now: files of the run written beside this
    process's work, in parallel.

    The child starts as :func:`forked_child` says, runs ``prepare()`` (imports, say) at
    once, and then ``job()``: at once, or with ``gated`` once :meth:`go` says so (a child
    forked at the start of a run imports on a core the parent leaves idle, and makes the
    run's last outputs when they can be made). The ``files`` it writes are claimed here
    before it may write them and adopted by :meth:`wait`, which raises a PumpdiagError
    with the child's message if it failed. A child whose parent dies, or that is
    cancelled, before its go exits without running ``job``. Needs :func:`can_fork`.
    """

    def __init__(self, job: Callable[[], Any], files: Iterable[Path], what: str,
                 prepare: Callable[[], Any] | None = None, gated: bool = False):
        self.files, self.what = [Path(f) for f in files], what
        self._ended: tuple[int, str] | None = None   # (exit code, message) once reaped
        if not gated:
            for path in self.files:
                claim(path)
        go_read, self._go = os.pipe()
        self._errors, error_write = os.pipe()
        self.pid = os.fork()
        if self.pid:
            os.close(go_read)
            os.close(error_write)
            if not gated:
                os.close(self._go)
                self._go = -1
            return
        code = 1   # the child: never returns, never runs the parent's exit handlers
        try:
            os.close(self._go)
            os.close(self._errors)
            forked_child()
            if prepare is not None:
                prepare()
            if not gated or os.read(go_read, 1) == b"g":
                job()
            code = 0
        except BaseException as exc:
            with contextlib.suppress(BaseException):
                os.write(error_write, f"{exc.__class__.__name__}: {exc}".encode("utf-8", "replace")[:4000])
        finally:
            os._exit(code)

    def go(self) -> None:
        """Let a gated child run its job (its files are claimed first)."""
        for path in self.files:
            claim(path)
        os.write(self._go, b"g")
        os.close(self._go)
        self._go = -1

    def _reap(self) -> tuple[int, str]:
        if self._ended is None:
            if self._go >= 0:        # never told to go: end of file, and it exits
                os.close(self._go)
                self._go = -1
            with os.fdopen(self._errors, "rb") as fh:
                message = fh.read().decode("utf-8", "replace")
            _, status = os.waitpid(self.pid, 0)
            self._ended = (os.waitstatus_to_exitcode(status), message)
        return self._ended

    def wait(self) -> list[Path]:
        """Wait for the child; the files it wrote (adopted as this run's), or a PumpdiagError."""
        code, message = self._reap()
        if code != 0:
            raise PumpdiagError(f"{self.what} failed: {message or f'its process ended with code {code}'}")
        written = [path for path in self.files if path.exists()]
        for path in written:
            adopt(path)
        return written

    def cancel(self) -> None:
        """Stop the child, whatever it is doing, and reap it (once: a child already reaped
        is left alone); the temporary files it was writing go with it."""
        if self._ended is None:
            with contextlib.suppress(OSError):
                os.kill(self.pid, 9)
            self._reap()
            for path in self.files:
                for tmp in path.parent.glob(f".{glob_escape(path.name)}.*.tmp"):
                    if _TMP_NAME.match(tmp.name):
                        tmp.unlink(missing_ok=True)


def claim(path: Path) -> None:
    """Before another process (a sweep's worker) writes ``path``: the checks of this
    process's own writes (the folder locked and marked incomplete, no foreign file replaced)."""
    run = _run_of(Path(path))
    if run is not None:
        run.before_write(Path(path))


def adopt(path: Path) -> None:
    """Record ``path``, written atomically by another process (a sweep's worker) after
    :func:`claim`, as a file of this run (listed by ``INCOMPLETE`` and the manifest)."""
    run = _run_of(Path(path))
    if run is not None:
        run.wrote(Path(path))


# ---------------------------------------------------------------- run folders

def safe_child(folder: Path, name: str) -> Path:
    """``folder / name`` for a name that came from a config or file; refuses escapes."""
    try:
        check_safe_name(name, "name")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return Path(folder) / name


#: Files pumpdiag keeps in a run folder besides the results.
LOCK_FILE = ".pumpdiag.lock"
INCOMPLETE_FILE = "INCOMPLETE"
MANIFEST_FILE = "manifest.json"
RUN_LOG = "run.log"
#: A temporary file of :func:`atomic_path` (``.<name>.<8 random characters>.tmp``).
_TMP_NAME = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp$")
#: Longest --out accepted, leaving room for the names of the files written inside.
_NAME_MAX, _PATH_MAX, _ROOM = 255, 4096, 100


def run_folder(out: Path | None, command: str, force: bool = False, results: Path = Path("results"),
               *, resume: bool = False) -> Path:
    """The folder a run writes to: ``--out`` or ``results/<command>-<UTC time>``.

    The folder must be new or empty, unless ``force`` (an earlier pumpdiag run there is
    replaced: the files its manifest lists are deleted, any other file is left alone and
    never overwritten) or ``resume`` (a killed sweep continues). It is checked here, before
    any work, for being writable, not the filesystem root, not too long a path, and not
    locked by a running pumpdiag. Nothing is created until the first file is written: then
    the folder is locked (``.pumpdiag.lock``) and marked incomplete (``INCOMPLETE``, which
    lists the files written so far) until :func:`write_manifest` writes the manifest last.
    """
    if out is None:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S")
        out = results / f"{command}-{stamp}"
        n = 1
        while out.exists():
            n += 1
            out = results / f"{command}-{stamp}-{n}"
    out = Path(out)
    if force and resume:
        raise InputError("--force and --resume contradict each other: --force replaces the run in --out, "
                         "--resume continues it; pass one")
    where = Path(os.path.abspath(out))
    if where.resolve() == Path(where.anchor):
        raise InputError(f"--out {out}: refusing to write a run into the filesystem root")
    too_long = [part for part in where.parts if len(os.fsencode(part)) > _NAME_MAX]
    if too_long:
        raise InputError(f"--out: the folder name {too_long[0][:40]}… has {len(os.fsencode(too_long[0]))} bytes; "
                         f"at most {_NAME_MAX} are allowed")
    if len(os.fsencode(str(where))) > _PATH_MAX - _ROOM:
        raise InputError(f"--out: the path has {len(os.fsencode(str(where)))} bytes; at most {_PATH_MAX - _ROOM}, "
                         "so that the files inside fit too")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    run = _Run(where, out, command, force, resume)
    run.check()
    _RUNS[:] = [r for r in _RUNS if r.folder != where]
    _RUNS.append(run)
    return out  # created by the first file written, so a run refused up front leaves nothing


def _run_of(path: Path) -> _Run | None:
    if not _RUNS:
        return None
    where = Path(os.path.abspath(path))
    for run in _RUNS:
        if where.is_relative_to(run.folder):
            return run
    return None


def forked_child() -> None:
    """What a process forked from a run does first (a sweep's worker, a :class:`ForkedJob`).

    The run folders and their locks are the parent's: it forgets them, without touching a
    file (its own writes are plain atomic writes, which the parent claims and adopts). It
    ignores Ctrl-C and takes SIGTERM's default: the parent, which gets them too, stops it.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _RUNS.clear()
    _OWN_LOCKS.clear()
    _FIGURE_WRITERS.clear()   # the parent's: this process saves its figures itself


def close_runs() -> None:
    """End every run folder of this process that no manifest finished (a refused, failed or
    interrupted run): release its lock; a folder the run created and wrote nothing into is
    removed, one it wrote into keeps its ``INCOMPLETE`` mark."""
    while _RUNS:
        _RUNS.pop().close()


class _Run:
    """The state of one run folder while a run writes to it."""

    def __init__(self, folder: Path, shown: Path, command: str, force: bool, resume: bool):
        self.folder, self.shown, self.command = folder, shown, command
        self.force, self.resume = force, resume
        self.created = not folder.exists()
        self.begun = False
        self.locked = False
        self.written: dict[str, None] = {}   # relative paths, in the order written
        self.earlier: set[str] = set()       # written by earlier pumpdiag runs here
        self.legacy = False                  # an earlier manifest that lists no files
        self.snapshot: frozenset[str] = frozenset()
        self.mutex = threading.RLock()

    # -- before any work
    def check(self) -> None:
        if self.created:
            parent = self.folder.parent
            while not parent.exists():
                parent = parent.parent
            if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
                raise InputError(f"--out {self.shown} cannot be created: {parent} is not a writable folder")
            return
        if not os.access(self.folder, os.W_OK | os.X_OK):
            raise InputError(f"--out {self.shown} is not writable")
        holder = _lock_holder(self.folder / LOCK_FILE)
        if holder is not None:
            raise InputError(f"--out {self.shown} is locked by a running pumpdiag ({holder}); wait for it to "
                             f"finish or choose another --out (if no run is writing there, delete {LOCK_FILE})")
        self.snapshot = frozenset(self._contents())
        self.earlier, self.legacy = self._earlier_files()
        if not self.snapshot:
            return
        if not (self.force or self.resume):
            shown = sorted(self.snapshot)
            listed = ", ".join(shown[:3]) + (f" and {len(shown) - 3} more" if len(shown) > 3 else "")
            state = " (an incomplete run)" if INCOMPLETE_FILE in self.snapshot else ""
            raise InputError(f"--out {self.shown} already holds files{state}: {listed}; a run folder must be new "
                             "or empty, so that two runs never mix: choose another --out, or pass --force to "
                             "replace the earlier pumpdiag run there (files it did not write are kept)"
                             + (", or --resume to continue a killed sweep" if "sweep" in self.command else ""))
        for name in ("config.yaml", MANIFEST_FILE):
            if name in self.snapshot and not self._ours(name):
                raise InputError(f"--out {self.shown}: {name} there was not written by a pumpdiag run (your own "
                                 "file?); pumpdiag will not overwrite it: choose another --out")

    def _contents(self) -> list[str]:
        """Entries of the folder that count: not the lock of a dead run, not stale temporary files."""
        names = []
        for entry in os.scandir(self.folder):
            if entry.name == LOCK_FILE or (_TMP_NAME.match(entry.name) and entry.is_file()):
                continue
            names.append(entry.name)
        return names

    def _earlier_files(self) -> tuple[set[str], bool]:
        earlier: set[str] = set()
        legacy = False
        manifest = self.folder / MANIFEST_FILE
        if manifest.is_file():
            try:
                data = json.loads(manifest.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                data = None
            if isinstance(data, dict) and "pumpdiag" in data:
                earlier.add(RUN_LOG)   # the CLI writes it after the manifest
                files = data.get("files")
                if isinstance(files, list):
                    earlier |= {f for f in files if isinstance(f, str) and _safe_relative(f)}
                else:
                    legacy = True   # written before manifests listed their files
        marker = self.folder / INCOMPLETE_FILE
        if marker.is_file():
            earlier |= set(_marker_files(marker))
            earlier |= {INCOMPLETE_FILE, RUN_LOG}
        return earlier, legacy

    def _ours(self, rel: str) -> bool:
        """May this run replace ``rel``? What it wrote, what earlier pumpdiag runs wrote, and,
        when resuming, everything (the folder is the sweep being continued)."""
        return rel in self.written or rel in self.earlier or self.legacy or self.resume

    # -- the first write
    def before_write(self, path: Path) -> None:
        with self.mutex:   # a run may write from two threads (a sweep saves its model beside the chunks)
            if not self.begun:
                self.begin()
        rel = self.rel(path)
        if path.exists() and not self._ours(rel):
            raise InputError(f"{path} exists and was not written by a pumpdiag run; pumpdiag will not overwrite "
                             "it: choose another --out")

    def begin(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock()
        self.begun = True
        try:
            now_there = frozenset(self._contents())
            if now_there - self.snapshot - {INCOMPLETE_FILE}:
                raise InputError(f"--out {self.shown}: another run wrote into the folder meanwhile "
                                 f"({', '.join(sorted(now_there - self.snapshot)[:3])}); choose another --out")
            self._remove_stale_temporaries()
            kept: list[str] = []
            manifest = self.folder / MANIFEST_FILE
            if manifest.exists() and self._ours(MANIFEST_FILE):
                manifest.unlink()   # first of all: from now on the folder is not complete
            if self.force:
                self._remove_earlier()
            elif self.resume:
                kept = sorted(f for f in self.earlier - {INCOMPLETE_FILE, MANIFEST_FILE}
                              if (self.folder / f).is_file())
            with open(self.folder / INCOMPLETE_FILE, "w", encoding="utf-8") as fh:
                fh.write(f"# pumpdiag {self.command} (pid {os.getpid()}, started {now()}): this folder is "
                         f"incomplete until {MANIFEST_FILE} is written; files written so far:\n")
                fh.writelines(f"{f}\n" for f in kept)
            os.chmod(self.folder / INCOMPLETE_FILE, 0o666 & ~_umask())
            for f in kept:
                self.written[f] = None
        except BaseException:
            self._unlock()
            self.begun = False
            raise

    def _lock(self) -> None:
        lock = self.folder / LOCK_FILE
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            except FileExistsError:
                holder = _lock_holder(lock)
                if holder is not None:
                    raise InputError(f"--out {self.shown} is locked by a running pumpdiag ({holder}); "
                                     "a second run into the same folder is refused") from None
                lock.unlink(missing_ok=True)   # a dead run's lock
                continue
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump({"pid": os.getpid(), "host": platform.node(), "command": self.command,
                           "started": now()}, fh)
            self.locked = True
            _OWN_LOCKS.add(lock)
            return
        raise InputError(f"--out {self.shown}: cannot take the folder's lock {lock}")

    def _unlock(self) -> None:
        if self.locked:
            lock = self.folder / LOCK_FILE
            lock.unlink(missing_ok=True)
            _OWN_LOCKS.discard(lock)
            self.locked = False

    def _remove_stale_temporaries(self) -> None:
        """``.tmp`` files a killed run left (the lock is ours, so no live run writes here)."""
        for root, _dirs, files in os.walk(self.folder):
            for name in files:
                if _TMP_NAME.match(name):
                    Path(root, name).unlink(missing_ok=True)

    def _remove_earlier(self) -> None:
        """--force: delete what earlier pumpdiag runs recorded writing here, nothing else."""
        folders = set()
        for rel in sorted(self.earlier):
            target = self.folder / rel
            if target.is_file() or target.is_symlink():
                target.unlink()
                folders.update(p for p in Path(rel).parents if p != Path("."))
        for rel in sorted(folders, key=lambda p: len(p.parts), reverse=True):
            with contextlib.suppress(OSError):
                (self.folder / rel).rmdir()   # only if now empty

    # -- while writing
    def rel(self, path: Path) -> str:
        return Path(os.path.abspath(path)).relative_to(self.folder).as_posix()

    def wrote(self, path: Path) -> None:
        rel = self.rel(path)
        with self.mutex:
            if rel in self.written or rel == MANIFEST_FILE:
                return
            self.written[rel] = None
            with open(self.folder / INCOMPLETE_FILE, "a", encoding="utf-8") as fh:
                fh.write(rel + "\n")

    def files(self) -> list[str]:
        """What this run wrote and is still there (a sweep deletes its chunks), and the manifest."""
        return sorted({*(f for f in self.written if (self.folder / f).is_file()), MANIFEST_FILE})

    def files_under(self, folder: Path) -> list[str]:
        """:meth:`files` inside ``folder`` (a section's folder of this run, such as
        reproduce's ``mismatch/``), relative to it, with its own manifest."""
        prefix = self.rel(Path(folder) / MANIFEST_FILE).rpartition("/")[0] + "/"
        return sorted({*(f.removeprefix(prefix) for f in self.written
                         if f.startswith(prefix) and (self.folder / f).is_file()), MANIFEST_FILE})

    # -- the end
    def finish(self) -> None:
        (self.folder / INCOMPLETE_FILE).unlink(missing_ok=True)
        self._unlock()

    def close(self) -> None:
        if not self.begun:
            return
        if self.created and not any(f for f in self.written if (self.folder / f).exists()):
            (self.folder / INCOMPLETE_FILE).unlink(missing_ok=True)
            self._unlock()
            with contextlib.suppress(OSError):
                self.folder.rmdir()
            return
        self._unlock()


_RUNS: list[_Run] = []
#: Locks this process holds, released at exit whatever happens (SIGTERM included).
_OWN_LOCKS: set[Path] = set()


@atexit.register
def _release_own_locks() -> None:
    for lock in list(_OWN_LOCKS):
        with contextlib.suppress(OSError):
            lock.unlink()


def _lock_holder(lock: Path) -> str | None:
    """Who holds ``lock``, or None if nobody does (no lock, or a dead process's)."""
    try:
        text = lock.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError:
        return "an unreadable lock"
    try:
        info = json.loads(text)
        pid, host = int(info["pid"]), str(info["host"])
    except (ValueError, KeyError, TypeError):
        # half-written by a run killed at that instant: stale once it is a few seconds old
        try:
            age = _dt.datetime.now().timestamp() - lock.stat().st_mtime
        except OSError:
            return None
        return None if age > 10 else "a lock being written"
    who = f"pid {pid} on {host}, {info.get('command', '?')} since {info.get('started', '?')}"
    if host != platform.node():
        return who   # another machine's process: cannot tell whether it lives
    if pid == os.getpid():
        return who if lock in _OWN_LOCKS else None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return who
    return who


def _marker_files(marker: Path) -> list[str]:
    try:
        lines = marker.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return []
    return [line for line in lines if line and not line.startswith("#") and _safe_relative(line)]


def _safe_relative(rel: str) -> bool:
    p = Path(rel)
    return not p.is_absolute() and ".." not in p.parts and rel not in ("", ".")


def available_memory() -> int | None:
    """Bytes this process may still allocate: MemAvailable, capped by a cgroup limit; None
    if the system does not say."""
    found = []
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max":
            used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
            found.append(max(int(limit) - used, 0))
    except (OSError, ValueError):
        pass
    if not found:
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError, AttributeError):
            return None
    return min(found)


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
    seeds, times, what the run counted, and every file it wrote. Written last, when the run
    has succeeded; it ends the run folder (its ``INCOMPLETE`` mark and lock go). The
    manifest of a section's folder inside a running run (``reproduce``'s ``mismatch/``)
    lists that folder's files and leaves the run going: its own manifest ends it."""
    for writers in _FIGURE_WRITERS:   # a manifest lists whole files: the figures still drawing first
        writers.wait()
    write_config(folder, config)
    run = _run_of(Path(folder) / MANIFEST_FILE)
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
    if run is not None:
        manifest["files"] = run.files_under(Path(folder)) if inner else run.files()
    path = write_text(Path(folder) / MANIFEST_FILE, json.dumps(manifest, indent=2, default=str) + "\n")
    if run is not None and not inner:   # the run ends with its own manifest, not with a section's
        run.finish()
        _RUNS.remove(run)
    return path


def write_config(folder: Path, config: Config) -> Path:
    return write_text(Path(folder) / "config.yaml", dump_config(config))


# ---------------------------------------------------------------- model files

def training_inputs(config: Config) -> dict[str, Any]:
    """What an SVM depends on: pump, faults (in catalogue order: class i of an SVM is
    state i), noise, filter and SVM settings, the base seed, and the single set's states.
    Nothing else of the config (seeds, schedule, plant, diagnosis, outputs) enters training."""
    relevant = config.model_dump(mode="json", include={"pump", "faults", "noise", "filter", "svm"})
    relevant["base_seed"] = config.monte_carlo.base_seed
    relevant["states"] = list(config.states)
    return relevant


def config_fingerprint(config: Config) -> str:
    """A short digest of :func:`training_inputs`, written into a model file and checked
    when it is loaded."""
    return hashlib.sha256(json.dumps(training_inputs(config)).encode()).hexdigest()[:16]


#: Largest uncompressed size and member count of a model file (a real one is a few MB).
MAX_MODEL_BYTES = 256 << 20
MAX_MODEL_MEMBERS = 100_000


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
    _check_archive_size(path)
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
    sets = payload.get("sets")
    if not isinstance(sets, dict) or not sets or not all(
            isinstance(v, dict) and isinstance(v.get("states"), list) and hasattr(v.get("model"), "predict_proba")
            for v in sets.values()):
        raise ModelFileError(f"{path} is not a pumpdiag model file (its model sets are missing or malformed)")
    _check_states(path, sets, config)
    if payload.get("fingerprint") != config_fingerprint(config):
        raise ModelFileError(
            f"{path} was trained for another configuration (pump, faults, noise, filter or svm "
            "settings differ); run `pumpdiag train-svm` with this config")
    for key, entry in sets.items():
        problem = model_problem(entry["model"], len(entry["states"]))
        if problem:
            raise ModelFileError(f"{path}: the SVM of model set {key} is not usable: {problem}; the file is damaged "
                                 "or was not written by `pumpdiag train-svm`")
    return sets


def _check_archive_size(path: Path) -> None:
    """Refuse a zip whose members would inflate beyond :data:`MAX_MODEL_BYTES` (a zip bomb)
    before anything is decompressed."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            infos = archive.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ModelFileError(f"{path} is not a skops model file ({exc.__class__.__name__})") from None
    total = sum(i.file_size for i in infos)
    if total > MAX_MODEL_BYTES or len(infos) > MAX_MODEL_MEMBERS:
        raise ModelFileError(f"{path} would inflate to {total / 2**20:,.0f} MB in {len(infos):,} members, more than "
                             f"the {MAX_MODEL_BYTES >> 20} MB a pumpdiag model file may hold; refusing to load it")


def _check_states(path: Path, sets: dict[str, Any], config: Config) -> None:
    """Each stored set's states, in order, must be the config's (class i means state i)."""
    from .experiment import single_model_set, updated_model_set

    for key, entry in sets.items():
        if key == "S0":
            expected = single_model_set(config).states
        elif key in config.faults:
            expected = updated_model_set(config, key).states
        else:
            raise ModelFileError(f"{path} holds a model set {key!r}, which is not a state of this config's catalogue "
                                 f"({', '.join(config.states)}); run `pumpdiag train-svm` with this config")
        stored = tuple(str(s) for s in entry["states"])
        if stored != tuple(expected):
            raise ModelFileError(
                f"{path}: model set {key} was trained for the states {', '.join(stored)} in that order, but this "
                f"config's are {', '.join(expected)}; class i of the SVM means state i, so it would name the wrong "
                "fault: run `pumpdiag train-svm` with this config")


def model_problem(model: Any, n_states: int) -> str | None:
    """Why a loaded SVM posterior model is not the pipeline :func:`svm.make_svm` fits (or has
    numbers it cannot use), or None: estimator types, shapes, finite numbers, classes."""
    import numpy as _np
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    from .units import CHANNELS

    n_features = len(CHANNELS)
    if not isinstance(model, Pipeline) or [name for name, _ in model.steps] != ["scale", "svm"]:
        return f"it is a {type(model).__name__}, not the scaler + calibrated SVC pipeline"
    scale, calibrated = model.named_steps["scale"], model.named_steps["svm"]
    if not isinstance(scale, StandardScaler) or not isinstance(calibrated, CalibratedClassifierCV):
        return f"its steps are {type(scale).__name__} and {type(calibrated).__name__}"

    def finite(name: str, value: Any, shape: tuple | None = None) -> str | None:
        try:
            arr = _np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            return f"{name} is not numeric"
        if shape is not None and arr.shape != shape:
            return f"{name} has shape {arr.shape}, expected {shape}"
        if not _np.isfinite(arr).all():
            return f"{name} holds NaN or infinite values"
        return None

    for name, value in (("the scaler's mean", getattr(scale, "mean_", None)), ("the scaler's scale", getattr(scale, "scale_", None))):
        problem = finite(name, value, (n_features,))
        if problem:
            return problem
    classes = _np.asarray(getattr(calibrated, "classes_", []))
    if (classes.ndim != 1 or len(classes) < 2 or not _np.issubdtype(classes.dtype, _np.integer)
            or len(set(classes.tolist())) != len(classes) or classes.min() < 0 or classes.max() >= n_states):
        return f"its classes {classes.tolist()} are not distinct state indices in 0…{n_states - 1}"
    inners = getattr(calibrated, "calibrated_classifiers_", None)
    if not inners:
        return "it holds no calibrated classifier"
    for inner in inners:
        svc = getattr(inner, "estimator", None)
        if not isinstance(svc, SVC) or svc.kernel != "rbf":
            return f"its classifier is {type(svc).__name__}, not an RBF SVC"
        sv = _np.asarray(getattr(svc, "support_vectors_", _np.zeros((0, 0))))
        if sv.ndim != 2 or sv.shape[1] != n_features or len(sv) == 0:
            return f"its support vectors have shape {sv.shape}, expected (n, {n_features})"
        k = len(svc.classes_)
        for name, value, shape in (("support vectors", sv, None), ("dual coefficients", svc.dual_coef_, (k - 1, len(sv))),
                                   ("intercepts", svc.intercept_, (k * (k - 1) // 2,)), ("γ", getattr(svc, "_gamma", None), ())):
            problem = finite(name, value, shape)
            if problem:
                return problem
        if int(_np.sum(svc.n_support_)) != len(sv):
            return "its support-vector counts do not add up"
        calibrators = getattr(inner, "calibrators", [])
        expected = 1 if len(classes) == 2 else len(classes)   # a binary problem has one sigmoid
        if len(calibrators) != expected:
            return f"it has {len(calibrators)} sigmoids for {len(classes)} classes"
        for c in calibrators:
            problem = finite("a sigmoid's parameters", [getattr(c, "a_", _np.nan), getattr(c, "b_", _np.nan)])
            if problem:
                return problem
    return None


# ---------------------------------------------------------------- measurement files

def read_measurements(path: Path, units: dict[str, str] | None = None, *, config: Config | None = None,
                      warn: Callable[[str], None] | None = None):
    """Read a CSV or Parquet measurement file and validate it (see :mod:`ingest`).

    With ``config``, each channel is also checked against the config's operating point
    (a factor 2 off is refused; more than 10 % off is a warning passed to ``warn``).
    """
    import pandas as pd

    from .ingest import validate_measurements

    path = Path(path)
    if not path.is_file():
        raise InputError(f"measurement file {'is not a file' if path.exists() else 'not found'}: {path}")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: the file is empty")
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            frame = _parquet_frame(pd.read_parquet(path), path)
        else:
            frame = _read_csv(path)
    except ImportError:
        raise InputError(f"{path}: reading Parquet needs pyarrow (pip install 'pumpdiag[parquet]')") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError, OSError) as exc:
        raise InputError(f"{path}: cannot be read as a table: {exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    nominal = None
    if config is not None:
        from . import limits
        from .pump import nominal_measurement

        nominal = nominal_measurement(config.pump)
        limits.check_memory(limits.diagnose_bytes(config, 1, steps=len(frame)), available_memory(),
                            f"{path}: diagnosing {len(frame):,} steps", "split the file into shorter runs")
    return validate_measurements(frame, str(path), units, nominal=nominal, warn=warn)


#: Columns a CSV holds as text: ids, and times (which may be ISO-8601 timestamps).
_TEXT_COLUMNS = ("run", "scenario", "seed", "true_state", "time")


def _read_csv(path: Path) -> pd.DataFrame:
    """A comma-separated table whose every row has as many fields as its header.

    pandas alone would turn extra leading fields into an index (and shift every channel
    onto its neighbour's numbers) or fill short rows with NaN, so the fields are counted
    first and a ragged row is refused, naming it.
    """
    import pandas as pd

    raw = path.read_bytes()
    _check_field_counts(raw, path)
    del raw   # the file's bytes are not needed while pandas parses it (hundreds of MB for 10,000 runs)
    frame = pd.read_csv(path, skipinitialspace=True, index_col=False,
                        dtype={c: str for c in _TEXT_COLUMNS})
    header = pd.read_csv(path, skipinitialspace=True, header=None, nrows=1, dtype=str, index_col=False).iloc[0]
    names = [own if pd.isna(name) else str(name).strip() for name, own in zip(header, frame.columns)]
    if len(header) == frame.shape[1] and len(set(names)) < len(names):
        frame.columns = names  # pandas renames a repeated q to q.1; let validation refuse it
    return frame


def _field_counts(raw: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(1-based line number, number of fields) of every non-blank line of a CSV file."""
    if b'"' in raw:   # quoted fields may hold commas or newlines: let the csv module count
        import csv
        import io as _stdio

        reader = csv.reader(_stdio.StringIO(raw.decode("utf-8")))
        rows = [(reader.line_num, len(r)) for r in reader if r]
        return (np.array([r[0] for r in rows], dtype=np.int64), np.array([r[1] for r in rows], dtype=np.int64))
    buf = np.frombuffer(raw, dtype=np.uint8)
    block = 1 << 24   # bytes scanned at a time: the masks stay small for a file of any size
    newlines = np.concatenate([np.flatnonzero(buf[lo:lo + block] == ord("\n")) + lo
                               for lo in range(0, len(buf), block)] or [np.zeros(0, dtype=np.intp)])
    starts = np.concatenate([[0], newlines + 1])
    ends = np.concatenate([newlines, [len(buf)]])
    # commas per line: the running count of commas at each line's end, differenced
    upto = np.empty(len(newlines) + 1, dtype=np.int64)
    total, done = 0, 0
    for lo in range(0, len(buf), block):
        running = np.cumsum(buf[lo:lo + block] == ord(","), dtype=np.int32)
        here = newlines[done:np.searchsorted(newlines, lo + block)]
        upto[done:done + len(here)] = total + running[here - lo]
        done += len(here)
        total += int(running[-1])
    upto[-1] = total
    commas = np.diff(upto, prepend=0)
    length = ends - starts
    cr = (length > 0) & (buf[np.maximum(ends - 1, 0)] == ord("\r"))
    blank = (length - cr) == 0
    line = np.arange(1, len(starts) + 1)
    return line[~blank], commas[~blank] + 1


def _check_field_counts(raw: bytes, path: Path) -> None:
    try:
        lines, counts = _field_counts(raw)
    except UnicodeDecodeError:
        return   # pandas names the problem
    if len(counts) < 2:
        return
    n = int(counts[0])
    bad = np.flatnonzero(counts[1:] != n)
    if not len(bad):
        return
    row = int(bad[0]) + 1
    got = int(counts[row])
    text = raw.split(b"\n")[int(lines[row]) - 1].decode("utf-8", errors="replace").strip()
    if got == n + 1 and len(bad) == len(counts) - 1 and all(c == n + 1 for c in counts[1:]) and text.endswith(","):
        hint = ": every row ends with a comma (a trailing comma adds an empty field); remove it"
    elif got > n and re.search(r"(?<![\d.])\d{1,3}(?:,\d{3})+\.\d", text):
        token = re.search(r"(?<![\d.])\d{1,3}(?:,\d{3})+\.\d+", text).group(0)
        hint = (f": {token!r} looks like a number with a thousands separator; write numbers without one "
                "(or quote them)")
    elif got > n and re.search(r"\d,\d", text) and "." not in text:
        hint = (": the numbers look like decimal commas (like 3,51); the file must use a decimal point, or "
                "be semicolon-separated with the header too")
    else:
        hint = ""
    raise InputError(f"{path}: row {row} (line {int(lines[row])}) has {got} fields but the header has {n}{hint}; "
                     "every row needs one field per column")


def _parquet_frame(frame: pd.DataFrame, path: Path) -> pd.DataFrame:
    """A Parquet table with its index (a time index included) moved into columns, so that
    it is validated like any column instead of dropped unchecked."""
    import pandas as pd

    index = frame.index
    if isinstance(index, pd.RangeIndex) and index.name is None:
        return frame
    named = [n for n in index.names if n is not None]
    if not named and isinstance(index, pd.DatetimeIndex):
        index = index.rename("time")
        named = ["time"]
    if not named:
        return frame.reset_index(drop=True)   # an unnamed row numbering carries nothing
    clash = [n for n in named if n in frame.columns]
    if clash:
        raise InputError(f"{path}: {clash[0]!r} is both the index and a column")
    return frame.set_axis(index, axis=0).reset_index()
