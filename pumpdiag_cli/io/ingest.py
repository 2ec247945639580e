"""Measurement tables from outside: validation and unit conversion, pure on DataFrames.

A table has the channels N, M, p_i, p_o, q (names as in :data:`units.CHANNELS`), and
optionally ``time`` (numbers, or ISO-8601 timestamps), ``step``, ``run`` (or pumpdiag's own
``scenario`` and ``seed``), ``true_state`` and ``ramp``. Every problem is an
:class:`InputError` that names the file, the column and, where there is one, the row (1-based
data row, as a spreadsheet shows it after the header).

Id columns (``run``, ``scenario``, ``seed``) are text: ``007`` and ``7`` are two runs. The
rows are split into runs in one pass (a stable sort by run), so a file of 10,000 runs costs
about what one long run does.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config, check_safe_name
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io.plausibility import check_plausible, mark_sensor_faults
from pumpdiag_cli.pump.faults import NORMAL
from pumpdiag_cli.units import CHANNELS, INTERNAL_UNITS, UnitError, factor

OPTIONAL = ("time", "step", "run", "scenario", "seed", "true_state", "ramp")
#: Columns read as text, never as numbers.
ID_COLUMNS = ("run", "scenario", "seed", "true_state")
#: Joins scenario and seed into one run key (a control character no id may hold).
_SEP = "\x1f"
#: Fewest steps a run needs: the filters settle over the first tens of steps.
MIN_STEPS = 30
#: Identical consecutive samples that make a stretch "stuck" without a config (its
#: ``diagnosis.stuck_steps``).
STUCK_STEPS = 10
#: Consecutive rows repeating earlier rows exactly (all five channels) that count as a
#: logger's retry rather than chance.
REPEAT_ROWS = 3


@dataclass(frozen=True)
class Run:
    """One measured run, channels in internal units."""

    run: str                        # the run id: the file's `run`, or "<scenario>_<seed>"
    scenario: str                   # the file's `scenario` (or the run id)
    seed: str                       # the file's `seed` as written ("0" without one)
    y: np.ndarray                   # (steps, 5); NaN = missing
    true_state: np.ndarray | None   # (steps,) str
    ramp: np.ndarray | None         # (steps,) in [0, 1]
    time: np.ndarray | None = None          # (steps,) float: the file's numbers, or seconds since 1970 UTC
    time_labels: np.ndarray | None = None   # (steps,) each time as the file holds it (text for a CSV)
    onset: int | None = None        # first step whose true_state is not S0 (k₀)
    ramp_steps: int | None = None   # T, from the ramp column; None: the config's schedule.ramp_steps
    sensor: tuple[str, ...] = ()    # what was marked missing, and why ("q stuck 150–399 (marked missing)")


def config_checks(config: Config | None) -> dict:
    """The keyword arguments of :func:`validate_measurements` that a config sets: its
    operating point, its states and ``diagnosis.stuck_steps``."""
    if config is None:
        return {}
    from pumpdiag_cli.pump.model import nominal_measurement

    states = [NORMAL, *config.faults, *(f"{a}+{b}" for a in config.faults for b in config.faults if a != b),
              *config.scenarios.unknown]
    return {"nominal": nominal_measurement(config.pump), "states": states,
            "stuck_steps": config.diagnosis.stuck_steps}


def validate_measurements(frame: pd.DataFrame, source: str, units: Mapping[str, str] | None = None, *,
                          nominal: np.ndarray | None = None,
                          warn: Callable[[str], None] | None = None, states: Sequence[str] | None = None,
                          stuck_steps: int = STUCK_STEPS) -> list[Run]:
    """Check a measurement table and split it into runs, converting units (SPEC §1).

    Samples no working sensor gives (more than 100× off the operating point, stuck for
    ``stuck_steps`` identical samples, clipped at a bound) are marked missing, noted in the
    run's ``sensor`` and passed to ``warn`` (:mod:`.plausibility`). With ``nominal`` (the
    config's operating point y₀, internal units), each channel's median over the healthy
    steps, and over every 100-step window, is compared with it: more than a factor 2 off is
    refused (with the unit it probably is in), more than 10 % off is passed to ``warn``. With
    ``states``, every ``true_state`` must be one of them.
    """
    if frame.empty:
        raise InputError(f"{source}: the file has no data rows")
    frame = frame.reset_index(drop=True)
    columns = [str(c).strip() for c in frame.columns]
    frame.columns = columns
    dup = sorted({c for c in columns if columns.count(c) > 1})
    if dup:
        raise InputError(f"{source}: column(s) {', '.join(dup)} appear more than once")
    missing = [c for c in CHANNELS if c not in columns]
    if missing:
        # suggest only columns that are not already a channel or a known optional column
        spare = [c for c in columns if c not in CHANNELS and c not in OPTIONAL]
        hints = []
        for c in missing:
            close = [s for s in spare if s.lower() == c.lower()] or difflib.get_close_matches(c, spare, n=1, cutoff=0.5)
            hints.append(f"{c} (did you mean {close[0]!r}?)" if close else c)
        sep = next((s for s in (";", "\t", "|") if len(columns) == 1 and s in columns[0]), None)
        note = f" (the header looks {sep!r}-separated; the file must be comma-separated)" if sep else ""
        raise InputError(f"{source}: missing channel column(s): {', '.join(hints)}; need {', '.join(CHANNELS)}{note}")
    units = dict(units or {})
    for channel in units:
        if channel not in CHANNELS:
            raise InputError(f"--units: unknown channel {channel!r}; channels are {', '.join(CHANNELS)}")
    y = np.empty((len(frame), len(CHANNELS)))
    scales = {}
    for c, name in enumerate(CHANNELS):
        unit = units.get(name, INTERNAL_UNITS[name])
        try:
            scales[name] = factor(name, unit)
        except UnitError as exc:
            raise InputError(f"--units: {exc}") from None
        y[:, c] = _channel(frame[name], name, unit, scales[name], source)
    ids = {c: _id_column(frame[c], c, source) for c in ("run", "scenario", "seed", "true_state") if c in frame}
    codes, names = _run_codes(frame, ids, source)
    order = np.argsort(codes, kind="stable")     # each run's rows together, in file order
    bounds = np.concatenate([[0], np.cumsum(np.bincount(codes, minlength=len(names)))])
    multi = "run" in ids or "seed" in ids
    labels = [f"{source}: run {n.replace(_SEP, ' seed ')}" if multi else f"{source}: run measurements" for n in names]
    times = {col: _times(frame[col], col, source) for col in ("time", "step") if col in frame}
    for col, (t, lab) in times.items():
        _check_monotonic(t, codes, order, col, source, lab)
    if not times:
        _check_repeats(y, codes, order, source)
    counts = np.diff(bounds)
    short = np.flatnonzero(counts < MIN_STEPS)
    if len(short):
        raise InputError(f"{labels[short[0]]}: {counts[short[0]]} steps, fewer than the {MIN_STEPS} the filters need to settle")
    _check_channels_per_run(y[order], bounds, labels)
    true_state = ids.get("true_state")
    if true_state is not None and states is not None:
        _check_states(true_state, states, source)
    if true_state is not None:
        normal = np.logical_or.reduceat(true_state[order] == NORMAL, bounds[:-1])
        if not normal.all():
            raise InputError(f"{labels[int(np.argmin(normal))]}: column true_state never shows the normal state "
                             f"{NORMAL}, so there is no onset to measure from")
    ramp = _ramp(frame["ramp"], source) if "ramp" in frame else None
    if nominal is not None:   # medians: a few impossible samples do not move them
        healthy = np.ones(len(y), dtype=bool) if true_state is None else true_state == NORMAL
        check_plausible(y, healthy, codes, order, bounds, labels if multi else None, nominal, units, scales,
                        source, warn)
    y, notes = mark_sensor_faults(y, codes, bounds, order, nominal, stuck_steps, labels, warn)
    time_col = "time" if "time" in times else None
    runs = []
    for r, name in enumerate(names):
        idx = order[bounds[r]:bounds[r + 1]]
        ts = true_state[idx] if true_state is not None else None
        rp = ramp[idx] if ramp is not None else None
        onset, ramp_steps = _truth(ts, rp, idx, source)
        scenario, _, seed = name.partition(_SEP)
        run_id = f"{scenario}_{seed}" if "seed" in ids else scenario
        runs.append(Run(run=run_id, scenario=scenario, seed=seed or "0", y=y[idx], true_state=ts, ramp=rp,
                        time=times[time_col][0][idx] if time_col else None,
                        time_labels=times[time_col][1][idx] if time_col else None,
                        onset=onset, ramp_steps=ramp_steps, sensor=notes[r]))
    return runs


# ---------------------------------------------------------------- columns

def _channel(raw: pd.Series, name: str, unit: str, scale: float, source: str) -> np.ndarray:
    """One channel as floats in the file's unit checked, then converted to the internal unit."""
    dtype = raw.dtype
    kind = ("boolean" if pd.api.types.is_bool_dtype(dtype) else
            "date/time" if pd.api.types.is_datetime64_any_dtype(dtype) or isinstance(dtype, pd.PeriodDtype) else
            "duration" if pd.api.types.is_timedelta64_dtype(dtype) else
            "categorical" if isinstance(dtype, pd.CategoricalDtype) else None)
    if kind is None and dtype == object:   # noqa: E721 (a numpy dtype compares equal to its type)
        typed = raw.map(lambda v: isinstance(v, (bool, np.bool_)) or hasattr(v, "year"))
        if typed.any():
            kind = "boolean or date/time"
    if kind is not None:
        raise InputError(f"{source}: column {name} holds {kind} values (dtype {dtype}); a channel must hold numbers")
    values = pd.to_numeric(raw, errors="coerce")
    if not pd.api.types.is_numeric_dtype(raw.dtype):
        bad = values.isna() & raw.notna() & (raw.astype(str).str.strip().str.lower().isin(["", "nan", "na"]) == False)  # noqa: E712
        if bad.any():
            first = bad.idxmax()
            raise InputError(f"{source}: row {first + 1}, column {name}: {raw[first]!r} is not a number")
    values = values.to_numpy(dtype=float)
    if np.isinf(values).any():
        first = int(np.argmax(np.isinf(values)))
        raise InputError(f"{source}: row {first + 1}, column {name}: infinite value")
    if np.isnan(values).all():
        raise InputError(f"{source}: column {name} has no values (all empty or NaN)")
    negative = values < 0
    if negative.any():  # checked before conversion, so the message shows the file's own number
        first = int(np.argmax(negative))
        raise InputError(f"{source}: row {first + 1}, column {name}: negative value {values[first]:g} {unit} "
                         "is physically impossible")
    with np.errstate(over="ignore"):
        converted = values * scale
    if np.isinf(converted).any():
        first = int(np.argmax(np.isinf(converted)))
        raise InputError(f"{source}: row {first + 1}, column {name}: {values[first]:g} {unit} is out of range "
                         f"(it overflows when converted to {INTERNAL_UNITS[name]})")
    return converted


