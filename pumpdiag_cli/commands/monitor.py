"""`pumpdiag monitor`: the streaming diagnosis of :mod:`pumpdiag_cli.monitor` on stdin, a
followed file or an MQTT broker, with events on stdout, the SQLite history and ``--state``
checkpoints; ``--report`` prints each pump's state from a history."""

from __future__ import annotations

import json
import math
import os
import signal
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from pumpdiag_cli.commands.common import Log, load_or_train, quiet
from pumpdiag_cli.config import ALPHA_METHODS, Config, method_label, method_names
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.monitor import candidates, severity, sources, state
from pumpdiag_cli.monitor import events as ev
from pumpdiag_cli.monitor import methods as streamed
from pumpdiag_cli.monitor.history import History, event_key, report
from pumpdiag_cli.monitor.parse import Parser
from pumpdiag_cli.monitor.stream import ACTIVE, PENDING, Core, Fleet, advance
from pumpdiag_cli.report.verdict_text import fit_text
from pumpdiag_cli.units import CHANNELS, INTERNAL_UNITS, UnitError, factor

#: PUMPDIAG_MONITOR_KILL_AFTER=N: SIGKILL this process right after the batch that takes the
#: N-th record (its events written and printed, no checkpoint after it): the tests' kill points.
KILL_ENV = "PUMPDIAG_MONITOR_KILL_AFTER"
#: With --state over MQTT a message is acknowledged only once a checkpoint holds it; one is
#: written when the messages held reach half the source's window or have waited this long [s].
HOLD_SECONDS = 1.0


def event_methods(core_labels: list[tuple[str, float]], wanted: list[str] | None,
                  reported: tuple[str, float] = ("SVM-MM", float("nan"))) -> list[int]:
    """Indices of ``--method`` values (a label as the stream has it: MM, SVM, SVM-MM(0.95),
    IMM, log-linear(0.95), chi2, CUSUM, GLR-mean, GLR-ramp; a family's name alone, at the
    first α_p; GLR = both GLRs; any case; all = every method streamed); without any, the
    verdict line's method (``diagnosis.verdict_method``) where the stream has it, else
    SVM-MM at the first α_p."""
    if not wanted:
        return [core_labels.index(reported)] if reported in core_labels else [2]
    labels = [method_label(m, a) for m, a in core_labels]
    out: list[int] = []
    for w in wanted:
        w = w.strip()
        if w == "all":
            return list(range(len(labels)))
        if w in labels:
            out.append(labels.index(w))
            continue
        try:
            names = [] if w.endswith(")") else method_names([w])
        except ValueError:
            names = []
        found = [next((j for j, (m, _) in enumerate(core_labels) if m == name), None) for name in names]
        if not found or None in found:
            families = sorted({m for m, _ in core_labels if m in ALPHA_METHODS})
            raise InputError(f"--method {w!r}: choose from {', '.join(['all', *families, *labels])}")
        out += found
    return list(dict.fromkeys(out))


def input_factors(config: Config, units: dict[str, str] | None) -> np.ndarray:
    """Each channel's factor from the stream's units (``input_units``, then ``units``) to internal units."""
    chosen = {**config.input_units, **(units or {})}
    try:
        return np.array([factor(c, chosen.get(c, INTERNAL_UNITS[c])) for c in CHANNELS])
    except UnitError as exc:
        raise InputError(f"--units: {exc}") from None


def text_line(e: dict) -> str:
    """``--format text``: one line a person reads."""
    when = e["time"] if e["time"] is not None else (f"step {e['step']}" if e["step"] is not None else "-")
    head = f"{when} {e['pump'] or '-'} {e['event']}"
    if e["event"] in ev.ALARM_EVENTS:
        return f"{head} [{_label(e)}] {e['previous']} → {e['state']} ({e['state_name']}, p = {e['p']:.3f})"
    if e["event"] == "status":
        held = ", ".join(f"{k}: {v['state']} (p = {v['p']:.3f})" for k, v in e["held"].items())
        return f"{head} step {e['step']}: {held}; {e['samples_dropped']} dropped"
    if e["event"] == "severity":
        return f"{head} [{_label(e)}] " + severity.text(e)
    if e["event"] == "candidates":
        return f"{head} [{_label(e)}] " + candidates.text(e)
    if e["event"] == "model_fit":   # as diagnose's verdict line says it
        row = SimpleNamespace(**{f"model_fit_{k}": v for k, v in e.items()})
        row.model_fit_statistic = float("nan") if e["statistic"] is None else e["statistic"]
        row.model_fit_offset = float("nan") if e["offset"] is None else e["offset"]
        return f"{head} [{_label(e)}] step {e['step']}: " + fit_text(row).removeprefix("; ")
    rest = {k: v for k, v in e.items() if k not in ("event", "pump", "seq", "step", "time")}
    return f"{head} " + "; ".join(f"{k} {v}" for k, v in rest.items())


