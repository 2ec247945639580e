"""Measurement files (CSV or Parquet) read and checked before they are validated (:mod:`.ingest`).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.experiments.limits import available_memory

if TYPE_CHECKING:   # pandas is imported where a table is read (a sweep's workers write without it)
    import pandas as pd


# ---------------------------------------------------------------- measurement files

def read_measurements(path: Path, units: dict[str, str] | None = None, *, config: Config | None = None,
                      warn: Callable[[str], None] | None = None):
    """Read a CSV or Parquet measurement file and validate it (see :mod:`ingest`).

    With ``config``, each channel is also checked against the config's operating point
    (a factor 2 off is refused; more than 10 % off is a warning passed to ``warn``).
    """
    import pandas as pd

    from pumpdiag_cli.io.ingest import config_checks, validate_measurements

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
    if config is not None:
        from pumpdiag_cli.experiments import limits

        limits.check_memory(limits.diagnose_bytes(config, 1, steps=len(frame)), available_memory(),
                            f"{path}: diagnosing {len(frame):,} steps", "split the file into shorter runs")
    return validate_measurements(frame, str(path), units, warn=warn, **config_checks(config))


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
    _check_format(raw, path)
    _check_field_counts(raw, path)
    del raw   # the file's bytes are not needed while pandas parses it (hundreds of MB for 10,000 runs)
    frame = pd.read_csv(path, skipinitialspace=True, index_col=False,
                        dtype={c: str for c in _TEXT_COLUMNS})
    header = pd.read_csv(path, skipinitialspace=True, header=None, nrows=1, dtype=str, index_col=False).iloc[0]
    names = [own if pd.isna(name) else str(name).strip() for name, own in zip(header, frame.columns)]
    if len(header) == frame.shape[1] and len(set(names)) < len(names):
        frame.columns = names  # pandas renames a repeated q to q.1; let validation refuse it
    return frame


def _check_format(raw: bytes, path: Path) -> None:
    """Refuse, saying what it is, a file that is not a plain UTF-8 comma-separated table."""
    head = raw[:4]
    if head[:2] == b"\x1f\x8b":
        raise InputError(f"{path}: the file is gzip-compressed (it starts with the bytes 1f 8b); decompress it "
                         "(gunzip) or name it .csv.gz")
    if head == b"PAR1":
        raise InputError(f"{path}: the file is a Parquet file (it starts with PAR1); name it .parquet")
    if head[:2] in (b"\xff\xfe", b"\xfe\xff") or b"\x00" in raw[:4096]:
        raise InputError(f"{path}: the file is UTF-16 encoded (a byte-order mark or NUL bytes); save it as "
                         "UTF-8 (in Excel: CSV UTF-8)")
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise InputError(f"{path}: line {line} is not UTF-8 (byte {raw[exc.start]:#04x}, perhaps Latin-1 or "
                         "Windows-1252 text); save the file as UTF-8") from None
    if b"\r" in raw and b"\n" not in raw:
        raise InputError(f"{path}: the lines end with a carriage return only (CR, old Mac style); save the file "
                         "with LF or CRLF line endings")
    first = raw.split(b"\n", 1)[0].strip().lower()
    if first.startswith(b"sep="):
        raise InputError(f"{path}: line 1 {first.decode()!r} is Excel's separator hint, not the header; "
                         "delete that line (the header must be the first line)")
    starts = np.concatenate([[0], np.flatnonzero(np.frombuffer(raw, dtype=np.uint8) == ord("\n")) + 1])
    starts = starts[starts < len(raw)]
    comment = np.frombuffer(raw, dtype=np.uint8)[starts] == ord("#")
    if comment.any():
        line = int(np.argmax(comment)) + 1
        raise InputError(f"{path}: line {line} is a comment (it starts with #); a measurement file holds no "
                         "comments: delete the comment lines")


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
    whole = raw.split(b"\n")[int(lines[row]) - 1].decode("utf-8", errors="replace")
    text = whole.strip()
    if not text:
        raise InputError(f"{path}: line {int(lines[row])} holds only spaces or tabs; delete the blank lines")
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