def _id_column(raw: pd.Series, column: str, source: str) -> np.ndarray:
    """An id column as text, an object array (``007`` stays ``007``); an empty cell is refused."""
    if pd.api.types.is_float_dtype(raw.dtype):   # a Parquet float column: whole numbers as digits
        text = np.array(["" if math.isnan(v) else f"{v:.0f}" if float(v).is_integer() else repr(float(v))
                         for v in raw.to_numpy(dtype=float)], dtype=object)
        empty = raw.isna().to_numpy()
        codes, stripped = np.arange(len(text)), text
    elif pd.api.types.is_string_dtype(raw.dtype):
        # each distinct cell once: a file of 10,000 runs repeats its ids over millions of rows
        codes, uniques = raw.factorize()
        stripped = np.array([str(u).strip() for u in uniques.tolist()] + [""], dtype=object)
        empty = (codes < 0) | (stripped[codes] == "")
        text = stripped[codes]
    else:
        stripped = raw.astype(str).str.strip()
        empty = (raw.isna() | (stripped == "")).to_numpy(dtype=bool)
        text = stripped.to_numpy(dtype=object)
        codes, stripped = np.arange(len(text)), text
    if empty.any():
        raise InputError(f"{source}: row {int(np.argmax(empty)) + 1}, column {column}: empty cell")
    if column == "seed":
        digits = pd.Series(stripped).str.fullmatch(r"\d+").to_numpy(dtype=bool)
        whole = digits[codes]
        if not whole.all():
            first = int(np.argmin(whole))
            raise InputError(f"{source}: row {first + 1}, column seed: {text[first]!r} is not a whole number "
                             "(write seeds as digits)")
    return text