def _label(e: dict) -> str:
    return method_label(e["method"], e["alpha_p"])


def _pump_rows(core: Core, fleet: Fleet, touched: set[int]) -> list[tuple]:
    rows = []
    for slot in sorted(touched):
        held = {core.label(j): {"state": "unknown" if fleet.held[slot, j] < 0 else core.states[fleet.held[slot, j]],
                                "p": float(fleet.held_p[slot, j])} for j in core.event_methods}
        status = {PENDING: "checking units", ACTIVE: "active"}.get(int(fleet.status[slot]), "refused (wrong units)")
        t = fleet.last_time[slot]
        rows.append((fleet.ids[slot], fleet.seq - 1, int(fleet.steps[slot]), None if np.isnan(t) else repr(float(t)),
                     json.dumps(held), int(fleet.alarms[slot]), int(fleet.dropped[slot]), int(fleet.misfit[slot]),
                     status))
    return rows


class _Stop:
    """SIGTERM / SIGINT set a flag; the loop stops between batches and checkpoints."""

    def __init__(self):
        self.signal: int | None = None
        self._previous = {}

    def __call__(self) -> bool:
        return self.signal is not None

    def __enter__(self):
        def handler(signum, frame):
            self.signal = signum

        for s in (signal.SIGTERM, signal.SIGINT):
            self._previous[s] = signal.signal(s, handler)
        return self

    def __exit__(self, *exc):
        for s, h in self._previous.items():
            signal.signal(s, h)


