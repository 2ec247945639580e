"""Compiled CSV text for :func:`pumpdiag_cli.io.tablefiles.write_csv`'s column writer (numba).

The column writer formats each distinct value of a column once and joins the rows with
Python strings; on the large tables (probabilities.csv, severity.csv: millions of numbers)
Python's ``"%.10g" % v`` and the joins are most of a ``diagnose``'s time. Here the same
bytes are made by two compiled loops:

* :func:`format_floats`: ``"%.10g" % v`` of every value of a float array, as bytes. The ten
  significant digits are ``round(|v| · 10^(9−e))`` with e the decimal exponent; the product
  is one correctly rounded float operation (10^p is exact for |p| ≤ 22), so it is within
  half an ulp (< 1e-6) of the exact one and rounds the same way, except when it lies within
  4e-6 of a half-integer: those values, and any outside 1e-13 ≤ |v| < 1e32, are formatted
  by Python instead (a handful in a million). (Next to 10⁹ a wrong e by one gives the same
  digits: 10^(e+1)·(1 − δ) rounds up to 10^(e+1).)
  Python's own text is therefore the reference; a test holds the two equal.
  A value equal to the one before it (bit for bit), and a column equal to an earlier one,
  are copied instead of formatted again.
* :func:`csv_bytes`: every row's cells (numbers formatted as above, integers as ``str``
  writes them, text from a pool of each column's distinct values) joined with commas and
  line breaks into one buffer.

Without numba (or with ``PUMPDIAG_NUMBA=0``) the column writer keeps its Python path.
"""

from __future__ import annotations

import math

import numpy as np

from pumpdiag_cli import compiled

#: The number format the loops write (io's CSV_FLOAT_FORMAT).
FORMAT = "%.10g"
#: Bytes of one formatted number: sign, ten digits, point, "e", exponent sign, two digits.
WIDTH = 24
#: Exact powers of ten, 10^0 … 10^22.
_POW10 = 10.0 ** np.arange(23)
_COMPILED: dict = {}


def enabled() -> bool:
    """Whether the compiled loops run (numba there, ``PUMPDIAG_NUMBA`` not 0)."""
    return compiled.enabled()