def _run_codes(frame: pd.DataFrame, ids: dict[str, np.ndarray], source: str) -> tuple[np.ndarray, list[str]]:
    """Each row's run number (0, 1, … in order of first appearance) and the run names."""
    if "run" in ids:
        codes, uniques = pd.factorize(ids["run"], sort=False)
        what = [("run", "run id")]
    elif "scenario" in ids and "seed" in ids:   # the pairs, factorized as pairs of codes
        sc, sc_names = pd.factorize(ids["scenario"])
        se, se_names = pd.factorize(ids["seed"])
        codes, first = pd.factorize(sc.astype(np.int64) * len(se_names) + se)
        uniques = [f"{sc_names[p // len(se_names)]}{_SEP}{se_names[p % len(se_names)]}" for p in first]
        what = [("scenario", "scenario")]
    else:
        return np.zeros(len(frame), dtype=np.intp), ["measurements"]
    names = [str(u) for u in uniques]
    for column, label in what:
        for name in dict.fromkeys(n.split(_SEP)[0] for n in names):
            try:
                check_safe_name(name, label)
            except ValueError as exc:
                raise InputError(f"{source}: column {column}: {exc}") from None
    return codes.astype(np.intp), names


def _times(raw: pd.Series, column: str, source: str) -> tuple[np.ndarray, np.ndarray]:
    """(values as float, the file's labels): numbers, or for ``time`` ISO-8601 timestamps
    (seconds since 1970-01-01 UTC; a timestamp without a zone is taken as UTC)."""
    labels = raw.to_numpy(dtype=object)   # as the file holds them: text for a CSV
    if pd.api.types.is_timedelta64_dtype(raw.dtype):   # a Parquet duration: seconds, not its ns
        _refuse_times(raw.isna().to_numpy(), raw, column, source, iso=False)
        seconds = (raw / pd.Timedelta(seconds=1)).to_numpy(dtype=float)
        return seconds, seconds.astype(object)
    if pd.api.types.is_datetime64_any_dtype(raw.dtype) and column == "time":
        stamps = pd.to_datetime(raw, utc=True)
        labels = np.array([v.isoformat() if not pd.isna(v) else "" for v in raw], dtype=object)
    else:
        values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
        failed = np.isnan(values)
        if not failed.any() or column != "time" or pd.api.types.is_numeric_dtype(raw.dtype):
            _refuse_times(failed, raw, column, source, iso=False)
            return values, labels
        stamps = pd.to_datetime(raw.astype(str).str.strip(), format="ISO8601", utc=True, errors="coerce")
        if stamps.isna().to_numpy().sum() > failed.sum():  # mostly numbers: name the first that is not
            _refuse_times(failed, raw, column, source, iso=False)
    _refuse_times(stamps.isna().to_numpy(), raw, column, source, iso=True)
    seconds = ((stamps - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1)).to_numpy(dtype=float)
    return seconds, labels


