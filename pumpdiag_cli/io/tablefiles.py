"""Tables to files: CSV with a fixed float format (equal numbers, equal bytes), Parquet,
and tables written in chunks or blocks.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io.runfolder import atomic_path

if TYPE_CHECKING:   # pandas is imported where a table is read (a sweep's workers write without it)
    import pandas as pd


def write_csv(path: Path, frame: pd.DataFrame) -> Path:
    """CSV with a fixed float format, so equal numbers give equal bytes on any machine.

    The bytes are pandas' ``to_csv(index=False, float_format="%.10g", lineterminator="\\n")``;
    a frame of plain columns (floats, integers, booleans, text without commas, quotes or line
    breaks) is written by :func:`_csv_columns` / :func:`_csv_rows`, which format each distinct
    value of a column once, about ten times faster on the large tables, and
    :data:`_CSV_CHUNK_ROWS` rows at a time (a large frame's numbers and rows by the compiled
    loops of :mod:`pumpdiag_cli.io.csvtext` when numba is there: the same bytes, ~3× faster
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
    from pumpdiag_cli.io import csvtext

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
    ``compiled``: a :class:`pumpdiag_cli.io.csvtext.Table` instead, whose numbers the compiled
    loops format (the same text; numbers are not factorized)."""
    import pandas as pd

    from pumpdiag_cli.io import csvtext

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
    from pumpdiag_cli.io import csvtext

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


