"""Lines of a stream as samples: CSV with a header, or JSON lines (pure).

A CSV stream's first line is its header (the columns of a measurement file: the channels
N, M, p_i, p_o, q, optionally ``time`` and the pump's key ``pump`` or ``run``); a line that
starts with ``{`` is a JSON object with the same names as keys. Channels are converted to
the internal units with the factors of ``--units`` / ``input_units``, as files are.

Nothing here raises on bad input: a line that cannot be read is a :class:`Record` with a
``problem`` (the sample is dropped), a channel that is missing, not a number, negative or
infinite is left out of the sample (NaN, as an empty cell of a file) and named in
``channels_dropped``.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import re
from typing import NamedTuple

import numpy as np

from pumpdiag_cli.units import CHANNELS

#: The columns that name a sample's pump, in order of preference.
PUMP_KEYS = ("pump", "run")
DEFAULT_PUMP = "pump"
_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")


class Record(NamedTuple):
    """One line read: a sample, or a problem that drops it."""

    pump: str | None          # None when the line did not say (or could not be read)
    time: float | None        # seconds (ISO-8601) or the stream's own number; None: no time given
    label: object             # the time as the stream wrote it (None without one)
    y: np.ndarray | None      # (5,) internal units, NaN = missing
    problem: str | None = None          # why the whole sample is dropped
    channels_dropped: str | None = None  # channels left out, with the reason


def iso_seconds(text: str) -> float:
    """Seconds since 1970-01-01 UTC of an ISO-8601 time (without a zone: UTC)."""
    stamp = _dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=_dt.UTC)
    return stamp.timestamp()


def _time(value) -> tuple[float | None, str | None]:
    """(seconds, problem) of a time cell: a number, or ISO-8601 text."""
    if isinstance(value, bool):
        return None, f"time {value!r} is not a number nor an ISO-8601 time"
    if isinstance(value, (int, float)):
        v = float(value)
        return (v, None) if math.isfinite(v) else (None, f"time {value!r} is not finite")
    text = str(value).strip()
    if not text:
        return None, "time is empty"
    try:
        v = float(text)
        return (v, None) if math.isfinite(v) else (None, f"time {text!r} is not finite")
    except ValueError:
        pass
    try:
        return iso_seconds(text), None
    except ValueError:
        return None, f"time {text!r} is not a number nor an ISO-8601 time"


def _channels(values: list, factors: np.ndarray) -> tuple[np.ndarray, str | None]:
    """The five channels (internal units, NaN where missing or bad) and what was left out."""
    try:   # the usual sample: five numbers, all finite and not negative
        numbers = [float(v) for v in values if not isinstance(v, bool)]
        if len(numbers) == len(CHANNELS) and min(numbers) >= 0.0 and math.isfinite(sum(numbers)):
            return np.array(numbers) * factors, None
    except (TypeError, ValueError):
        pass
    y = np.full(len(CHANNELS), np.nan)
    bad = []
    for c, v in enumerate(values):
        if v is None or (isinstance(v, str) and not v.strip()):
            bad.append(f"{CHANNELS[c]} missing")
            continue
        if isinstance(v, bool):
            bad.append(f"{CHANNELS[c]} {v!r} is not a number")
            continue
        try:
            number = float(v)
        except (TypeError, ValueError):
            bad.append(f"{CHANNELS[c]} {v!r} is not a number")
            continue
        if math.isnan(number):
            bad.append(f"{CHANNELS[c]} missing")
        elif math.isinf(number):
            bad.append(f"{CHANNELS[c]} infinite")
        elif number < 0:
            bad.append(f"{CHANNELS[c]} negative ({number:g})")
        else:
            y[c] = number * factors[c]
    return y, ("; ".join(bad) if bad else None)


def _pump(value) -> tuple[str | None, str | None]:
    text = str(value).strip() if value is not None else ""
    if not text:
        return None, "the pump is empty"
    if not _SAFE.match(text):
        return None, f"pump {text[:40]!r} is not a safe name (letters, digits, _ . + -; at most 64)"
    return text, None


class Parser:
    """Reads lines; holds the CSV header once seen (``header``, kept in a checkpoint)."""

    def __init__(self, factors: np.ndarray, header: list[str] | None = None, pump: str | None = None):
        self.factors = np.asarray(factors, dtype=float)
        self.header = header
        self.pump = pump   # the pump of lines that name none (a topic per pump)
        self._layout = None if header is None else self._columns(header)
        self._pumps: dict[str, str] = {}   # pump cells already found safe → the pump


    def _columns(self, header: list[str]):
        index = {name: i for i, name in enumerate(header)}
        channels = [index.get(c) for c in CHANNELS]
        key = next((index[k] for k in PUMP_KEYS if k in index), None)
        return channels, key, index.get("time"), len(header)

    def parse(self, line: str) -> Record | None:
        """One line (without its newline); None for a blank line or the header."""
        text = line.strip()
        if not text:
            return None
        if text.startswith("{"):
            return self._json(text)
        if self.header is None:
            fields = [f.strip() for f in text.split(",")]
            missing = [c for c in CHANNELS if c not in fields]
            if missing:
                return Record(None, None, None, None, f"the CSV header lacks channel(s) {', '.join(missing)} "
                                                       f"(header: {text[:80]!r})")
            self.header = fields
            self._layout = self._columns(fields)
            return None
        fields = text.split(",")
        channels, key, time_col, width = self._layout
        if len(fields) != width:
            return Record(None, None, None, None, f"malformed line: {len(fields)} fields, the header has {width}")
        pump, problem = _pump(fields[key]) if key is not None else (self.pump or DEFAULT_PUMP, None)
        if problem:
            return Record(None, None, None, None, problem)
        t, label = None, None
        if time_col is not None:
            label = fields[time_col].strip()
            t, problem = _time(label)
            if problem:
                return Record(pump, None, label, None, problem)
        y, dropped = _channels([fields[i] if i is not None else None for i in channels], self.factors)
        return Record(pump, t, label, y, None, dropped)

    def parse_many(self, lines: list[str]) -> list[Record]:
        """:meth:`parse` of each line (the blank lines and the header left out), the usual
        block — CSV rows of the header's width, every time and channel a finite number and
        no channel negative — split and converted in bulk, with the same values; any other
        block line by line."""
        fast = self._block(lines) if self._layout is not None and len(lines) > 1 else None
        if fast is not None:
            return fast
        return [r for r in map(self.parse, lines) if r is not None]

    def _block(self, lines: list[str]) -> list[Record] | None:
        channels, key, time_col, width = self._layout
        if None in channels or any(not line or line[0] in "{ \t" or line[-1] in " \t" for line in lines):
            return None
        cells = ",".join(lines).split(",")
        n = len(lines)
        if len(cells) != width * n:
            return None
        try:
            y = np.array([list(map(float, cells[c::width])) for c in channels]).T
            if time_col is not None:
                labels = [c.strip() for c in cells[time_col::width]]
                times = list(map(float, labels))
                if not math.isfinite(sum(times)):
                    return None
            else:
                labels = times = [None] * n
        except ValueError:
            return None
        if not (np.isfinite(y).all() and (y >= 0.0).all()):
            return None
        if key is None:
            pumps = [self.pump or DEFAULT_PUMP] * n
        else:
            known = self._pumps
            pumps = [known.get(c) for c in cells[key::width]]
            if None in pumps:
                for i, c in enumerate(cells[key::width]):
                    if pumps[i] is None:
                        pump, problem = _pump(c)
                        if problem:
                            return None
                        known[c] = pumps[i] = pump
        y = y * self.factors
        return [Record(pump, t, label, row, None, None) for pump, t, label, row in zip(pumps, times, labels, y)]

    def _json(self, text: str) -> Record:
        try:
            data = json.loads(text)
        except ValueError as exc:
            return Record(None, None, None, None, f"malformed JSON: {exc.msg} at character {exc.pos}")
        if not isinstance(data, dict):
            return Record(None, None, None, None, "malformed JSON: not an object")
        raw = next((data[k] for k in PUMP_KEYS if k in data), None)
        pump, problem = _pump(raw) if raw is not None else (self.pump or DEFAULT_PUMP, None)
        if problem:
            return Record(None, None, None, None, problem)
        t, label = None, None
        if "time" in data:
            label = data["time"]
            t, problem = _time(label)
            if problem:
                return Record(pump, None, label, None, problem)
        y, dropped = _channels([data.get(c) for c in CHANNELS], self.factors)
        return Record(pump, t, label, y, None, dropped)