def _refuse_times(failed: np.ndarray, raw: pd.Series, column: str, source: str, iso: bool) -> None:
    if failed.any():
        first = int(np.argmax(failed))
        cell = raw.iloc[first]
        what = "empty cell" if pd.isna(cell) or str(cell).strip() == "" else (
            f"{cell!r} is not a number" + (" nor an ISO-8601 time" if iso else ""))
        raise InputError(f"{source}: row {first + 1}, column {column}: {what}")


#: An ISO-8601 time that names its zone (Z or an offset).
_ZONED = re.compile(r"(Z|[+-]\d\d(:?\d\d)?)$")


def _check_monotonic(t: np.ndarray, codes: np.ndarray, order: np.ndarray, column: str, source: str,
                     labels: np.ndarray | None = None) -> None:
    """Within each run, ``t`` must strictly increase."""
    ts = t[order]
    same = codes[order][1:] == codes[order][:-1]
    d = np.diff(ts)
    for bad, what in ((same & (d == 0), "duplicate"), (same & (d < 0), "backwards")):
        if bad.any():
            i = int(np.argmax(bad)) + 1
            row = int(order[i]) + 1
            label = labels[order[i]] if labels is not None else None
            hint = ""
            if isinstance(label, str) and not _is_number(label) and not _ZONED.search(label.strip()):
                hint = (f" ({label.strip()!r} names no time zone: local times repeat an hour when daylight saving "
                        "ends; write the times with their offset, like 2024-10-27T02:30:00+01:00, or in UTC)")
            if what == "duplicate":
                raise InputError(f"{source}: row {row}, column {column}: duplicate {column} {ts[i]:g}{hint}")
            raise InputError(f"{source}: row {row}, column {column}: {column} goes backwards (not monotonic){hint}")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_repeats(y: np.ndarray, codes: np.ndarray, order: np.ndarray, source: str) -> None:
    """Without a time column, :data:`REPEAT_ROWS` or more consecutive rows of a run that
    repeat earlier rows exactly (every channel) are a logger's retry, not new steps."""
    ys = y[order]
    complete = ~np.isnan(ys).any(axis=1)
    frame = pd.DataFrame(ys).assign(run=codes[order])
    repeat = frame.duplicated(keep="first").to_numpy() & complete
    if repeat.sum() < REPEAT_ROWS:
        return
    d = np.diff(np.concatenate([[0], repeat.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    long = np.flatnonzero(ends - starts >= REPEAT_ROWS)
    if not len(long):
        return
    a, b = int(starts[long[0]]), int(ends[long[0]]) - 1
    first = frame.groupby(list(frame.columns), sort=False).ngroup().to_numpy()
    source_row = int(np.flatnonzero(first == first[a])[0])
    rows = order[[a, b, source_row]] + 1
    more = f" (and {len(long) - 1} more such block(s))" if len(long) > 1 else ""
    raise InputError(f"{source}: rows {rows[0]}–{rows[1]} repeat rows {rows[2]}–{rows[2] + b - a} exactly (every "
                     f"channel){more}: a logger's retry written twice? Remove the repeated rows, or add a time "
                     "column so that repeats are found by their time")


def _check_states(true_state: np.ndarray, states: Sequence[str], source: str) -> None:
    """Every ``true_state`` is a state of the config (S0, a catalogue key, a pair, an unknown fault)."""
    valid = set(states)
    codes, uniques = pd.factorize(true_state)
    bad = [i for i, u in enumerate(uniques) if u not in valid]
    if not bad:
        return
    value = uniques[bad[0]]
    row = int(np.argmax(codes == bad[0])) + 1
    norm = {re.sub(r"(?<=[A-Z])0+(?=\d)", "", s.upper()): s for s in states}
    close = norm.get(re.sub(r"(?<=[A-Z])0+(?=\d)", "", str(value).strip().upper()))
    hint = f"; did you mean {close}?" if close else ""
    shown = [s for s in states if "+" not in s]
    raise InputError(f"{source}: row {row}, column true_state: {value!r} is not a state of the config{hint} "
                     f"(states: {', '.join(shown)}, and pairs like {shown[1] if len(shown) > 1 else 'S1'}+…)")


def _check_channels_per_run(y: np.ndarray, bounds: np.ndarray, labels: list[str]) -> None:
    """Every run needs at least two different values of every channel (y sorted by run)."""
    starts = bounds[:-1]
    present = ~np.isnan(y)
    count = np.add.reduceat(present, starts, axis=0)
    lo = np.fmin.reduceat(y, starts, axis=0)
    hi = np.fmax.reduceat(y, starts, axis=0)
    bad = (count < 2) | (lo == hi)
    if not bad.any():
        return
    r = int(np.argmax(bad.any(axis=1)))
    c = int(np.argmax(bad[r]))
    name, steps = CHANNELS[c], int(bounds[r + 1] - bounds[r])
    if count[r, c] == 0:
        raise InputError(f"{labels[r]}: column {name} has no values in this run")
    if count[r, c] == 1:
        raise InputError(f"{labels[r]}: column {name} has a single value in {steps} steps: too little to filter")
    raise InputError(f"{labels[r]}: column {name} is constant ({lo[r, c]:g} {INTERNAL_UNITS[name]}): "
                     "a stuck or unfilled sensor channel")


def _ramp(raw: pd.Series, source: str) -> np.ndarray:
    ramp = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
    if np.isnan(ramp).any():
        first = int(np.argmax(np.isnan(ramp)))
        raise InputError(f"{source}: row {first + 1}, column ramp: not a number")
    outside = (ramp < 0) | (ramp > 1)
    if outside.any():
        first = int(np.argmax(outside))
        raise InputError(f"{source}: row {first + 1}, column ramp: {ramp[first]:g} is outside 0…1 "
                         "(the fault's severity, 0 healthy, 1 the full fault)")
    return ramp


def _truth(true_state: np.ndarray | None, ramp: np.ndarray | None, idx: np.ndarray,
           source: str) -> tuple[int | None, int | None]:
    """Onset k₀ from ``true_state`` (the first step that is not S0) and T from ``ramp``,
    which must agree: 0 before the onset, above 0 after it (its first step may be 0, for a
    ramp written from 0 to 1 over T + 1 steps), so that T counts the ramp's steps either way."""
    if true_state is None:
        return None, None
    abnormal = np.flatnonzero(true_state != NORMAL)
    if len(abnormal) == 0:
        return None, None
    onset = int(abnormal[0])
    if ramp is None:
        return onset, None
    early = np.flatnonzero(ramp[:onset] > 0)
    if len(early):
        k = int(early[0])
        raise InputError(f"{source}: row {int(idx[k]) + 1}, column ramp: {ramp[k]:g} before the onset (true_state "
                         f"leaves {NORMAL} at row {int(idx[onset]) + 1}); the ramp must be 0 while the pump is normal")
    after = ramp[onset:]
    zero = np.flatnonzero(after[1:] == 0)
    if len(zero):
        k = onset + 1 + int(zero[0])
        raise InputError(f"{source}: row {int(idx[k]) + 1}, column ramp: 0 although true_state is "
                         f"{true_state[k]} there; the ramp must grow from the onset (row {int(idx[onset]) + 1}) on")
    first = 0 if after[0] > 0 else 1          # the ramp's first step with a share of the fault
    full = np.flatnonzero(after >= 1)
    if len(full):
        return onset, max(int(full[0]) - first + 1, 1)
    rising = np.flatnonzero(after > 0)
    if len(rising) >= 2 and after[rising[-1]] > after[rising[0]]:
        slope = (after[rising[-1]] - after[rising[0]]) / (rising[-1] - rising[0])
        return onset, max(int(round(1.0 / slope)), 1)
    return onset, None