def _format_floats(values, bits, pow10, out, lengths, fallback):     # pragma: no cover (compiled)
    """``"%.10g" % v`` of each value into ``out[i, :lengths[i]]``; ``fallback[i]`` where the
    fast digits might be off (the caller formats those). ``bits``: the values' bit patterns
    (a value equal to the one before, bit for bit, is copied: tables repeat themselves)."""
    digits = np.empty(10, dtype=np.uint8)
    for i in range(len(values)):
        v = values[i]
        pos = 0
        fallback[i] = False
        if i > 0 and bits[i] == bits[i - 1]:
            fallback[i] = fallback[i - 1]
            lengths[i] = lengths[i - 1]
            for b in range(lengths[i]):
                out[i, b] = out[i - 1, b]
            continue
        if math.isnan(v):
            out[i, 0], out[i, 1], out[i, 2] = 110, 97, 110              # nan
            lengths[i] = 3
            continue
        if math.copysign(1.0, v) < 0:
            out[i, 0] = 45                                              # -
            pos = 1
        a = abs(v)
        if a == math.inf:
            out[i, pos], out[i, pos + 1], out[i, pos + 2] = 105, 110, 102  # inf
            lengths[i] = pos + 3
            continue
        if a == 0.0:
            out[i, pos] = 48
            lengths[i] = pos + 1
            continue
        if a < 1e-13 or a >= 1e32:
            fallback[i] = True
            lengths[i] = 0
            continue
        e = math.floor(math.log10(a))
        t = 0.0
        for _ in range(3):
            p = 9 - e
            if p > 22 or p < -22:
                break
            t = a * pow10[p] if p >= 0 else a / pow10[-p]
            if t < 1e9:
                e -= 1
            elif t >= 1e10:
                e += 1
            else:
                break
        p = 9 - e
        if p > 22 or p < -22 or not (1e9 <= t < 1e10):
            fallback[i] = True
            lengths[i] = 0
            continue
        f = math.floor(t)
        d = t - f
        if abs(d - 0.5) < 4e-6:
            fallback[i] = True
            lengths[i] = 0
            continue
        n = np.uint64(f)
        if d > 0.5:
            n += np.uint64(1)
        if n == np.uint64(10_000_000_000):
            n = np.uint64(1_000_000_000)
            e += 1
        # the ten digits, from two 32-bit halves (unsigned: division by 10 is a multiply)
        hi = np.uint32(n // np.uint64(100_000))
        lo = np.uint32(n - np.uint64(hi) * np.uint64(100_000))
        for j in range(4, -1, -1):
            q = hi // np.uint32(10)
            digits[j] = hi - q * np.uint32(10)
            hi = q
            q = lo // np.uint32(10)
            digits[5 + j] = lo - q * np.uint32(10)
            lo = q
        sig = 10
        while sig > 1 and digits[sig - 1] == 0:
            sig -= 1
        if -4 <= e < 10:
            if e >= 0:
                for j in range(e + 1):
                    out[i, pos] = 48 + digits[j]
                    pos += 1
                if sig > e + 1:
                    out[i, pos] = 46
                    pos += 1
                    for j in range(e + 1, sig):
                        out[i, pos] = 48 + digits[j]
                        pos += 1
            else:
                out[i, pos], out[i, pos + 1] = 48, 46                   # 0.
                pos += 2
                for _ in range(-e - 1):
                    out[i, pos] = 48
                    pos += 1
                for j in range(sig):
                    out[i, pos] = 48 + digits[j]
                    pos += 1
        else:
            out[i, pos] = 48 + digits[0]
            pos += 1
            if sig > 1:
                out[i, pos] = 46
                pos += 1
                for j in range(1, sig):
                    out[i, pos] = 48 + digits[j]
                    pos += 1
            out[i, pos] = 101                                           # e
            out[i, pos + 1] = 45 if e < 0 else 43
            x = -e if e < 0 else e
            out[i, pos + 2] = 48 + x // 10
            out[i, pos + 3] = 48 + x % 10
            pos += 4
        lengths[i] = pos


def _format_ints(values, out, lengths):     # pragma: no cover (compiled)
    """``str(v)`` of each int64 value into ``out[i, :lengths[i]]`` (not the smallest int64)."""
    digits = np.empty(20, dtype=np.uint8)
    for i in range(len(values)):
        pos = 0
        if values[i] < 0:
            out[i, 0] = 45
            pos = 1
            u = np.uint64(-values[i])
        else:
            u = np.uint64(values[i])
        n = 0
        while True:
            q = u // np.uint64(10)
            digits[n] = u - q * np.uint64(10)
            u = q
            n += 1
            if u == np.uint64(0):
                break
        for j in range(n):
            out[i, pos + j] = 48 + digits[n - 1 - j]
        lengths[i] = pos + n


def _join_rows(kinds, dense, dense_lengths, codes, pool, starts, lengths, out):     # pragma: no cover (compiled)
    """Row i: its cells joined by "," and ended by "\\n", into ``out``; returns the bytes
    written. Column c is ``dense[i, kinds[c]]`` (its first ``dense_lengths[i, kinds[c]]``
    bytes) when kinds[c] ≥ 0, else the pool slice of text ``codes[i, −kinds[c] − 1]``."""
    pos = 0
    rows = dense.shape[0]
    cols = len(kinds)
    for i in range(rows):
        for c in range(cols):
            j = kinds[c]
            if j >= 0:
                for b in range(dense_lengths[i, j]):
                    out[pos + b] = dense[i, j, b]
                pos += dense_lengths[i, j]
            else:
                cell = codes[i, -j - 1]
                s = starts[cell]
                for b in range(lengths[cell]):
                    out[pos + b] = pool[s + b]
                pos += lengths[cell]
            out[pos] = 44 if c < cols - 1 else 10
            pos += 1
    return pos


def _kernel(name: str):
    if not _COMPILED:
        import numba

        for fn in (_format_floats, _format_ints, _join_rows):
            _COMPILED[fn.__name__] = numba.njit(cache=True, nogil=True)(fn)
    return _COMPILED[name]


def format_floats(values: np.ndarray, out: np.ndarray | None = None,
                  lengths: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``"%.10g" % v`` of every value as (bytes (n, WIDTH) uint8, lengths (n,)); into
    ``out`` / ``lengths`` (views are fine) when given."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    out = np.zeros((len(values), WIDTH), dtype=np.uint8) if out is None else out
    lengths = np.zeros(len(values), dtype=np.int64) if lengths is None else lengths
    fallback = np.zeros(len(values), dtype=np.bool_)
    _kernel("_format_floats")(values, values.view(np.int64), _POW10, out, lengths, fallback)
    for i in np.flatnonzero(fallback):
        text = (FORMAT % values[i]).encode("ascii")
        out[i, :len(text)] = np.frombuffer(text, dtype=np.uint8)
        lengths[i] = len(text)
    return out, lengths


class Table:
    """A table's columns for :func:`csv_bytes`: ``("float", values)``, ``("int", values)``
    (int64, not its smallest value) or ``("text", codes, texts)`` (code −1: the empty cell)."""

    def __init__(self, columns: list[tuple]):
        self.columns = columns
        self.rows = len(columns[0][1])
        texts = [c for c in columns if c[0] == "text"]
        encoded = [t.encode("utf-8") for c in texts for t in [*c[2], ""]]
        self.lengths = np.array([len(t) for t in encoded], dtype=np.int64)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)
        self.pool = np.frombuffer(b"".join(encoded) or b"\0", dtype=np.uint8)
        firsts = np.cumsum([0] + [len(c[2]) + 1 for c in texts[:-1]])
        # each text column's codes into the pool's entries (−1 → its own empty entry)
        self.codes = [np.where(c[1] < 0, first + len(c[2]), c[1] + first).astype(np.int64)
                      for c, first in zip(texts, firsts)]
        self.longest = [int(self.lengths[first:first + len(c[2]) + 1].max()) for c, first in zip(texts, firsts)]
        kinds, d, t = [], 0, 0
        for c in columns:
            if c[0] == "text":
                t += 1
                kinds.append(-t)
            else:
                kinds.append(d)
                d += 1
        self.kinds = np.array(kinds, dtype=np.int64)
        self.n_dense = d


def csv_bytes(table: Table, lo: int, hi: int) -> bytes:
    """Rows lo … hi−1 of the table as CSV bytes (each row ended by a line break)."""
    n = hi - lo
    dense = np.zeros((n, max(table.n_dense, 1), WIDTH), dtype=np.uint8)
    dense_lengths = np.zeros((n, max(table.n_dense, 1)), dtype=np.int64)
    j = 0
    done: list[tuple[np.ndarray, int]] = []     # (bit patterns, dense index) of the float columns so far
    for c in table.columns:
        if c[0] == "float":
            values = np.ascontiguousarray(c[1][lo:hi], dtype=np.float64)
            bits = values.view(np.int64)
            same = next((k for b, k in done if np.array_equal(b, bits)), None)
            if same is not None:   # a column equal to an earlier one (e.g. RUL in time = in steps)
                dense[:, j] = dense[:, same]
                dense_lengths[:, j] = dense_lengths[:, same]
            else:
                format_floats(values, dense[:, j], dense_lengths[:, j])
                dense_lengths[np.isnan(values), j] = 0
                done.append((bits, j))
            j += 1
        elif c[0] == "int":
            _kernel("_format_ints")(np.ascontiguousarray(c[1][lo:hi], dtype=np.int64), dense[:, j], dense_lengths[:, j])
            j += 1
    codes = (np.stack([c[lo:hi] for c in table.codes], axis=1) if table.codes
             else np.zeros((n, 1), dtype=np.int64))
    out = np.empty(n * (table.n_dense * WIDTH + sum(table.longest) + len(table.columns)), dtype=np.uint8)
    written = _kernel("_join_rows")(table.kinds, dense, dense_lengths, codes, table.pool, table.starts,
                                    table.lengths, out)
    return out[:written].tobytes()