def run_monitor(*, config: Config, source: str, model: Path | None = None, follow: bool = False,
                state_dir: Path | None = None, history: Path | None = None, methods: list[str] | None = None,
                units: dict[str, str] | None = None, fmt: str = "json", alarms_only: bool = False,
                idle_exit: float = 0.0, topic: str = "pumpdiag/+/samples", client_id: str = "pumpdiag-monitor",
                emit: Callable[[str], None] = print, flush: Callable[[], None] = lambda: None,
                log: Log = quiet) -> int:
    """Diagnose a stream until it ends or a signal comes; returns the records read.

    ``source``: ``-`` (stdin), a file (with ``follow``), or ``mqtt://host:port`` (``topic``).
    Events go to ``emit`` as JSON lines (``fmt`` json) or text, one call per event, and
    ``flush`` is called after each batch's events; ``alarms_only`` keeps the alarm events.
    With ``state_dir`` a checkpoint is written every ``monitor.checkpoint_every`` records, at
    the end and on SIGTERM/SIGINT, and a restart continues from it. The history
    (``history``, default ``<state_dir>/history.sqlite``) holds every event."""
    if fmt not in ("json", "text"):
        raise InputError(f"--format {fmt!r}: choose json or text")
    if source != "-" and not source.startswith("mqtt://") and not follow and not Path(source).is_file():
        raise InputError(f"--source {source}: not a file (use - for stdin, --follow for a file still being written)")
    factors = input_factors(config, units)
    with tempfile.TemporaryDirectory(prefix="pumpdiag-monitor-") as scratch:
        models = load_or_train(config, model, Path(state_dir or scratch), log)
    try:
        extra = streamed.extra_names(config, methods)
    except ValueError as exc:
        raise InputError(f"--method: {exc}") from None
    core = Core(config, models["S0"], None, extra)
    core.event_methods = event_methods(core.labels, methods, config.diagnosis.reported())
    # a stream has no run whose median Δt would be the nominal step (diagnose's time column)
    log("note: monitor's filters count samples (each one nominal step): a time column's gaps do not "
        "scale Q as they do in diagnose --measurements"
        + ("; a RUL's time is its steps × the pump's mean Δt so far" if config.prognosis.write else ""))
    fleet, header, position = Fleet.empty(core), None, {}
    if state_dir is not None:
        loaded = state.load(state_dir, core)
        if loaded is not None:
            fleet, header, position = loaded
            log(f"resuming from {Path(state_dir) / state.FILE}: {len(fleet.ids)} pump(s), {fleet.seq} records read")
    if history is None and state_dir is not None:
        history = Path(state_dir) / "history.sqlite"
    store = History(history, core.states, config.monitor.history_probabilities) if history else None
    printed_upto = store.last_seq() if store is not None else -1
    parser = Parser(factors, header)
    _warm_up(core)
    kill_after = int(os.environ.get(KILL_ENV, "0") or 0)
    every = config.monitor.checkpoint_every
    next_checkpoint = fleet.seq + every
    stale_after = config.monitor.stale_after
    last_seen: dict[int, float] = {}
    stale: set[int] = set()
    log(f"watching {source}" + (f" (topic {topic})" if source.startswith("mqtt://") else ""))
    with _Stop() as stop:
        chunks = _open(source, follow, position, idle_exit, stop, topic, client_id, log, config.monitor.batch_records)
        # with --state, a broker's messages are acknowledged once a checkpoint holds them: a
        # SIGKILL before it leaves them unacknowledged, and the broker sends them again
        hold = state_dir is not None and getattr(chunks, "window", 0) > 0
        held: list = []
        bound = max(1, getattr(chunks, "window", 0) // 2)
        since = 0.0

        def checkpoint(where: dict) -> None:
            state.save(state_dir, core, fleet, parser.header, where)
            for taken in held:
                chunks.ack(taken)
            held.clear()

        try:
            for chunk in chunks:
                if chunk.lines:
                    records, again = _records(parser, chunk.lines, chunk.redelivered, fleet)
                    if again:
                        log(f"mqtt: {again} message(s) sent again by the broker, taken in already: skipped")
                    out = advance(core, fleet, records, keep_probabilities=store is not None and store.probabilities)
                    now = time.monotonic()
                    index = fleet.index()
                    touched = {index[p] for p in {r.pump for r in records} if p is not None}
                    for slot in touched:
                        last_seen[slot] = now
                        if slot in stale:
                            stale.discard(slot)
                    printed = _printed_before(store, out.events, printed_upto)
                    if store is not None:
                        store.write(out.events, out.probabilities, _pump_rows(core, fleet, touched))
                    if _print(out.events, printed, fmt, alarms_only, emit):
                        flush()
                    if hold:
                        since = since if held else now
                        held.append(chunk)
                    elif hasattr(chunks, "ack"):   # taken in: the broker need not send these again
                        chunks.ack(chunk)
                    if kill_after and fleet.seq >= kill_after:
                        os.kill(os.getpid(), signal.SIGKILL)
                    if state_dir is not None and fleet.seq >= next_checkpoint:
                        checkpoint(_position(chunk))
                        next_checkpoint = fleet.seq + every
                if held and (sum(len(c.position.get("acks", ())) for c in held) >= bound
                             or time.monotonic() - since >= HOLD_SECONDS):
                    checkpoint(_position(chunk))   # so that the broker sends on (its window)
                if stale_after:
                    _stale(fleet, last_seen, stale, stale_after, fmt, alarms_only, emit, flush, store)
                position = _position(chunk)
            if state_dir is not None:
                checkpoint(position)
        finally:
            chunks.close()
        if stop.signal is not None:
            log(f"stopped by {signal.Signals(stop.signal).name}; checkpoint written" if state_dir else
                f"stopped by {signal.Signals(stop.signal).name}")
    if store is not None:
        store.close()
    log(f"{fleet.seq} records, {len(fleet.ids)} pump(s), {int(fleet.dropped.sum()) + fleet.unassigned_dropped} dropped")
    return fleet.seq


def _records(parser: Parser, lines: list[tuple[str, str | None]], redelivered=frozenset(),
             fleet: Fleet | None = None) -> tuple[list, int]:
    """The chunk's lines as records (in bulk when one pump's topic, or none, names them all),
    and how many were left out: those of ``redelivered`` lines (a message the broker sent
    again) whose pump has taken in a sample of that time or later already, in ``fleet`` or
    earlier in the chunk. So a QoS 1 redelivery is taken in once and is not a record (no
    ``seq``, no dropped-sample event); a redelivered sample without a time is taken in again."""
    pumps = {pump for _, pump in lines}
    if len(pumps) == 1 and not redelivered:
        parser.pump = pumps.pop()
        return parser.parse_many([line for line, _ in lines]), 0
    records, skipped, latest = [], 0, {}
    index = fleet.index() if fleet is not None and redelivered else {}
    for i, (line, pump) in enumerate(lines):
        parser.pump = pump
        r = parser.parse(line)
        if r is None:
            continue
        if r.problem is None and r.time is not None and r.pump is not None:
            last = latest.get(r.pump, -math.inf)
            if r.pump in index and not math.isnan(fleet.last_time[index[r.pump]]):
                last = max(last, float(fleet.last_time[index[r.pump]]))
            if i in redelivered and r.time <= last:
                skipped += 1
                continue
            latest[r.pump] = max(last, r.time)
        records.append(r)
    return records, skipped


def _position(chunk) -> dict:
    return {k: v for k, v in chunk.position.items() if k != "acks"}


def _open(source, follow, position, idle_exit, stop, topic, client_id, log, limit):
    if source.startswith("mqtt://"):
        return sources.mqtt_source(source, topic, client_id, idle_exit, stop, log, limit)
    if source == "-":
        import sys

        offset = int(position.get("offset", 0)) if position.get("kind") == "stdin" else 0
        return sources.stdin_source(sys.stdin.fileno(), offset, stop, limit)
    if follow:
        return sources.follow_source(Path(source), position, idle_exit, stop, limit)
    offset = int(position.get("offset", 0)) if position.get("kind") == "follow" else 0
    return sources.follow_source(Path(source), {"kind": "follow", "inode": os.stat(source).st_ino, "offset": offset},
                                 idle_exit=1e-9, stop=stop, limit=limit)


#: The events' JSON encoder, made once (``json.dumps`` with options makes one per call).
_ENCODE = json.JSONEncoder(ensure_ascii=False).encode


def _printed_before(store, events: list[dict], printed_upto: int) -> set[str]:
    """The keys of the events a run before this restart printed (and stored): of those whose
    record is no later than the history's last, the ones the history holds. Not all of
    them: a new pump's samples wait for the unit check, so its first events come out with
    the seq of records the run before had read, when that run may have stopped first."""
    if store is None or printed_upto < 0:   # nothing printed before (the usual case)
        return set()
    older = [e for e in events if e["seq"] <= printed_upto]
    return store.stored(older) if older else set()


def _print(events: list[dict], printed: set[str], fmt: str, alarms_only: bool, emit) -> int:
    """Emit the events to print (not those ``printed`` before the restart); how many."""
    n = 0
    for e in events:
        if (printed and event_key(e) in printed) or (alarms_only and e["event"] not in ev.ALARM_EVENTS):
            continue   # printed before the restart (its record re-read after the last checkpoint)
        emit(_ENCODE(e) if fmt == "json" else text_line(e))
        n += 1
    return n


def _stale(fleet, last_seen, stale, after, fmt, alarms_only, emit, flush, store) -> None:
    now = time.monotonic()
    found = []
    for slot, seen in last_seen.items():
        if slot not in stale and now - seen > after:
            stale.add(slot)
            t = fleet.last_time[slot]
            found.append(ev.event("stale", fleet.ids[slot], fleet.seq - 1, int(fleet.steps[slot]) - 1,
                                  None if np.isnan(t) else float(t), seconds=round(now - seen, 3)))
    if found:
        if store is not None:
            store.write(found, [], [])
        if _print(found, set(), fmt, alarms_only, emit):
            flush()


def _warm_up(core: Core) -> None:
    """One pump through every stage on the operating point, so the first sample of the stream
    does not wait for the compiled loops to load."""
    fleet = Fleet.empty(core)
    from pumpdiag_cli.monitor.parse import Record

    y = core.nominal
    advance(core, fleet, [Record("warm-up", None, None, y.copy()) for _ in range(40)])


def run_report(*, history: Path, fmt: str = "text", emit: Callable[[str], None] = print, log: Log = quiet) -> None:
    """Each pump's state now, from a monitor's history."""
    rows = report(history)
    if fmt == "json":
        emit(json.dumps(rows, ensure_ascii=False))
        return
    for r in rows:
        held = ", ".join(f"{k} {v['state']} (p = {v['p']:.3f})" for k, v in r["held"].items())
        misfit = "; model no longer fits: recalibrate" if r["misfit"] else ""
        emit(f"{r['pump']}: {r['status']}, step {r['step']}, time {r['time']}: {held}; {r['alarms']} alarm(s), "
             f"{r['samples_dropped']} dropped{misfit}")
    log(f"{len(rows)} pump(s) in {history}")
